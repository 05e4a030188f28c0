# The loop world (loop.yaml) without a compass: the same landmarks and script, the
# whole layout turned by 0.6 rad about (15, 15), the robot starting at heading 0.6;
# range-bearing sensing. The robot's frame is its start pose, so its estimates do not
# depend on the turn (the consistency benchmark of the single-robot filter, issue 11).
name: loop_no_compass
compass: false
bounds: [-5.0, -5.0, 35.0, 35.0]
noise:
  sensor: {range: 6.0, model: range_bearing, sigma_range: 0.05, sigma_bearing: 0.01}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmarks:
  - {id: 1, segment: {start: [14.087574, 10.135077], end: [19.864923, 14.087574]}}
  - {id: 2, segment: {start: [19.864923, 14.087574], end: [15.912426, 19.864923]}}
  - {id: 3, segment: {start: [15.912426, 19.864923], end: [10.135077, 15.912426]}}
  - {id: 4, segment: {start: [10.135077, 15.912426], end: [14.087574, 10.135077]}}
  - {id: 5, circle: {center: [17.106017, 1.29545], radius: 0.4}}
  - {id: 6, circle: {center: [22.058031, 4.683305], radius: 0.4}}
  - {id: 7, circle: {center: [27.010045, 8.07116], radius: 0.4}}
  - {id: 8, circle: {center: [28.70455, 17.106017], radius: 0.4}}
  - {id: 9, circle: {center: [25.316695, 22.058031], radius: 0.4}}
  - {id: 10, circle: {center: [21.92884, 27.010045], radius: 0.4}}
  - {id: 11, circle: {center: [12.893983, 28.70455], radius: 0.4}}
  - {id: 12, circle: {center: [7.941969, 25.316695], radius: 0.4}}
  - {id: 13, circle: {center: [2.989955, 21.92884], radius: 0.4}}
  - {id: 14, circle: {center: [1.29545, 12.893983], radius: 0.4}}
  - {id: 15, circle: {center: [4.683305, 7.941969], radius: 0.4}}
  - {id: 16, circle: {center: [8.07116, 2.989955], radius: 0.4}}
  - {id: 17, segment: {start: [6.833156, 2.142992], end: [17.952981, 0.057447]}}
  - {id: 18, segment: {start: [27.857008, 6.833156], end: [29.942553, 17.952981]}}
  - {id: 19, segment: {start: [23.166844, 27.857008], end: [12.047019, 29.942553]}}
  - {id: 20, segment: {start: [2.142992, 23.166844], end: [0.057447, 12.047019]}}
robots:
  - id: 1
    start: [20.381522, 8.019368]
    heading: 0.6
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [turn, 0.39269908], [move, 0.8], [turn, 0.39269908],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, 0.39269908], [move, 0.8], [turn, 0.39269908], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.39269908], [move, 0.8],
      [turn, 0.39269908], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [turn, 0.39269908], [move, 0.8], [turn, 0.39269908], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.39269908],
      [move, 0.8], [turn, 0.39269908], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [turn, 0.39269908], [move, 0.8], [turn, 0.39269908], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, 0.39269908], [move, 0.8], [turn, 0.39269908], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [turn, 0.39269908], [move, 0.8], [turn, 0.39269908],
      [move, 1], [move, 1], [move, 1], [move, 1]
    ]
