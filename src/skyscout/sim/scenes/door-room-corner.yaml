# Two rooms joined by a 1.2 m door in a corner: the partition's doorway ends at the north wall, so the north
# wall is one of its jambs - a doorway layout class (tests and the mission benchmark; docs/planning.md
# "Doorways"). Room A x in [0, 4.8], room B x in [5.0, 9.8], both y in [0, 4.8]; the door spans y in
# [3.6, 4.8] at x = 4.9. Walls 0.2 m thick, 2.7 m high. Start in room A facing the partition.
name: door-room-corner
floor:
  size: [10.2, 5.2]
  centre: [4.9, 2.4]
  material: floor
wall_height_m: 2.7
walls:
  - {start: [-0.1, -0.1], end: [9.9, -0.1], material: plaster}     # south
  - {start: [9.9, -0.1], end: [9.9, 4.9], material: concrete}      # east
  - {start: [9.9, 4.9], end: [-0.1, 4.9], material: plaster}       # north
  - {start: [-0.1, 4.9], end: [-0.1, -0.1], material: concrete}    # west
  - start: [4.9, -0.1]                                             # partition A | B, door in the north corner
    end: [4.9, 4.9]
    material: plaster
    openings:
      - {offset: 3.7, width: 1.2, top: 2.1}
boxes:
  - {centre: [2.0, 2.4, 0.4], size: [0.8, 0.8, 0.8], yaw_deg: 10, material: cardboard}    # crate in A
  - {centre: [9.4, 0.6, 0.45], size: [0.6, 1.0, 0.9], material: metal}                    # cabinet in B
tables:
  - {centre: [7.2, 2.0], top_size: [1.2, 0.8], height: 0.75, material: wood}
chairs:
  - {centre: [7.2, 1.2], yaw_deg: 90, material: wood}
sofas:
  - {centre: [2.4, 0.5], size: [1.8, 0.8, 0.85], yaw_deg: 0, material: fabric}
shelves:
  - {centre: [8.0, 4.6], size: [1.2, 0.35, 1.8], levels: 4, yaw_deg: 180, material: wood}
spawn: {x: 1.0, y: 3.6, yaw_deg: 0}
paths:
  survey: [[1.0, 3.6], [4.2, 4.2], [5.6, 4.2], [7.5, 3.4], [5.6, 4.2], [4.2, 4.2], [1.0, 3.6]]
