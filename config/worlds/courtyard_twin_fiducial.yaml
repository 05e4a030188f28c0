# Courtyard, scripted, with two fiducials of one code (issue 12's fault worlds): the same
# world and laps as courtyard_scripted.yaml plus a second post (landmark 30, at (20, 27.5),
# above robot 3's lap) that carries the code of the unique post 13 (at (20, 3), between
# robots 1 and 2). Robot 3 sees only the second, robots 1 and 2 only the first, so each map
# claims "post 13" 24.5 m from where the others put it: an anchor that would tie robot 3's
# frame 24.5 m off. Its sightings of the others disagree; the anchors' pairwise check (PCM,
# fusion_check.py) refuses every fusion with robot 3's map, and the honest maps stay
# consistent. The metrics judge entry 13 against post 13 (robot 3's is the twin's).
name: courtyard_twin_fiducial
bounds: [0.0, 0.0, 40.0, 30.0]
noise:
  sensor: {range: 6.0, sigma: 0.05}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
# A fiducial's code and a sighting's identity can be wrong here, and one anchor cannot be
# checked: a frame is tied through two pairwise-consistent anchors at least (the default
# with hidden ids; fusion_check.py, "One anchor is no tie").
tie_anchors: 2
# A robot's sensor can be miscalibrated: every fusion is tested for a constant shift of the
# other robot's measurements against its positions, and its map ties in only where such a
# shift would show (fusion_check.py, "A biased sensor").
bias_test: true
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
  - {id: 30, circle: {center: [20, 27.5], radius: 0.5}, unique: true, code: 13}
robots:
  - id: 1
    start: [6, 6]
    heading: 0
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [turn, 0.78539816], [move, 0.8], [turn, 0.78539816],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, 0.78539816], [move, 0.8], [turn, 0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, 0.78539816], [move, 0.8], [turn, 0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.78539816], [move, 0.8],
      [turn, 0.78539816]
    ]
  - id: 2
    start: [34, 6]
    heading: 3.14159265
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8], [turn, -0.78539816],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, -0.78539816], [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, -0.78539816], [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8],
      [turn, -0.78539816]
    ]
  - id: 3
    start: [21.5, 25.63]
    heading: 0
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8],
      [turn, -0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [turn, -0.78539816], [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [turn, -0.78539816], [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8],
      [turn, -0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1]
    ]
