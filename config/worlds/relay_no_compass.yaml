# relay.yaml without a compass (issue 11): the same landmarks, scripts and meetings, the
# whole layout turned by 0.6 rad about the yard's centre (20, 12.5), so the robots start at
# headings 0.6, 0.6 and 0.6 + pi; range-bearing sensing (0.05 m, 0.01 rad). Each robot's
# frame is its start pose. Robots 1 and 3 never see each other and share no landmark: robot
# 2 carries their frames (relay), learned from mutual sightings (robot 2 with each).
name: relay_no_compass
compass: false
bounds: [-4.0, -12.5, 44.0, 37.5]
noise:
  sensor: {range: 6.0, model: range_bearing, sigma_range: 0.05, sigma_bearing: 0.01}
  motion: {forward: 0.05, turn: 0.02}
radio: {range: 15.0}
robot_radius: 0.2
landmarks:
  - {id: 1, circle: {center: [15.101451, 1.188324], radius: 0.5}}
  - {id: 2, circle: {center: [32.317952, 12.966766], radius: 0.5}}
  - {id: 3, circle: {center: [19.782563, 7.504730], radius: 0.5}}
  - {id: 4, circle: {center: [24.734577, 10.892585], radius: 0.5}}
  - {id: 5, segment: {start: [25.364103, 4.659312], end: [23.105534, 7.960654]}}
  - {id: 6, circle: {center: [11.767694, -6.459935], radius: 0.5}}
  - {id: 7, circle: {center: [40.654440, 13.302552], radius: 0.5}}
  - {id: 8, segment: {start: [9.530752, -4.961238], end: [7.272182, -1.659896]}}
  - {id: 9, segment: {start: [40.068170, 15.930533], end: [37.809600, 19.231875]}}
  - {id: 10, circle: {center: [6.251616, 2.488410], radius: 0.5}}
  - {id: 11, circle: {center: [34.313027, 21.686254], radius: 0.5}}
  - {id: 12, circle: {center: [1.017859, 11.024088], radius: 0.5}}
  - {id: 13, circle: {center: [28.253934, 29.657289], radius: 0.5}}
  - {id: 14, circle: {center: [13.506612, 21.991360], radius: 0.4}}
robots:
  - id: 1
    start: [10.888434, 2.025743]
    heading: 0.60000000
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816],
      [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, -0.78539816], [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8], [turn, -0.78539816],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8],
      [turn, -0.78539816]
    ]
  - id: 2
    start: [9.658120, 7.242181]
    heading: 0.60000000
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, 0.78539816], [move, 0.8], [turn, 0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [turn, 0.78539816], [move, 0.8], [turn, 0.78539816], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, 0.78539816],
      [move, 0.8], [turn, 0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, 0.78539816], [move, 0.8], [turn, 0.78539816]
    ]
  - id: 3
    start: [36.525313, 12.137594]
    heading: 3.74159265
    repeat: true
    commands: [
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816],
      [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1], [move, 1], [move, 1],
      [turn, -0.78539816], [move, 0.8], [turn, -0.78539816], [move, 1], [move, 1], [move, 1],
      [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8], [turn, -0.78539816],
      [move, 1], [move, 1], [move, 1], [move, 1], [move, 1], [turn, -0.78539816], [move, 0.8],
      [turn, -0.78539816]
    ]
