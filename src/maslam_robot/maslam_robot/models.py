"""Motion and sensor models of the MASLAM world: the one place they live.

Used by the testbed (to simulate) and by the filter (to predict), so the two can
never disagree about what "5 % forward noise" means.

Notation (paper sections 3.1, 3.2, errata in shared/notes/paper-notes.md):

- Pose ``(x, y, phi)`` in m, m, rad; world-aligned axes (compass assumption).
- Commands: ``MOVE f`` (drive straight f >= 0 along the heading, never sideways)
  or ``TURN theta`` (turn in place, counter-clockwise positive). Never both.
- Motion noise is proportional to the commanded amount:
  actual distance ``f (1 + e_f)``, ``e_f ~ N(0, s_f^2)``;
  actual turn ``theta (1 + e_t)``, ``e_t ~ N(0, s_t^2)``.
  Hence, linearised at the estimated heading, the pose noise of a move is rank one
  along the heading, ``Q_move = (s_f f)^2 u u^T`` with ``u = (cos phi, sin phi, 0)``,
  and that of a turn is ``Q_turn = diag(0, 0, (s_t theta)^2)``.
- Sensor: an object at ``p_o`` seen from a robot at ``p_r`` gives
  ``z = p_o - p_r + v``, ``v ~ N(0, sigma^2 I_2)``, in world-aligned axes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

MOVE = 1
TURN = 2
NONE = 0
COMMAND_NAMES = {MOVE: "move", TURN: "turn", NONE: "none"}


def wrap_angle(angle: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    wrapped = math.fmod(angle + math.pi, 2.0 * math.pi)
    if wrapped <= 0.0:
        wrapped += 2.0 * math.pi
    return wrapped - math.pi


@dataclass(frozen=True)
class MotionNoise:
    """Fractional motion noise: std of the error as a fraction of the command."""

    forward: float  # s_f, dimensionless
    turn: float  # s_t, dimensionless

    def __post_init__(self):
        if not (self.forward >= 0.0 and self.turn >= 0.0):
            raise ValueError(f"motion noise fractions must be >= 0, got {self}")

    def sample_actual(self, rng: np.random.Generator, kind: int, amount: float) -> float:
        """Actual amount the robot moves or turns for a commanded one (testbed side)."""
        if kind == MOVE:
            return amount * (1.0 + self.forward * rng.standard_normal())
        if kind == TURN:
            return amount * (1.0 + self.turn * rng.standard_normal())
        return 0.0

    def Q_move(self, heading: float, distance: float) -> np.ndarray:
        """3x3 pose noise of a move of ``distance`` at ``heading`` (rank one)."""
        u = np.array([math.cos(heading), math.sin(heading), 0.0])
        return (self.forward * distance) ** 2 * np.outer(u, u)

    def Q_turn(self, angle: float) -> np.ndarray:
        """3x3 pose noise of a turn by ``angle``."""
        Q = np.zeros((3, 3))
        Q[2, 2] = (self.turn * angle) ** 2
        return Q


def move_pose(pose, distance: float) -> np.ndarray:
    """Nonlinear motion model of a move: (x + f cos phi, y + f sin phi, phi)."""
    x, y, phi = pose
    return np.array([x + distance * math.cos(phi), y + distance * math.sin(phi), phi])


def turn_pose(pose, angle: float) -> np.ndarray:
    """Motion model of a turn: (x, y, wrap(phi + theta))."""
    x, y, phi = pose
    return np.array([x, y, wrap_angle(phi + angle)])


def move_jacobian(heading: float, distance: float) -> np.ndarray:
    """Jacobian of :func:`move_pose` w.r.t. the pose (the paper's A_move)."""
    A = np.eye(3)
    A[0, 2] = -distance * math.sin(heading)
    A[1, 2] = distance * math.cos(heading)
    return A


@dataclass(frozen=True)
class SensorNoise:
    """Range-limited (dx, dy) sensor with isotropic Gaussian noise."""

    range: float  # m
    sigma: float  # m, std per axis

    def __post_init__(self):
        if not (self.range > 0.0 and self.sigma > 0.0):
            raise ValueError(f"sensor range and sigma must be > 0, got {self}")

    @property
    def R(self) -> np.ndarray:
        """2x2 measurement covariance sigma^2 I."""
        return self.sigma**2 * np.eye(2)

    def sample(self, rng: np.random.Generator, offset) -> np.ndarray:
        """Noisy measurement of a true offset (testbed side)."""
        return np.asarray(offset, dtype=float) + self.sigma * rng.standard_normal(2)


class Detection(NamedTuple):
    """One sensed object, the fields of ``maslam_msgs_py/msg/Detection``: made by the
    testbed's sensor model, and what the robot's input checks return.

    ``kind``: 0 landmark, 1 robot; ``id``: landmark id (> 0) or the seen robot's id;
    ``unique``: a landmark every robot can recognise; ``dx, dy``: noisy offset from the
    robot to the object's point, world axes, m. Shape (exact): circle ``radius > 0``,
    half extents 0; segment ``radius == 0`` and the segment is ``point +- half_extent``;
    robot: ``radius = robot_radius``.
    """

    kind: int
    id: int
    unique: bool
    dx: float
    dy: float
    radius: float
    half_extent_x: float
    half_extent_y: float
