# Two doors in a row: room A, a 1.2 m door, a 1.5 m deep vestibule, a second 1.2 m door in line, room B -
# a doorway layout class (tests and the mission benchmark; docs/planning.md "Doorways"). Room A x in
# [0, 4], vestibule x in [4.2, 5.7], room B x in [5.9, 9.8], all y in [0, 4]; both doors span y in
# [1.4, 2.6]. Walls 0.2 m thick, 2.7 m high. Start in room A facing the doors.
name: doors-in-a-row
floor:
  size: [10.2, 4.4]
  centre: [4.9, 2.0]
  material: floor
wall_height_m: 2.7
walls:
  - {start: [-0.1, -0.1], end: [9.9, -0.1], material: plaster}     # south
  - {start: [9.9, -0.1], end: [9.9, 4.1], material: concrete}      # east
  - {start: [9.9, 4.1], end: [-0.1, 4.1], material: plaster}       # north
  - {start: [-0.1, 4.1], end: [-0.1, -0.1], material: concrete}    # west
  - start: [4.1, -0.1]                                             # room A | vestibule
    end: [4.1, 4.1]
    material: plaster
    openings:
      - {offset: 1.5, width: 1.2, top: 2.1}
  - start: [5.8, -0.1]                                             # vestibule | room B
    end: [5.8, 4.1]
    material: plaster
    openings:
      - {offset: 1.5, width: 1.2, top: 2.1}
boxes:
  - {centre: [4.95, 0.4, 0.45], size: [1.2, 0.4, 0.9], material: metal}                   # vestibule cabinet
  - {centre: [8.9, 3.3, 0.4], size: [0.8, 0.8, 0.8], yaw_deg: 30, material: cardboard}    # crate in B
tables:
  - {centre: [1.8, 3.2], top_size: [1.2, 0.8], height: 0.75, material: wood}
  - {centre: [7.6, 0.9], top_size: [1.0, 0.8], height: 0.75, material: wood}
chairs:
  - {centre: [2.8, 3.2], yaw_deg: 180, material: wood}
shelves:
  - {centre: [9.6, 2.0], size: [1.2, 0.35, 1.8], levels: 4, yaw_deg: 90, material: wood}
spawn: {x: 1.0, y: 1.2, yaw_deg: 0}
paths:
  survey: [[1.0, 1.2], [3.5, 2.0], [6.5, 2.0], [8.0, 2.4], [6.5, 2.0], [3.5, 2.0], [1.0, 1.2]]
