# The 30 m zig-zag height-estimation course: an open 40 m x 20 m hall (x in [-8, 32], y in [-10, 10],
# walls 3 m high on its border), with a 1.0 m table and a 0.8 m cafe table standing under the path.
# Path "zigzag": five 6 m legs (4.8 m along +x, alternating 3.6 m in +y / -y), 30 m in total,
# from the origin; tables are turned so their long side lies along legs 2 and 4.
name: height-course
floor:
  size: [40.0, 20.0]
  centre: [12.0, 0.0]
  material: concrete
wall_height_m: 3.0
walls:
  - {start: [-8.1, -10.1], end: [32.1, -10.1], material: plaster}
  - {start: [32.1, -10.1], end: [32.1, 10.1], material: plaster}
  - {start: [32.1, 10.1], end: [-8.1, 10.1], material: plaster}
  - {start: [-8.1, 10.1], end: [-8.1, -10.1], material: plaster}
tables:
  - {centre: [7.2, 1.8], top_size: [1.6, 0.8], height: 1.0, yaw_deg: -36.869897645844, material: wood}
  - {centre: [16.8, 1.8], top_size: [1.2, 0.8], height: 0.8, yaw_deg: -36.869897645844, material: wood}
spawn: {x: 0.0, y: 0.0, yaw_deg: 0}
paths:
  zigzag: [[0.0, 0.0], [4.8, 3.6], [9.6, 0.0], [14.4, 3.6], [19.2, 0.0], [24.0, 3.6]]
