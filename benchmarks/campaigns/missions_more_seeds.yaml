# The full-estimator missions on seeds the tuning never saw (docs/mission.md, "Fresh seeds"):
#   skyscout campaign benchmarks/campaigns/missions_more_seeds.yaml --workers 2     (about 25 min on 2 cores)
name: missions-more-seeds
experiments:
  - kind: explore
    name: room-full
    scene: room
    estimator: full
    seeds: [10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
    max_time_s: 600
    mission_report: false
  - kind: explore
    name: lshape-full
    scene: lshape
    estimator: full
    seeds: [8, 9, 10, 11, 12, 13, 14, 15]
    max_time_s: 900
    mission_report: false
