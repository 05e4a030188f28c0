# loop.yaml with the landmarks' ids hidden (issue 12): the robots associate their
# detections themselves (JCBB, maslam_robot/association.py); each visible landmark is
# seen with probability 0.9 and one false detection per turn (on average) is added,
# uniform in the visible area. Otherwise the same world as loop.yaml.
# One robot drives a closed octagonal loop around a walled block (landmarks 1-4),
# past a ring of posts (5-16) and corner walls (17-20), again and again: the block hides
# the far side, so coming back round re-observes the first landmarks (loop closure).
# Per lap: 4 x (7 moves of 1 m, corner, 6 moves of 1 m, corner), each corner two turns of
# pi/8 with a 0.8 m move between (small turns keep heading drift low); closed by 4-fold
# symmetry. 76 commands, 58.4 m per lap; the path spans x, y in [6.2, 23.8].
name: loop_hidden
bounds: [0.0, 0.0, 30.0, 30.0]
noise:
  sensor: {range: 6.0, sigma: 0.05}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmark_ids: hidden
size_sigma: 0.05
faults: {detection_probability: 0.9, clutter: 1.0}
landmarks:
  - {id: 1, segment: {start: [11.5, 11.5], end: [18.5, 11.5]}}
  - {id: 2, segment: {start: [18.5, 11.5], end: [18.5, 18.5]}}
  - {id: 3, segment: {start: [18.5, 18.5], end: [11.5, 18.5]}}
  - {id: 4, segment: {start: [11.5, 18.5], end: [11.5, 11.5]}}
  - {id: 5, circle: {center: [9, 2.5], radius: 0.4}}
  - {id: 6, circle: {center: [15, 2.5], radius: 0.4}}
  - {id: 7, circle: {center: [21, 2.5], radius: 0.4}}
  - {id: 8, circle: {center: [27.5, 9], radius: 0.4}}
  - {id: 9, circle: {center: [27.5, 15], radius: 0.4}}
  - {id: 10, circle: {center: [27.5, 21], radius: 0.4}}
  - {id: 11, circle: {center: [21, 27.5], radius: 0.4}}
  - {id: 12, circle: {center: [15, 27.5], radius: 0.4}}
  - {id: 13, circle: {center: [9, 27.5], radius: 0.4}}
  - {id: 14, circle: {center: [2.5, 21], radius: 0.4}}
  - {id: 15, circle: {center: [2.5, 15], radius: 0.4}}
  - {id: 16, circle: {center: [2.5, 9], radius: 0.4}}
  - {id: 17, segment: {start: [1, 9], end: [9, 1]}}
  - {id: 18, segment: {start: [21, 1], end: [29, 9]}}
  - {id: 19, segment: {start: [29, 21], end: [21, 29]}}
  - {id: 20, segment: {start: [9, 29], end: [1, 21]}}
robots:
  - id: 1
    start: [15.5, 6.2]
    heading: 0
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [turn, 0.39269908], [move, 0.8], [turn, 0.39269908],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.39269908],
      [move, 0.8], [turn, 0.39269908], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [turn, 0.39269908], [move, 0.8], [turn, 0.39269908], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.39269908], [move, 0.8],
      [turn, 0.39269908], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [turn, 0.39269908], [move, 0.8], [turn, 0.39269908], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.39269908], [move, 0.8],
      [turn, 0.39269908], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [turn, 0.39269908], [move, 0.8], [turn, 0.39269908], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.39269908], [move, 0.8],
      [turn, 0.39269908], [move, 1], [move, 1], [move, 1], [move, 1]
    ]
