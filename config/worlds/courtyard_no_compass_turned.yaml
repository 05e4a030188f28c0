# courtyard_no_compass.yaml with the robots starting at arbitrary headings (issue 11):
# 0.4, 2.3 and -1.9 rad, so no robot's axes are the walls'. Each explorer is told its
# walls as a rectangle in its start frame turned by the heading's remainder to the
# nearest quarter turn (maslam_robot/arena_frame.py); its filter never learns its
# absolute heading. The frames differ by rotations of 1.9, 2.3 and 4.2 rad: the robots
# learn them as poses from mutual sightings, the unique post (13) and wall (27), or
# through a third robot. Otherwise the same world (landmarks, starts, noise).
# meet_for_frames: while a robot lacks a team member's frame it first drives to the
# centre of its walls and waits there for the others (gather_robot.FrameMeeting).
# first_estimates: first-estimates Jacobians in every filter (ekf.py, "Gauge"): with the
# plain EKF this world's Monte Carlo (M = 50 x 300) has the origins between robots 2
# and 3 and robot 3's pose over-confident (README, "No compass").
name: courtyard_no_compass_turned
compass: false
meet_for_frames: true
first_estimates: true
bounds: [0.0, 0.0, 40.0, 30.0]
noise:
  sensor: {range: 6.0, model: range_bearing, sigma_range: 0.05, sigma_bearing: 0.01}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmarks:
  - {id: 1, circle: {center: [9.5, 10], radius: 0.5}}
  - {id: 2, segment: {start: [10.5, 10], end: [12.5, 10]}}
  - {id: 3, circle: {center: [13.5, 10], radius: 0.5}}
  - {id: 4, circle: {center: [26.5, 10], radius: 0.5}}
  - {id: 5, segment: {start: [27.5, 10], end: [29.5, 10]}}
  - {id: 6, circle: {center: [30.5, 10], radius: 0.5}}
  - {id: 7, circle: {center: [17.5, 21.5], radius: 0.4}}
  - {id: 8, segment: {start: [19, 21.5], end: [21, 21.5]}}
  - {id: 9, circle: {center: [22.5, 21.5], radius: 0.4}}
  - {id: 10, circle: {center: [3, 3], radius: 0.5}}
  - {id: 11, circle: {center: [9, 2.5], radius: 0.5}}
  - {id: 12, segment: {start: [12, 2], end: [16, 2]}}
  - {id: 13, circle: {center: [20, 3], radius: 0.5}, unique: true}
  - {id: 14, segment: {start: [24, 2], end: [28, 2]}}
  - {id: 15, circle: {center: [31, 2.5], radius: 0.5}}
  - {id: 16, circle: {center: [37, 3], radius: 0.5}}
  - {id: 17, circle: {center: [2.3, 10], radius: 0.4}}
  - {id: 18, circle: {center: [37.7, 10], radius: 0.4}}
  - {id: 19, circle: {center: [6, 17.5], radius: 0.6}}
  - {id: 20, segment: {start: [9, 19], end: [9, 24]}}
  - {id: 21, circle: {center: [10.5, 28], radius: 0.5}}
  - {id: 22, circle: {center: [3, 25], radius: 0.6}}
  - {id: 23, circle: {center: [34, 17.5], radius: 0.6}}
  - {id: 24, segment: {start: [31, 19], end: [31, 24]}}
  - {id: 25, circle: {center: [29.5, 28], radius: 0.5}}
  - {id: 26, circle: {center: [37, 25], radius: 0.6}}
  - {id: 27, segment: {start: [17, 29.3], end: [23, 29.3]}, unique: true}
  - {id: 28, circle: {center: [3, 16], radius: 0.4}}
  - {id: 29, circle: {center: [37, 16], radius: 0.4}}
robots:
  - id: 1
    start: [6, 6]
    heading: 0.4
  - id: 2
    start: [34, 6]
    heading: 2.3
  - id: 3
    start: [21.5, 25.63]
    heading: -1.9
