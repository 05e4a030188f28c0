# Unique landmark: a long unique wall (landmark 7, x = 20, y in [2, 18]) splits the world.
# Robot 1 laps counter-clockwise over x in [6, 16.13], y in [4.93, 15.07] and robot 2 the mirror
# image (clockwise, x in [23.87, 34]); 48 commands per lap (9 m sides, corners of two eighth
# turns with a 0.8 m move between). They never see each other (>= 7.7 m apart, sensor range
# 6 m, and the wall is always in between) and share no other landmark, but both see the
# wall's midpoint (20, 10) from their inner sides. They are within radio range (15 m)
# while both are on the inner halves of their laps.
name: unique_landmark
bounds: [0.0, 0.0, 40.0, 20.0]
noise:
  sensor: {range: 6.0, sigma: 0.05}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmarks:
  - {id: 1, circle: {center: [9.5, 10], radius: 0.5}}
  - {id: 2, circle: {center: [12.5, 10], radius: 0.5}}
  - {id: 3, circle: {center: [2.5, 4], radius: 0.5}}
  - {id: 4, circle: {center: [2.5, 16], radius: 0.5}}
  - {id: 5, segment: {start: [8, 1.8], end: [14, 1.8]}}
  - {id: 6, segment: {start: [8, 18.2], end: [14, 18.2]}}
  - {id: 7, segment: {start: [20, 2], end: [20, 18]}, unique: true}
  - {id: 8, circle: {center: [27.5, 10], radius: 0.5}}
  - {id: 9, circle: {center: [30.5, 10], radius: 0.5}}
  - {id: 10, circle: {center: [37.5, 4], radius: 0.5}}
  - {id: 11, circle: {center: [37.5, 16], radius: 0.5}}
  - {id: 12, segment: {start: [26, 1.8], end: [32, 1.8]}}
  - {id: 13, segment: {start: [26, 18.2], end: [32, 18.2]}}
robots:
  - id: 1
    start: [6.56569, 4.93]
    heading: 0
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [turn, 0.78539816], [move, 0.8], [turn, 0.78539816], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, 0.78539816], [move, 0.8], [turn, 0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.78539816],
      [move, 0.8], [turn, 0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.78539816], [move, 0.8],
      [turn, 0.78539816]
    ]
  - id: 2
    start: [33.4343, 4.93]
    heading: 3.14159265
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [turn, -0.78539816], [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, -0.78539816], [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816],
      [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8],
      [turn, -0.78539816]
    ]
