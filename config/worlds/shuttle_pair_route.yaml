# Issue 10: two robots, on closed-loop routes (maslam_robot.route).
# Like shuttle_pair / shuttle_team: turns of about pi across the +-pi wrap, headings
# starting near +-pi, 10 m between landmark sightings (two moves of 5 m), robots that sight
# each other at the turnarounds. But each robot steers for its way-points from its own
# estimate, so its true turnarounds stay within its error of them, and every post and every
# other robot is either well inside the 6 m sensor range (<= 4.7 m) or well outside it
# (>= 7.0 m, whatever the lateral error) at every stop: which detections arrive does not
# depend on the truth (README "Consistency, measured"). Columns of two posts, 16 m apart,
# 2.5 m either side of the lane (a third post 7.5 m off the lane was seen only when a
# robot was far off its lane, and then from a pose biased by that selection: landmark
# NEES 14 for 2 dof); each robot shuttles between two columns.
name: shuttle_pair_route
bounds: [0.0, 0.0, 42.0, 30.0]
noise:
  sensor: {range: 6.0, sigma: 0.05}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmarks:
- id: 1
  circle:
    center: [5.0, 12.5]
    radius: 0.3
- id: 2
  circle:
    center: [5.0, 17.5]
    radius: 0.3
- id: 3
  circle:
    center: [21.0, 12.5]
    radius: 0.3
- id: 4
  circle:
    center: [21.0, 17.5]
    radius: 0.3
- id: 5
  circle:
    center: [37.0, 12.5]
    radius: 0.3
- id: 6
  circle:
    center: [37.0, 17.5]
    radius: 0.3
robots:
- id: 1
  start: [7.0, 15.0]
  heading: 3.121592653589793
  route:
  - [19.0, 15.0]
  - [7.0, 15.0]
  repeat: true
- id: 2
  start: [35.0, 15.0]
  heading: 0.02
  route:
  - [23.0, 15.0]
  - [35.0, 15.0]
  repeat: true
