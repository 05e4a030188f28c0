# Small world for tests. Two robots drive mirrored rectangles (4 m x 6 m sides, corners of
# two eighth turns with a 0.5 m move between; 32 commands per lap, closed by symmetry):
# robot 1 counter-clockwise over x in [2.65, 7.35], y in [4, 10.71], robot 2 clockwise over
# x in [12.65, 17.35]. A unique wall (landmark 3) stands between them; they see each other
# when both are near the bottom or top of their inner sides.
name: tiny
bounds: [0.0, 0.0, 20.0, 15.0]
noise:
  sensor: {range: 6.0, sigma: 0.05}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmarks:
  - {id: 1, circle: {center: [5.0, 7.35], radius: 0.3}}
  - {id: 2, circle: {center: [15.0, 7.35], radius: 0.3}}
  - {id: 3, segment: {start: [10.0, 5.5], end: [10.0, 9.5]}, unique: true}
  - {id: 4, circle: {center: [10.0, 13.0], radius: 0.4}}
  - {id: 5, segment: {start: [3.0, 1.5], end: [7.0, 1.5]}}
  - {id: 6, circle: {center: [15.0, 1.5], radius: 0.4}}
robots:
  - id: 1
    start: [3.0, 4.0]
    heading: 0.0
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.78539816], [move, 0.5],
      [turn, 0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, 0.78539816], [move, 0.5], [turn, 0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [turn, 0.78539816], [move, 0.5], [turn, 0.78539816], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.78539816], [move, 0.5],
      [turn, 0.78539816]
    ]
  - id: 2
    start: [17.0, 4.0]
    heading: 3.14159265
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.5],
      [turn, -0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, -0.78539816], [move, 0.5], [turn, -0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [turn, -0.78539816], [move, 0.5], [turn, -0.78539816], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.5],
      [turn, -0.78539816]
    ]
