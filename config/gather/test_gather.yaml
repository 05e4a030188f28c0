# Gathering, CI-sized (issue 16, tests/test_gather_stack.py): two exploring robots in a
# 12 x 10 m arena, a post and a segment between them; a task posted to robot 1 at round 1:
# both within 1.5 m of (6, 2.5), below the segment.
name: test_gather
bounds: [0.0, 0.0, 12.0, 10.0]
noise:
  sensor: {range: 6.0, sigma: 0.05}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmarks:
  - {id: 1, circle: {center: [3.0, 6.0], radius: 0.3}}
  - {id: 2, segment: {start: [6.0, 5.0], end: [6.0, 8.0]}, unique: true}
  - {id: 3, circle: {center: [9.0, 3.0], radius: 0.3}}
  - {id: 4, circle: {center: [6.0, 1.0], radius: 0.3}}
robots:
  - {id: 1, start: [2.0, 2.0], heading: 0.0}
  - {id: 2, start: [10.0, 8.0], heading: 3.14159265}
tasks:
  - {id: 1, robot: 1, round: 1, waypoint: [6.0, 2.5], robots_needed: 2, radius: 1.5}
