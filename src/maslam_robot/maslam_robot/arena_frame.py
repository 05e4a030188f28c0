"""The arena frame of an explorer without a compass: where its walls are a rectangle.

Without a compass a robot's frame is its start pose, so the arena's walls, an
axis-aligned rectangle in the world, are a rectangle turned by ``beta`` in its own
frame, with ``beta`` the arena's x axis seen from the robot (``-heading``, up to a
quarter turn). The robot is told its walls as that rectangle ``bounds`` in the *arena
frame* A, its own frame turned by ``beta`` about its origin:

    p_A = R(-beta) p_own,    phi_A = phi_own - beta,    P_A = R(-beta) P_own R(-beta)^T.

The geometry that knows walls (coverage's seen area, exploration's safe moves, greedy
and frontier goals, the contact search and the sampled bump model) is written for an
axis-aligned rectangle and is equivariant under a rotation about the origin for
everything else: it runs in A on inputs turned by ``-beta``, and what it returns goes
back by ``+beta`` (polygons, states, covariances and the bump model's regression).
Distances, commands (a move's length, a turn's angle) and a position's largest standard
deviation do not change under a rotation and need nothing. ``beta`` is what the robot is
told about its walls, like the walls themselves; its filter never sees it (the robot
still does not know its absolute heading).

``beta = 0`` is the identity; callers skip the turning then, so that frames at multiples
of pi/2 (and every robot with a compass) run the very same code as before, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from .contact import BlockedMove
from .entries import POSE_DIM
from .visibility import polygonal

__all__ = ["ArenaFrame", "quarter_remainder"]


def quarter_remainder(angle: float) -> float:
    """``angle`` minus the nearest multiple of pi/2, in [-pi/4, pi/4]: the turn that
    brings a frame at ``angle`` to the nearest one whose axes are a rectangle's. Exactly
    0 when ``sin(2 angle)`` is below 1e-9 (the loader's test for a multiple of pi/2)."""
    if abs(math.sin(2.0 * angle)) <= 1e-9:
        return 0.0
    q = 0.5 * math.pi
    return float(angle - q * round(angle / q))


@dataclass(frozen=True)
class ArenaFrame:
    """The arena frame A: the own frame turned by ``beta`` (rad) about its origin."""

    beta: float

    @property
    def turned(self) -> bool:
        """False for the identity (callers then skip every conversion)."""
        return self.beta != 0.0

    def _R(self, sign: float) -> np.ndarray:
        c, s = math.cos(self.beta), math.sin(sign * self.beta)
        return np.array([[c, -s], [s, c]])

    @property
    def R_in(self) -> np.ndarray:
        """R(-beta): own axes to arena axes."""
        return self._R(-1.0)

    @property
    def R_out(self) -> np.ndarray:
        """R(beta): arena axes back to own axes."""
        return self._R(1.0)

    # ---------------------------------------------------------------- own -> A
    def points_in(self, points_in_own) -> np.ndarray:
        """Points (..., 2) of the own frame in A."""
        return np.asarray(points_in_own, dtype=float) @ self.R_in.T

    def pose_in(self, pose_in_own) -> np.ndarray:
        """A pose (x, y, phi) of the own frame in A (the heading is not wrapped)."""
        p = np.asarray(pose_in_own, dtype=float).reshape(3)
        return np.concatenate([self.points_in(p[:2]), [p[2] - self.beta]])

    def covs_in(self, covs) -> np.ndarray:
        """2x2 covariance(s) (..., 2, 2) of own-frame points, in A."""
        R = self.R_in
        return R @ np.asarray(covs, dtype=float) @ R.T

    def pose_cov_in(self, P_pose) -> np.ndarray:
        """3x3 covariance of a pose, in A (the heading's variance is unchanged)."""
        T = self.state_map(0)
        return T @ np.asarray(P_pose, dtype=float) @ T.T

    def obstacles_in(self, obstacles) -> list:
        """Capsules (point, radius, half_extent) of the own frame in A: the point and the
        half extent (a vector) turned, the radius unchanged."""
        R = self.R_in
        return [
            (R @ np.asarray(c, dtype=float), float(r), R @ np.asarray(h, dtype=float))
            for c, r, h in obstacles
        ]

    def safety_view_in(
        self, pose, P_pose, obstacles, covs
    ) -> tuple[np.ndarray, np.ndarray, list, np.ndarray]:
        """A planner's inputs (pose, its covariance, obstacles, their 2x2 covariances,
        ``(k, 2, 2)``, maybe empty) of the own frame, in A."""
        return (
            self.pose_in(pose),
            self.pose_cov_in(P_pose),
            self.obstacles_in(obstacles),
            self.covs_in(covs) if len(covs) else covs,
        )

    def geometry_in(self, geometry):
        """A shapely geometry of the own frame in A (None stays None)."""
        if geometry is None:
            return None
        return _turn_geometry(geometry, -self.beta)

    # ---------------------------------------------------------------- A -> own
    def geometry_out(self, geometry_in_arena: BaseGeometry) -> BaseGeometry:
        """A shapely geometry of A in the own frame."""
        return _turn_geometry(geometry_in_arena, self.beta)

    def state_map(self, k: int) -> np.ndarray:
        """The linear part ``T`` of own -> A on ``s = (x, y, phi, c_1, ..., c_k)``:
        R(-beta) on every point, 1 on the heading (whose offset ``-beta`` is not linear)."""
        d = POSE_DIM + 2 * k
        T = np.zeros((d, d))
        R = self.R_in
        T[:2, :2] = R
        T[2, 2] = 1.0
        for j in range(k):
            s = POSE_DIM + 2 * j
            T[s : s + 2, s : s + 2] = R
        return T

    def state_in(self, mean_s, cov_s, k: int) -> tuple:
        """``(mean, cov)`` of ``s`` (pose then k points) in A."""
        T = self.state_map(k)
        m = T @ np.asarray(mean_s, dtype=float)
        m[2] -= self.beta
        return m, T @ np.asarray(cov_s, dtype=float) @ T.T

    def blocked_move_out(self, bm: BlockedMove, k: int) -> BlockedMove:
        """A :class:`~maslam_robot.contact.BlockedMove` computed in A, in the own frame.

        ``s_A = T s + b`` and ``p'_A = R(-beta) p'``; the regression
        ``p'_A = mu_A + J_A (s_A - m_A) + w_A`` is then
        ``p' = R(beta) mu_A + R(beta) J_A T (s - m) + R(beta) w_A``: ``J = R(beta) J_A T``,
        ``Q = R(beta) Q_A R(beta)^T``; ``m = T^-1 (m_A - b)``, ``S = T^-1 S_A T^-T``
        (``T`` orthogonal). What stopped the move (``first``) does not depend on the frame.
        """
        T = self.state_map(k)
        Ro = self.R_out
        mean_a = np.array(bm.mean_s, dtype=float)
        mean_a[2] += self.beta
        return BlockedMove(
            bm.p_bump,
            bm.kept,
            T.T @ mean_a,
            T.T @ bm.cov_s @ T,
            Ro @ bm.mean_xy,
            Ro @ bm.J @ T,
            Ro @ bm.Q @ Ro.T,
            bm.first,
            bm.explained,
        )


def _turn_geometry(geometry: BaseGeometry, angle: float) -> BaseGeometry:
    """``geometry`` turned by ``angle`` (rad) about the origin."""
    c, s = math.cos(angle), math.sin(angle)
    turned = shapely.transform(geometry, lambda xy: xy @ np.array([[c, s], [-s, c]]))
    # Rounding in the turn can make a valid polygon with near-touching rings self-touch
    # (GEOS then refuses set operations on it: a TopologyException in the exploration).
    if isinstance(turned, (Polygon, MultiPolygon)) and not turned.is_valid:
        turned = polygonal(shapely.make_valid(turned))
    return turned
