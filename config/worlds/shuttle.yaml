# Consistency stress test (issue "consistent on any world"): one robot shuttles between
# two columns of posts (x = 5 and x = 35) on legs of four 5 m moves with nothing in sensor
# range between them, and turns by pi at each end: +pi across the +-pi wrap, then
# -pi + 0.001, starting at a heading near pi. A large turn followed by straight moves is
# where the linearised motion model claims a zero-variance direction of (lateral
# position, heading); the filter's exact move moments do not. Open loop: the truth
# drifts, the posts are re-seen at every end.
name: shuttle
bounds: [0.0, 0.0, 40.0, 40.0]
noise:
  sensor: {range: 6.0, sigma: 0.05}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmarks:
- id: 1
  circle:
    center: [5.0, 8.0]
    radius: 0.3
- id: 2
  circle:
    center: [5.0, 11.0]
    radius: 0.3
- id: 3
  circle:
    center: [5.0, 14.0]
    radius: 0.3
- id: 4
  circle:
    center: [5.0, 17.0]
    radius: 0.3
- id: 5
  circle:
    center: [5.0, 20.0]
    radius: 0.3
- id: 6
  circle:
    center: [5.0, 23.0]
    radius: 0.3
- id: 7
  circle:
    center: [5.0, 26.0]
    radius: 0.3
- id: 8
  circle:
    center: [5.0, 29.0]
    radius: 0.3
- id: 9
  circle:
    center: [5.0, 32.0]
    radius: 0.3
- id: 10
  circle:
    center: [35.0, 9.5]
    radius: 0.3
- id: 11
  circle:
    center: [35.0, 12.5]
    radius: 0.3
- id: 12
  circle:
    center: [35.0, 15.5]
    radius: 0.3
- id: 13
  circle:
    center: [35.0, 18.5]
    radius: 0.3
- id: 14
  circle:
    center: [35.0, 21.5]
    radius: 0.3
- id: 15
  circle:
    center: [35.0, 24.5]
    radius: 0.3
- id: 16
  circle:
    center: [35.0, 27.5]
    radius: 0.3
- id: 17
  circle:
    center: [35.0, 30.5]
    radius: 0.3
- id: 18
  circle:
    center: [35.0, 33.5]
    radius: 0.3
robots:
- id: 1
  start: [30.0, 20.0]
  heading: 3.121592653589793
  repeat: true
  commands:
  - &id001 [move, 5.0]
  - *id001
  - *id001
  - *id001
  - [turn, 3.141592653589793]
  - *id001
  - *id001
  - *id001
  - *id001
  - [turn, -3.1405926535897932]
