# Rooms off a corridor, each reached through one 1.5 m doorway (tops at 2.1 m) - a doorway layout class
# (tests and the mission benchmark; docs/planning.md "Doorways").
# Interior: a corridor x in [0, 10], y in [0, 2.1] (2.0 m between wall faces), two rooms north of it,
# A: x in [0, 4.9], y in [2.3, 6.1]; B: x in [5.1, 10], y in [2.3, 6.1], split by a partition at x = 5.
# Doors centred at x = 2.5 (A) and x = 7.5 (B), 1.5 m between the jambs. Walls 0.2 m thick, 2.7 m high.
# The vehicle starts at the west end of the corridor, facing east.
name: doors-1.5
floor:
  size: [10.4, 6.6]
  centre: [5.0, 3.05]
  material: floor
wall_height_m: 2.7
walls:
  - {start: [-0.1, -0.1], end: [10.1, -0.1], material: plaster}    # south (corridor)
  - {start: [10.1, -0.1], end: [10.1, 6.2], material: concrete}    # east
  - {start: [10.1, 6.2], end: [-0.1, 6.2], material: plaster}      # north (rooms)
  - {start: [-0.1, 6.2], end: [-0.1, -0.1], material: concrete}    # west
  - start: [-0.1, 2.2]                                               # corridor / rooms
    end: [10.1, 2.2]
    material: plaster
    openings:
      - {offset: 1.850, width: 1.500, top: 2.1}
      - {offset: 6.850, width: 1.500, top: 2.1}
  - {start: [5.0, 2.2], end: [5.0, 6.2], material: plaster}          # partition A | B
boxes:
  - {centre: [8.8, 5.6, 0.4], size: [0.8, 0.8, 0.8], yaw_deg: 15, material: cardboard}  # crate in B
  - {centre: [6.0, 0.4, 0.45], size: [1.2, 0.4, 0.9], material: metal}                   # cabinet, corridor
tables:
  - {centre: [1.6, 4.6], top_size: [1.2, 0.8], height: 0.75, material: wood}
chairs:
  - {centre: [1.6, 3.7], yaw_deg: 90, material: wood}
  - {centre: [3.9, 5.3], yaw_deg: 200, material: wood}
sofas:
  - {centre: [7.4, 5.65], size: [1.8, 0.8, 0.85], yaw_deg: 180, material: fabric}
shelves:
  - {centre: [0.2, 3.5], size: [1.2, 0.35, 1.8], levels: 4, yaw_deg: -90, material: wood}
  - {centre: [9.8, 3.6], size: [1.2, 0.35, 1.8], levels: 4, yaw_deg: 90, material: wood}
spawn: {x: 0.8, y: 1.05, yaw_deg: 0}
paths:
  survey: [[0.8, 1.05], [2.5, 1.05], [2.5, 3.4], [2.5, 1.05], [7.5, 1.05], [7.5, 3.4], [7.5, 1.05], [0.8, 1.05]]

