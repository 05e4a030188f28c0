# Consistency stress test with wall contact: one robot drives open-loop laps (24 moves of
# 1 m, a turn of pi, back) along a 7 m wide corridor lined with posts. Its heading
# drifts, so it runs into the walls and posts and is stopped there, often for many moves
# in a row: the bump sensor reports each stopped move (never how far it got) and the
# filter conditions on the contact (RobotCore._replace_blocked_move).
name: corridor
bounds: [0.0, 0.0, 34.0, 7.0]
noise:
  sensor: {range: 6.0, sigma: 0.05}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmarks:
- id: 1
  circle:
    center: [2.0, 0.5]
    radius: 0.2
- id: 2
  circle:
    center: [4.0, 6.5]
    radius: 0.2
- id: 3
  circle:
    center: [6.0, 0.5]
    radius: 0.2
- id: 4
  circle:
    center: [8.0, 6.5]
    radius: 0.2
- id: 5
  circle:
    center: [10.0, 0.5]
    radius: 0.2
- id: 6
  circle:
    center: [12.0, 6.5]
    radius: 0.2
- id: 7
  circle:
    center: [14.0, 0.5]
    radius: 0.2
- id: 8
  circle:
    center: [16.0, 6.5]
    radius: 0.2
- id: 9
  circle:
    center: [18.0, 0.5]
    radius: 0.2
- id: 10
  circle:
    center: [20.0, 6.5]
    radius: 0.2
- id: 11
  circle:
    center: [22.0, 0.5]
    radius: 0.2
- id: 12
  circle:
    center: [24.0, 6.5]
    radius: 0.2
- id: 13
  circle:
    center: [26.0, 0.5]
    radius: 0.2
- id: 14
  circle:
    center: [28.0, 6.5]
    radius: 0.2
- id: 15
  circle:
    center: [30.0, 0.5]
    radius: 0.2
- id: 16
  circle:
    center: [32.0, 6.5]
    radius: 0.2
robots:
- id: 1
  start: [4.5, 3.5]
  heading: 0.0
  repeat: true
  commands:
  - &id001 [move, 1.0]
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - *id001
  - [turn, 3.141592653589793]
  - &id002 [move, 1.0]
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - *id002
  - [turn, -3.141592653589793]
