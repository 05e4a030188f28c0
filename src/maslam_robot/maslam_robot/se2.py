r"""Rigid transforms of the plane, SE(2), with their Jacobians. Pure numpy.

Without a compass (issue 11) two robots' frames differ by a rotation too: robot b's
frame B seen from robot a's frame A is a pose

    T_AB = (t_x, t_y, theta)      p_A = R(theta) p_B + t,   R(theta) = [[c, -s], [s, c]]

(B's origin at t in A, B's x axis at angle theta in A). Notation: ``T_AB`` maps points
of B into A; poses are transforms too (a robot's pose in A is T_A,robot).

    compose(T_AB, T_BC) = T_AC = (R(theta_AB) t_BC + t_AB, theta_AB + theta_BC)
    inverse(T_AB)       = T_BA = (-R(theta_AB)^T t_AB, -theta_AB)
    transform_point(T_AB, p_B) = R(theta_AB) p_B + t_AB

Jacobians (derived by hand, tested against finite differences): with
``R' = dR/dtheta = [[-s, -c], [c, -s]]``,

    d T_AC / d T_AB = [[I, R'(theta_AB) t_BC], [0, 1]]       (3x3)
    d T_AC / d T_BC = [[R(theta_AB), 0], [0, 1]]             (3x3)
    d T_BA / d T_AB = [[-R^T, -R'^T t], [0, -1]]             (3x3)
    d p_A / d T_AB  = [I, R' p_B] (2x3),   d p_A / d p_B = R (2x2)

Covariances go through them to first order: a relay through a third robot,
``T_AC = compose(T_AB, T_BC)`` with independent estimates, has
``P_AC = J1 P_AB J1^T + J2 P_BC J2^T`` (:func:`compose_with_covariance`; a cross
covariance P_AB,BC adds ``J1 P_12 J2^T + J2 P_21 J1^T``). Angles are wrapped to (-pi, pi].
"""

from __future__ import annotations

import math

import numpy as np

from .models import wrap_angle


def rotation(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, -s], [s, c]])


def rotation_derivative(theta: float) -> np.ndarray:
    """dR/dtheta."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[-s, -c], [c, -s]])


def compose(T_ab, T_bc):
    """``T_ac``, with ``d T_ac / d T_ab`` and ``d T_ac / d T_bc`` (3x3 each)."""
    T_ab, T_bc = np.asarray(T_ab, dtype=float), np.asarray(T_bc, dtype=float)
    R = rotation(T_ab[2])
    T_ac = np.empty(3)
    T_ac[:2] = R @ T_bc[:2] + T_ab[:2]
    T_ac[2] = wrap_angle(float(T_ab[2] + T_bc[2]))
    J1 = np.eye(3)
    J1[:2, 2] = rotation_derivative(T_ab[2]) @ T_bc[:2]
    J2 = np.eye(3)
    J2[:2, :2] = R
    return T_ac, J1, J2


def inverse(T_ab):
    """``T_ba``, with ``d T_ba / d T_ab`` (3x3)."""
    T_ab = np.asarray(T_ab, dtype=float)
    R = rotation(T_ab[2])
    T_ba = np.empty(3)
    T_ba[:2] = -R.T @ T_ab[:2]
    T_ba[2] = wrap_angle(-float(T_ab[2]))
    J = np.zeros((3, 3))
    J[:2, :2] = -R.T
    J[:2, 2] = -rotation_derivative(T_ab[2]).T @ T_ab[:2]
    J[2, 2] = -1.0
    return T_ba, J


def transform_point(T_ab, p_b):
    """``p_a = R p_b + t`` with ``d p_a / d T_ab`` (2x3) and ``d p_a / d p_b`` (2x2)."""
    T_ab = np.asarray(T_ab, dtype=float)
    p_b = np.asarray(p_b, dtype=float)
    R = rotation(T_ab[2])
    J_T = np.zeros((2, 3))
    J_T[:, :2] = np.eye(2)
    J_T[:, 2] = rotation_derivative(T_ab[2]) @ p_b
    return R @ p_b + T_ab[:2], J_T, R


def compose_with_covariance(T_ab, P_ab, T_bc, P_bc, P_ab_bc=None):
    """Relay: ``T_ac = compose(T_ab, T_bc)`` and its 3x3 covariance, first order
    (``P_ab_bc``: the cross covariance of the two estimates, None when independent)."""
    T_ac, J1, J2 = compose(T_ab, T_bc)
    P = J1 @ np.asarray(P_ab) @ J1.T + J2 @ np.asarray(P_bc) @ J2.T
    if P_ab_bc is not None:
        C = J1 @ np.asarray(P_ab_bc) @ J2.T
        P = P + C + C.T
    return T_ac, 0.5 * (P + P.T)


def inverse_with_covariance(T_ab, P_ab):
    """``T_ba`` and its 3x3 covariance, first order."""
    T_ba, J = inverse(T_ab)
    P = J @ np.asarray(P_ab) @ J.T
    return T_ba, 0.5 * (P + P.T)


def pose_error(T_est, T_true) -> np.ndarray:
    """``T_est - T_true`` with the angle wrapped (for NEES of a pose, dim 3)."""
    e = np.asarray(T_est, dtype=float) - np.asarray(T_true, dtype=float)
    e[2] = wrap_angle(float(e[2]))
    return e
