# Outposts: three robots, one in each of three rooms (wings) of a 48 m x 30 m arena, split
# by two walls (x = 16 and x = 32) with one 4 m doorway each, the left one high
# (y 18.5-22.5) and the right one low (y 7.5-11.5). The robots start in far corners of
# their rooms, 23 to 40 m apart (robot 1 low left, robot 2 high in the middle room, robot 3
# low right), the radio reaches 6 m and the sensor 6 m with the walls in its way, so robots
# meet only near a shared wall or after driving through a doorway: meetings are rare (the
# first one about 30 to 60 rounds in) and a message spreads through few of them (the
# gathering benchmark's "meet rarely" world; the courtyard is the "meet often" one).
# The wall pieces beside each doorway are unique (fiducials seen from both rooms), so a
# robot can tie its frame to a neighbour's without seeing it. Walls are runs of end-to-end
# segments (at most 5 m each: a segment's point is its midpoint, within sensor range of a
# robot along it); posts (circles) keep every robot localised away from the walls.
# No scripts: the robots explore.
name: outposts
bounds: [0.0, 0.0, 48.0, 30.0]
noise:
  sensor: {range: 6.0, sigma: 0.05}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 6.0}
robot_radius: 0.2
landmarks:
  # wall A, x = 16, doorway y 18.5-22.5
  - {id: 1, segment: {start: [16, 0], end: [16, 4.5]}}
  - {id: 2, segment: {start: [16, 4.5], end: [16, 9]}}
  - {id: 3, segment: {start: [16, 9], end: [16, 13.75]}}
  - {id: 4, segment: {start: [16, 13.75], end: [16, 18.5]}, unique: true}
  - {id: 5, segment: {start: [16, 22.5], end: [16, 26.25]}, unique: true}
  - {id: 6, segment: {start: [16, 26.25], end: [16, 30]}}
  # wall B, x = 32, doorway y 7.5-11.5
  - {id: 7, segment: {start: [32, 0], end: [32, 3.75]}}
  - {id: 8, segment: {start: [32, 3.75], end: [32, 7.5]}, unique: true}
  - {id: 9, segment: {start: [32, 11.5], end: [32, 16]}, unique: true}
  - {id: 10, segment: {start: [32, 16], end: [32, 20.5]}}
  - {id: 11, segment: {start: [32, 20.5], end: [32, 25]}}
  - {id: 12, segment: {start: [32, 25], end: [32, 30]}}
  # room 1 posts
  - {id: 13, circle: {center: [4, 4.5], radius: 0.5}}
  - {id: 14, circle: {center: [11, 5], radius: 0.4}}
  - {id: 15, circle: {center: [5, 13], radius: 0.5}}
  - {id: 16, circle: {center: [11.5, 14], radius: 0.4}}
  - {id: 17, circle: {center: [4, 23], radius: 0.5}}
  - {id: 18, circle: {center: [10.5, 25.5], radius: 0.4}}
  # room 2 posts
  - {id: 19, circle: {center: [20, 4], radius: 0.5}}
  - {id: 20, circle: {center: [27.5, 5.5], radius: 0.4}}
  - {id: 21, circle: {center: [20.5, 15.5], radius: 0.5}}
  - {id: 22, circle: {center: [28, 17.5], radius: 0.4}}
  - {id: 23, circle: {center: [21, 25.5], radius: 0.5}}
  - {id: 24, circle: {center: [27, 26.5], radius: 0.4}}
  # room 3 posts
  - {id: 25, circle: {center: [36, 5], radius: 0.4}}
  - {id: 26, circle: {center: [43.5, 4], radius: 0.5}}
  - {id: 27, circle: {center: [37, 14], radius: 0.5}}
  - {id: 28, circle: {center: [44, 16], radius: 0.4}}
  - {id: 29, circle: {center: [36.5, 24], radius: 0.4}}
  - {id: 30, circle: {center: [43, 25.5], radius: 0.5}}
robots:
  - id: 1
    start: [4, 7]
    heading: 0
  - id: 2
    start: [25, 23]
    heading: 0
  - id: 3
    start: [44, 11]
    heading: 3.14159265
