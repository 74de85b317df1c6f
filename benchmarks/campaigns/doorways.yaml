# The doorway layouts of docs/planning.md "Doorways" (issue 24): rooms off a corridor through 1.2, 1.0, 0.9 and
# 1.5 m doors, a door at a corridor's end, a door in a room's corner, two doors in a row.
#   skyscout campaign benchmarks/campaigns/doorways.yaml --workers 2     (about 30 min on 2 cores)
name: doorways
experiments:
  - {kind: explore, name: doors-1.2, scene: doors-1.2, estimator: full, seeds: [0, 1, 2, 3, 4], max_time_s: 600, mission_report: false}
  - {kind: explore, name: doors-1.0, scene: doors-1.0, estimator: full, seeds: [0, 1, 2, 3, 4], max_time_s: 600, mission_report: false}
  - {kind: explore, name: doors-0.9, scene: doors-0.9, estimator: full, seeds: [0, 1], max_time_s: 600, mission_report: false}
  - {kind: explore, name: doors-1.5, scene: doors-1.5, estimator: full, seeds: [0], max_time_s: 600, mission_report: false}
  - {kind: explore, name: door-corridor-end, scene: door-corridor-end, estimator: full, seeds: [0, 1], max_time_s: 600, mission_report: false}
  - {kind: explore, name: door-room-corner, scene: door-room-corner, estimator: full, seeds: [0, 1], max_time_s: 600, mission_report: false}
  - {kind: explore, name: doors-in-a-row, scene: doors-in-a-row, estimator: full, seeds: [0, 1], max_time_s: 600, mission_report: false}
