"""Kinds and ids of the 2-D entries of a MASLAM state vector.

A state is ``x = [x_r, y_r, phi_r, p_1, p_2, ...]``: the robot pose, then 2-D points
``p_i`` (entry ``i`` at ``x[3+2i : 5+2i]``), each with an id and a kind:

- landmark: id > 0, from the testbed's oracle; ``unique`` ones every robot can match
  (paper 2.2.1, third way of learning an origin). Where the world hides ids, a robot
  names the landmarks it finds itself, ``track_id(robot, n)`` (above ``TRACK_OFFSET``).
- origin of robot r: id ``origin_id(r) = -r`` (the robot's own origin is an entry too).
- sighting: the position of robot r when robot o saw it in round k, id
  ``sighting_id(r, k, o)``: the observer adds it from its measurement, the seen robot
  clones its own position under the same id, so the two maps share a common point
  (paper 2.2.1, first way, done exactly). The observer is part of the id: two robots
  that see r in the same round may see it at two places (r may move between their
  turns), and each must be tied to its own clone.

The layout of a state is named once here (:data:`POSE_DIM`, :func:`entry_slice`, ...),
and so are the kind numbers, on the Python side: entry kinds match the ``KIND_*``
constants of ``maslam_msgs_py/msg/MapState``, detection kinds those of
``maslam_msgs_py/msg/Detection`` (``tests/test_structure.py`` ties them together).
"""

from __future__ import annotations

POSE_DIM = 3  # x, y, phi
POINT_DIM = 2  # every entry is a 2-D point


def state_dim(m: int) -> int:
    """Length of a state with ``m`` entries."""
    return POSE_DIM + POINT_DIM * int(m)


def entry_start(i: int) -> int:
    """Index in the state of entry ``i``'s x coordinate."""
    return POSE_DIM + POINT_DIM * int(i)


def entry_slice(i: int) -> slice:
    """Where entry ``i`` lives in the state: ``x[entry_slice(i)]`` is its (x, y)."""
    s = entry_start(i)
    return slice(s, s + POINT_DIM)


def entry_columns(i: int) -> list:
    """The two state indices of entry ``i``, as a list (for fancy indexing)."""
    s = entry_start(i)
    return [s, s + 1]


# Kinds of detections (maslam_msgs_py/msg/Detection).
DETECTED_LANDMARK = 0
DETECTED_ROBOT = 1

# Kinds of entries (maslam_msgs_py/msg/MapState).
LANDMARK = 0
UNIQUE_LANDMARK = 1
ORIGIN = 2
SIGHTING = 3
KIND_NAMES = {
    LANDMARK: "landmark",
    UNIQUE_LANDMARK: "unique_landmark",
    ORIGIN: "origin",
    SIGHTING: "sighting",
}

MAX_ROBOT_ID = 999  # robot ids 1..999 (sighting ids pack two of them)
MAX_ROUND = 10**12 - 1
_SIGHTING_OFFSET = 10**18  # every sighting id is <= -10^18; origins are -1..-999


def origin_id(robot_id: int) -> int:
    return -int(robot_id)


def sighting_id(robot_id: int, round_: int, observer_id: int) -> int:
    """Id of robot ``robot_id``'s position as ``observer_id`` saw it in ``round_``."""
    r, k, o = int(robot_id), int(round_), int(observer_id)
    if not (1 <= r <= MAX_ROBOT_ID and 1 <= o <= MAX_ROBOT_ID and 0 <= k <= MAX_ROUND):
        raise ValueError(
            f"sighting_id needs robot ids in 1..{MAX_ROBOT_ID} and a round in "
            f"0..{MAX_ROUND}, got ({r}, {k}, {o})"
        )
    return -(_SIGHTING_OFFSET + r * 10**15 + o * 10**12 + k)


def sighting_parts(entry_id: int):
    """``(robot, round, observer)`` of a sighting id; ValueError if it is not one."""
    v = -int(entry_id) - _SIGHTING_OFFSET
    r, rest = divmod(v, 10**15)
    o, k = divmod(rest, 10**12)
    if v < 0 or not (1 <= r <= MAX_ROBOT_ID and 1 <= o <= MAX_ROBOT_ID):
        raise ValueError(f"{entry_id} is not a sighting id")
    return r, k, o


def sighting_robot(entry_id: int) -> int:
    """Which robot's position a sighting id names."""
    return sighting_parts(entry_id)[0]


# Landmarks a robot names itself when the world hides landmark ids (association.py):
# above every id a world may give (world.py refuses larger ones), one block per robot,
# so two robots' tracks never share an id.
TRACK_OFFSET = 10**17
TRACK_BLOCK = 10**13


def track_id(robot_id: int, n: int) -> int:
    """Id of robot ``robot_id``'s ``n``-th own landmark (n >= 1), hidden-id worlds."""
    r, n = int(robot_id), int(n)
    if not (1 <= r <= MAX_ROBOT_ID and 1 <= n < TRACK_BLOCK):
        raise ValueError(
            f"track_id needs a robot id in 1..{MAX_ROBOT_ID} and n >= 1, got ({r}, {n})"
        )
    return TRACK_OFFSET + r * TRACK_BLOCK + n


def is_track_id(entry_id: int) -> bool:
    return int(entry_id) > TRACK_OFFSET


def is_landmark_kind(kind: int) -> bool:
    return kind in (LANDMARK, UNIQUE_LANDMARK)
