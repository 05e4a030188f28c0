# courtyard_no_compass.yaml with the landmarks' ids hidden (issue 12), as
# courtyard_hidden.yaml is courtyard.yaml: no compass (each robot's frame is its start
# pose), range-bearing sensing (0.05 m, 0.01 rad), each visible landmark seen with
# probability 0.9 and one false detection per turn (on average), uniform in the visible
# area. The robots associate their detections themselves in the sensor's (range,
# bearing) space (maslam_robot/association.py) and match each other's landmarks in the
# fused map of the no-compass fusion (map_matching.py, fusion_nocompass.py). Otherwise
# the same world as courtyard_no_compass.yaml, meet_for_frames included (without it the
# robots' paths may never cross: in seed 4 no robot ever sights another in 100 rounds and
# no frame is ever tied; issue 12, session 8). first_estimates: FEJ in every filter, as
# courtyard_no_compass_turned (with it robot 3's pose, over-confident before, passes).
# move_prediction: mode, a move predicted at the estimate's motion, not shortened by the
# heading's variance (models.move_mode_moments; issue 12, session 10: robot 2's
# landmarks and map, over-confident on seeds 0-49 before, pass at M = 50 x 100).
# tentative_update: own, a detection paired with a tentative landmark updates only it
# until the hit that confirms it (association.py; issue 12, session 11: a false
# detection paired with a false detection's landmark no longer moves the map; robots 1
# and 3, over-confident on seeds 50-99 before, pass at M = 50 x 100).
# start_misses: 2, the landmarks a robot starts in its first turn (seen from its frame's
# origin, they carry the frame's heading) live through two missed turns before their
# third hit (association.py; issue 12, session 15: robot 2 on seed 74, whose four were
# each missed once and whose heading then stayed 1.9 sd off, and every series of seeds
# 0-99 inside on at least 0.92 of the rounds at M = 50).
name: courtyard_hidden_no_compass
start_misses: 2
move_prediction: mode
tentative_update: own
compass: false
meet_for_frames: true
first_estimates: true
bounds: [0.0, 0.0, 40.0, 30.0]
noise:
  sensor: {range: 6.0, model: range_bearing, sigma_range: 0.05, sigma_bearing: 0.01}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmark_ids: hidden
size_sigma: 0.05
faults: {detection_probability: 0.9, clutter: 1.0}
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
    heading: 1.5707963267948966
  - id: 2
    start: [34, 6]
    heading: 3.141592653589793
  - id: 3
    start: [21.5, 25.63]
    heading: -1.5707963267948966
