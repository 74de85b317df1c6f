# Scene 1 of "UAV Navigation in GNSS-denied Environments": a furnished 12 m x 7.5 m room.
# Interior: x in [0, 12], y in [0, 7.5] (inner wall faces); walls 0.2 m thick, 2.7 m high, centred
# 0.1 m outside the interior. A closed door (0.9 m x 2.0 m) sits in the south wall at x 9.0-9.9.
# The vehicle starts in the middle of the west end, facing +x down the long axis.
name: room
floor:
  size: [12.4, 7.9]
  centre: [6.0, 3.75]
  material: floor
wall_height_m: 2.7
walls:
  - {start: [-0.1, -0.1], end: [12.1, -0.1], thickness: 0.2, material: plaster,
     openings: [{offset: 9.1, width: 0.9, bottom: 0.0, top: 2.0}]}        # south, with the door
  - {start: [12.1, -0.1], end: [12.1, 7.6], thickness: 0.2, material: plaster}   # east
  - {start: [12.1, 7.6], end: [-0.1, 7.6], thickness: 0.2, material: plaster}    # north
  - {start: [-0.1, 7.6], end: [-0.1, -0.1], thickness: 0.2, material: plaster}   # west
boxes:
  - {centre: [9.45, -0.1, 1.0], size: [0.9, 0.05, 2.0], material: door}          # closed door panel
  - {centre: [11.65, 0.35, 0.35], size: [0.7, 0.7, 0.7], material: cardboard}    # crate, SE corner
  - {centre: [2.0, 0.4, 0.25], size: [0.6, 0.8, 0.5], material: cardboard}       # low storage box
  - {centre: [7.2, 2.0, 0.4], size: [0.6, 0.6, 0.8], yaw_deg: 30, material: metal}  # bin, turned
  - {centre: [11.7, 7.2, 0.45], size: [0.6, 0.6, 0.9], material: cardboard}      # boxes, NE corner
tables:
  - {centre: [5.0, 3.75], top_size: [1.6, 0.8], height: 1.0, material: wood}     # 1.0 m high table
  - {centre: [8.5, 5.5], top_size: [0.8, 0.8], height: 0.8, material: wood}      # 0.8 m cafe table
chairs:
  - {centre: [9.6, 2.6], yaw_deg: 90, material: wood}
  - {centre: [3.0, 5.5], yaw_deg: -45, material: wood}
sofas:
  - {centre: [11.55, 3.75], size: [2.0, 0.9, 0.85], yaw_deg: 90, material: fabric}  # back to the east wall
shelves:
  - {centre: [3.0, 7.3], size: [1.6, 0.4, 1.8], levels: 4, yaw_deg: 180, material: wood}  # north wall
  - {centre: [5.5, 0.2], size: [1.6, 0.4, 1.8], levels: 5, material: wood}                # south wall
spawn: {x: 1.5, y: 3.75, yaw_deg: 0}
paths:
  # a closed survey loop at >= 0.5 m from every object footprint, from the spawn
  survey: [[1.5, 3.75], [3.2, 2.3], [6.0, 2.5], [7.2, 3.1], [8.6, 2.4], [9.6, 1.3], [10.5, 1.5], [10.4, 5.6], [9.6, 6.7], [6.5, 6.7], [6.6, 4.9], [3.6, 4.7], [1.5, 3.75]]
