# Relay: robots 1 and 3 never see each other (>= 13.7 m apart, sensor range 6 m) and share no
# landmark (there are no unique ones); robot 2 carries information between them.
# Robots 1 and 3 lap clockwise over x in [6, 13.13] and [26.87, 34], y in [2.87, 9]
# (34 commands per lap); robot 2 laps counter-clockwise over x in [7.93, 32.07],
# y in [14, 20.13] (68 commands, two laps of the others), so the pattern repeats every
# 68 rounds: robot 2 drives along 5 m above robot 1 in rounds 0-6 (they meet first) and
# along 5 m above robot 3 in rounds 17-23 (they meet later). Robots 1 and 3 are within radio
# range (15 m) only while both are on their inner sides.
name: relay
bounds: [0.0, 0.0, 40.0, 25.0]
noise:
  sensor: {range: 6.0, sigma: 0.05}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmarks:
  - {id: 1, circle: {center: [9.57, 5.93], radius: 0.5}}
  - {id: 2, circle: {center: [30.43, 5.93], radius: 0.5}}
  - {id: 3, circle: {center: [17, 8.5], radius: 0.5}}
  - {id: 4, circle: {center: [23, 8.5], radius: 0.5}}
  - {id: 5, segment: {start: [20, 3], end: [20, 7]}}
  - {id: 6, circle: {center: [2.5, 1.5], radius: 0.5}}
  - {id: 7, circle: {center: [37.5, 1.5], radius: 0.5}}
  - {id: 8, segment: {start: [1.5, 4], end: [1.5, 8]}}
  - {id: 9, segment: {start: [38.5, 4], end: [38.5, 8]}}
  - {id: 10, circle: {center: [3, 12], radius: 0.5}}
  - {id: 11, circle: {center: [37, 12], radius: 0.5}}
  - {id: 12, circle: {center: [3.5, 22], radius: 0.5}}
  - {id: 13, circle: {center: [36.5, 22], radius: 0.5}}
  - {id: 14, circle: {center: [20, 24], radius: 0.4}}
robots:
  - id: 1
    start: [6.56569, 9]
    heading: 0
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816],
      [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, -0.78539816], [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8], [turn, -0.78539816],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8],
      [turn, -0.78539816]
    ]
  - id: 2
    start: [8.49569, 14]
    heading: 0
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, 0.78539816], [move, 0.8], [turn, 0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [turn, 0.78539816], [move, 0.8], [turn, 0.78539816], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.78539816],
      [move, 0.8], [turn, 0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, 0.78539816], [move, 0.8], [turn, 0.78539816]
    ]
  - id: 3
    start: [33.4343, 2.87]
    heading: 3.14159265
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816],
      [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, -0.78539816], [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8], [turn, -0.78539816],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8],
      [turn, -0.78539816]
    ]
