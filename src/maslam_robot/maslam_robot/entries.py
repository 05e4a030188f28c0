"""Kinds and ids of the 2-D entries of a MASLAM state vector.

A state is ``x = [x_r, y_r, phi_r, p_1, p_2, ...]``: the robot pose, then 2-D points
``p_i`` (entry ``i`` at ``x[3+2i : 5+2i]``), each with an id and a kind:

- landmark: id > 0, from the testbed's oracle; ``unique`` ones every robot can match
  (paper 2.2.1, third way of learning an origin).
- origin of robot r: id ``origin_id(r) = -r`` (the robot's own origin is an entry too).
- sighting: the position of robot r at round k, id ``sighting_id(r, k)``: created when
  another robot sees r; the seen robot clones its own position under the same id, so
  the two maps share a common point (paper 2.2.1, first way, done exactly).

Kind numbers match ``maslam_msgs_py/msg/MapState``.
"""
LANDMARK = 0
UNIQUE_LANDMARK = 1
ORIGIN = 2
SIGHTING = 3
KIND_NAMES = {LANDMARK: "landmark", UNIQUE_LANDMARK: "unique_landmark", ORIGIN: "origin", SIGHTING: "sighting"}

_SIGHTING_BASE = 10**9  # rounds < 10^9, robot ids < 10^9


def origin_id(robot_id: int) -> int:
    return -int(robot_id)


def sighting_id(robot_id: int, round_: int) -> int:
    return -(_SIGHTING_BASE * int(robot_id) + int(round_) + _SIGHTING_BASE // 2)


def sighting_robot(entry_id: int) -> int:
    """Which robot's position a sighting id names."""
    return (-int(entry_id)) // _SIGHTING_BASE


def is_landmark_kind(kind: int) -> bool:
    return kind in (LANDMARK, UNIQUE_LANDMARK)
