# Courtyard, scripted, with a miscalibrated robot (issue 12's fault worlds): the same world
# and laps as courtyard_scripted.yaml, but robot 3's sensor adds a constant (0.4, -0.3) m
# (10 sigma of its noise) to every offset it measures, landmarks and robots alike, and it
# does not know. Its own map is self-consistent (its pose is right, every landmark it maps
# is off by the bias), so nothing in it alone shows the fault; against the honest robots'
# maps it does: the common landmarks' residual and its sightings against theirs. Every
# fusion of robot 3's map is refused (fusion_check.py: the bias test, bias_test below, or
# PCM) and the honest robots' maps stay consistent; compare courtyard_scripted.yaml.
name: courtyard_biased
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
    faults: {bias: [0.4, -0.3]}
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
