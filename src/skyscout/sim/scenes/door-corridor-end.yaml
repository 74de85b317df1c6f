# A corridor that ends in a door: 6 m of corridor (1.8 m between wall faces) whose east end is a wall with
# one 1.2 m doorway (top 2.1 m) into a 3.8 x 4.8 m room - a doorway layout class (tests and the mission
# benchmark; docs/planning.md "Doorways"). Corridor x in [0, 6], y in [0, 1.8]; room x in [6.2, 10],
# y in [-1.5, 3.3]; the door spans y in [0.3, 1.5]. Walls 0.2 m thick, 2.7 m high. Start at the west end.
name: door-corridor-end
floor:
  size: [10.4, 5.2]
  centre: [5.0, 0.9]
  material: floor
wall_height_m: 2.7
walls:
  - {start: [-0.1, -0.1], end: [6.1, -0.1], material: plaster}     # corridor south
  - {start: [-0.1, 1.9], end: [6.1, 1.9], material: plaster}       # corridor north
  - {start: [-0.1, -0.1], end: [-0.1, 1.9], material: concrete}    # corridor west end
  - start: [6.1, -1.6]                                             # corridor end / room west wall
    end: [6.1, 3.4]
    material: concrete
    openings:
      - {offset: 1.9, width: 1.2, top: 2.1}
  - {start: [6.1, -1.6], end: [10.1, -1.6], material: plaster}     # room south
  - {start: [10.1, -1.6], end: [10.1, 3.4], material: concrete}    # room east
  - {start: [10.1, 3.4], end: [6.1, 3.4], material: plaster}       # room north
boxes:
  - {centre: [3.0, 0.3, 0.45], size: [1.0, 0.4, 0.9], material: metal}                    # cabinet, corridor
  - {centre: [9.3, -0.8, 0.4], size: [0.8, 0.8, 0.8], yaw_deg: 25, material: cardboard}   # crate
tables:
  - {centre: [8.2, 2.3], top_size: [1.2, 0.8], height: 0.75, material: wood}
chairs:
  - {centre: [8.2, 1.5], yaw_deg: 90, material: wood}
shelves:
  - {centre: [9.8, 1.0], size: [1.2, 0.35, 1.8], levels: 4, yaw_deg: 90, material: wood}
spawn: {x: 0.8, y: 0.9, yaw_deg: 0}
paths:
  survey: [[0.8, 0.9], [6.0, 0.9], [8.0, 0.6], [6.0, 0.9], [0.8, 0.9]]
