# Scene 2 of "UAV Navigation in GNSS-denied Environments": an L-shaped space, 17.5 m long.
# Interior (inner wall faces): a hall x in [0, 17.5], y in [0, 6] (6 m wide) plus, at its east end,
# a wing x in [12.5, 17.5], y in [6, 10] that makes the space 10 m wide there (the foot of the L).
# Walls 0.2 m thick, 2.7 m high, centred 0.1 m outside the interior. Obstacles stand in the middle of
# the hall with >= 1.2 m corridors; the vehicle starts at the west end, facing +x.
name: lshape
floor:
  size: [17.9, 10.4]
  centre: [8.75, 5.0]
  material: floor
wall_height_m: 2.7
walls:
  - {start: [-0.1, -0.1], end: [17.6, -0.1], material: plaster}   # south
  - {start: [17.6, -0.1], end: [17.6, 10.1], material: concrete}  # east
  - {start: [17.6, 10.1], end: [12.4, 10.1], material: plaster}   # north of the wing
  - {start: [12.4, 10.1], end: [12.4, 6.1], material: concrete}   # west of the wing
  - {start: [12.4, 6.1], end: [-0.1, 6.1], material: plaster}     # north of the hall
  - {start: [-0.1, 6.1], end: [-0.1, -0.1], material: concrete}   # west end
boxes:
  - {centre: [4.5, 3.0, 1.35], size: [0.4, 0.4, 2.7], material: concrete}          # pillar
  - {centre: [3.0, 0.4, 0.4], size: [1.0, 0.8, 0.8], material: cardboard}          # crates on the south wall
  - {centre: [7.5, 4.2, 0.4], size: [0.8, 0.8, 0.8], yaw_deg: 20, material: cardboard}  # crate, turned
  - {centre: [13.0, 2.5, 1.35], size: [0.4, 0.4, 2.7], material: concrete}         # pillar
  - {centre: [10.0, 5.6, 0.2], size: [1.2, 0.8, 0.4], material: metal}             # low chest, north wall
tables:
  - {centre: [7.5, 1.6], top_size: [1.4, 0.8], height: 1.0, material: wood}
  - {centre: [15.0, 7.6], top_size: [0.8, 0.8], height: 0.8, material: wood}
chairs:
  - {centre: [10.5, 3.0], yaw_deg: 180, material: wood}
  - {centre: [14.5, 4.8], yaw_deg: 45, material: wood}
sofas:
  - {centre: [17.05, 2.0], size: [2.0, 0.9, 0.85], yaw_deg: 90, material: fabric}
shelves:
  - {centre: [15.0, 9.8], size: [1.6, 0.4, 1.8], levels: 4, yaw_deg: 180, material: wood}
  - {centre: [14.0, 0.2], size: [1.6, 0.4, 1.8], levels: 5, material: wood}
spawn: {x: 1.5, y: 3.0, yaw_deg: 0}
paths:
  # a closed survey loop through hall and wing, >= 0.5 m from every object footprint
  survey: [[1.5, 3.0], [3.5, 2.0], [5.5, 2.2], [7.5, 3.0], [9.2, 3.2], [9.8, 4.1], [11.8, 4.4], [13.6, 6.4], [13.7, 8.8], [16.4, 8.8], [16.2, 5.2], [15.0, 1.4], [11.6, 1.3], [9.0, 0.9], [8.8, 0.6], [5.5, 0.6], [5.5, 1.6], [1.5, 3.0]]
