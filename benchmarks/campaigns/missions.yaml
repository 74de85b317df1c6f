# The exploration missions of docs/mission.md ("The current code: a 26-run campaign"):
#   skyscout campaign benchmarks/campaigns/missions.yaml --workers 2     (about 30 min on 2 cores)
name: missions
experiments:
  - kind: explore
    name: room-full
    scene: room
    estimator: full
    seeds: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9]
    max_time_s: 600
    mission_report: false
  - kind: explore
    name: lshape-full
    scene: lshape
    estimator: full
    seeds: [0, 1, 2, 3, 4, 5, 6, 7]
    max_time_s: 900
    mission_report: false
  - kind: explore
    name: room-noheight
    scene: room
    estimator: full
    use_height: false
    seeds: [0, 1]
    max_time_s: 600
    mission_report: false
  - kind: explore
    name: room-groundtruth
    scene: room
    estimator: groundtruth
    seeds: [0, 2]
    max_time_s: 600
    mission_report: false
  - kind: explore
    name: room-blackouts
    scene: room
    estimator: full
    seeds: [0, 1, 2, 3]
    max_time_s: 600
    mission_report: false
    overrides:  # injected faults: the colour image black for 0.3 s, 6 times a minute on average
      sim.camera.blackouts_per_min: 6
      sim.camera.blackout_s: 0.3
