# Diagnostic world (issue 10), not a shipped scenario: shuttle_pair made (nearly) linear and
# Gaussian. Sensor range 60 m (no range edge: every post seen from everywhere), turn
# noise 0 (the heading stays exact, so motion is linear), posts moved out of the robots'
# reach (no contact). A consistent filter and an exact fusion give ANEES 1 here (50 runs:
# own maps 0.96-1.02, fused 0.99-1.06; README "Consistency, measured"):
#   tools/own_vs_fused.py config/diagnostics/shuttle_pair_linear.yaml --runs 50
#   ./maslam montecarlo --world config/diagnostics/shuttle_pair_linear.yaml --runs 50 --rounds 300
bounds:
- -20.0
- 0.0
- 60.0
- 40.0
landmarks:
- circle:
    center:
    - -10.0
    - 8.0
    radius: 0.3
  id: 1
- circle:
    center:
    - -10.0
    - 11.0
    radius: 0.3
  id: 2
- circle:
    center:
    - -10.0
    - 14.0
    radius: 0.3
  id: 3
- circle:
    center:
    - -10.0
    - 17.0
    radius: 0.3
  id: 4
- circle:
    center:
    - -10.0
    - 20.0
    radius: 0.3
  id: 5
- circle:
    center:
    - -10.0
    - 23.0
    radius: 0.3
  id: 6
- circle:
    center:
    - -10.0
    - 26.0
    radius: 0.3
  id: 7
- circle:
    center:
    - -10.0
    - 29.0
    radius: 0.3
  id: 8
- circle:
    center:
    - -10.0
    - 32.0
    radius: 0.3
  id: 9
- circle:
    center:
    - 50.0
    - 9.5
    radius: 0.3
  id: 10
- circle:
    center:
    - 50.0
    - 12.5
    radius: 0.3
  id: 11
- circle:
    center:
    - 50.0
    - 15.5
    radius: 0.3
  id: 12
- circle:
    center:
    - 50.0
    - 18.5
    radius: 0.3
  id: 13
- circle:
    center:
    - 50.0
    - 21.5
    radius: 0.3
  id: 14
- circle:
    center:
    - 50.0
    - 24.5
    radius: 0.3
  id: 15
- circle:
    center:
    - 50.0
    - 27.5
    radius: 0.3
  id: 16
- circle:
    center:
    - 50.0
    - 30.5
    radius: 0.3
  id: 17
- circle:
    center:
    - 50.0
    - 33.5
    radius: 0.3
  id: 18
name: shuttle_pair_linear
noise:
  motion:
    forward: 0.05
    turn: 0.0
  sensor:
    range: 60.0
    sigma: 0.05
radio:
  range: 15.0
robot_radius: 0.2
robots:
- commands: &id002
  - &id001
    - move
    - 5.0
  - *id001
  - *id001
  - *id001
  - - turn
    - 3.141592653589793
  - *id001
  - *id001
  - *id001
  - *id001
  - - turn
    - -3.1405926535897932
  heading: 3.121592653589793
  id: 1
  repeat: true
  start:
  - 30.0
  - 15.0
- commands: *id002
  heading: 0.03
  id: 2
  repeat: true
  start:
  - 10.0
  - 20.0
