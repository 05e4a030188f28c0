r"""Relative poses of two robots' frames without a compass (issue 11). Pure numpy.

Robot frames differ by a rotation and a translation: ``T_AB = (t_x, t_y, theta)``
(:mod:`maslam_robot.se2`: B's origin and x axis seen in A). Two ways to learn it here,
each an estimate with its 3x3 covariance and its first-order *gains* (the derivative of
the estimate with respect to every input), so a caller can also form the
cross-covariance of ``T_AB`` with anything correlated with the inputs (a map, say):
``Cov(T, M) = gain_inputs Cov(inputs, M)``.

Both are one estimator: a small weighted least squares for the 3 unknowns ``T`` from
measurements ``z = m(T; q) + v`` whose model also involves uncertain inputs ``q``
(poses, map points) with covariance ``Q``, ``v ~ N(0, V)`` independent of ``q``.
Linearised, ``z - m(T; q_hat) = J_T dT + J_q dq + v``, so with the *effective*
covariance ``W^-1 = V + J_q Q J_q^T`` (the inputs marginalised, which also takes
singular ``Q``: a pose at its start is exact)

    T  <-  T + (J_T^T W J_T)^-1 J_T^T W (z - m(T; q_hat))     (Gauss-Newton, to convergence)
    Cov(T) = (J_T^T W J_T)^-1
    dT = G_z dz + G_q dq,  G_z = Cov(T) J_T^T W,  G_q = -G_z J_q

(``Cov(T) = G_z V G_z^T + G_q Q G_q^T`` exactly: the first-order covariance of the
estimate; the tests check it against Monte Carlo.)

Mutual sighting (:func:`mutual_sighting`, Zhou & Roumeliotis 2006): in one round each
robot measures the other (range-bearing, or any sensor model of :mod:`models`). Robots
take turns in id order, so the one that looked first ("first", frame F) has moved before
the other ("second", frame S) looks back: first's poses at the two moments, ``x_f1``
(when it looked) and ``x_f2`` (when it was seen), are two different, correlated
estimates of its own filter (a clone of the pose before its move gives both); the
second did not move in between, ``x_s``. With ``h`` the sensor model:

    z_first  = h(x_f1, T_FS (+) x_s[:2]) + v_f       (second's centre, seen from x_f1)
    z_second = h(x_s, T_FS^-1 (+) x_f2[:2]) + v_s    (first's centre, seen from x_s)

four numbers for the three unknowns. Ignoring the move (``x_f2 = x_f1``) is biased by
the move's length; the tests show it. The first guess: second's position in F from
``z_first``, the direction from it to ``x_f2`` in F against the same direction in S
from ``z_second``, then the translation.

Common landmarks (:func:`from_landmarks`): k >= 2 points known in both maps,
``p_A,i = R(theta) p_B,i + t`` with ``Q = blockdiag(P_A, P_B)`` (two robots' own maps are
independent); the first guess from the first two points. One landmark and a sighting
combine the same way (not built yet).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from . import models, se2


class RelativePose(NamedTuple):
    T: np.ndarray  # (3,) (t_x, t_y, theta): the other frame in ours
    P: np.ndarray  # (3, 3) its covariance
    gain_z: np.ndarray  # (3, m) d T / d z (the measurements)
    gain_inputs: np.ndarray  # (3, q) d T / d q (the uncertain inputs)
    iterations: int


def _gauss_newton(T0, model_fn, V, Q, angle_rows, iterations=50, tol=1e-12) -> RelativePose:
    """The estimator of the module docstring. ``model_fn(T)`` -> (residual z - m, J_T,
    J_q); ``angle_rows``: residual rows that are angles (wrapped)."""
    T = np.asarray(T0, dtype=float).copy()
    for it in range(1, iterations + 1):
        r, J_T, J_q = model_fn(T)
        r = r.copy()
        r[angle_rows] = models.wrap_angles(r[angle_rows])
        cov = V + J_q @ Q @ J_q.T
        W = np.linalg.inv(0.5 * (cov + cov.T))
        A = J_T.T @ W @ J_T
        step = np.linalg.solve(A, J_T.T @ W @ r)
        T = T + step
        T[2] = models.wrap_angle(float(T[2]))
        if float(np.max(np.abs(step))) < tol:
            break
    r, J_T, J_q = model_fn(T)
    cov = V + J_q @ Q @ J_q.T
    W = np.linalg.inv(0.5 * (cov + cov.T))
    P = np.linalg.inv(J_T.T @ W @ J_T)
    P = 0.5 * (P + P.T)
    G_z = P @ J_T.T @ W
    return RelativePose(T, P, G_z, -G_z @ J_q, it)


def mutual_sighting(
    model: str, x_first, P_first, x_second, P_second, z_first, R_first, z_second, R_second
) -> RelativePose:
    """``T_FS``, the second robot's frame in the first's, from one mutual sighting.

    ``x_first`` (6,): the first robot's poses ``(x_f1, x_f2)`` in F, ``P_first`` their
    6x6 joint covariance; ``x_second`` (3,), ``P_second`` (3x3): the second's pose in S;
    ``z_first``, ``z_second`` (2,) in ``model``'s space with their 2x2 covariances.
    Inputs ``q = (x_f1, x_f2, x_s)``, measurements ``(z_first, z_second)``."""
    x_first = np.asarray(x_first, dtype=float).reshape(6)
    x_f1, x_f2 = x_first[:3], x_first[3:]
    x_s = np.asarray(x_second, dtype=float).reshape(3)
    z = np.concatenate([np.asarray(z_first, float).reshape(2), np.asarray(z_second, float)])
    V = np.zeros((4, 4))
    V[:2, :2], V[2:, 2:] = R_first, R_second
    Q = np.zeros((9, 9))
    Q[:6, :6], Q[6:, 6:] = P_first, P_second

    def model_fn(T):
        J_T, J_q = np.zeros((4, 3)), np.zeros((4, 9))
        q, dq_dT, dq_dp = se2.transform_point(T, x_s[:2])  # second's centre in F
        h1, Hp1, Hl1 = models.predict_measurements(model, x_f1, q[None])
        T_inv, dinv = se2.inverse(T)
        s, ds_dTinv, ds_dp = se2.transform_point(T_inv, x_f2[:2])  # first's centre in S
        h2, Hp2, Hl2 = models.predict_measurements(model, x_s, s[None])
        J_T[:2] = Hl1[0] @ dq_dT
        J_q[:2, 0:3] = Hp1[0]
        J_q[:2, 6:8] = Hl1[0] @ dq_dp
        J_T[2:] = Hl2[0] @ ds_dTinv @ dinv
        J_q[2:, 6:9] = Hp2[0]
        J_q[2:, 3:5] = Hl2[0] @ ds_dp
        residual = np.concatenate(
            [
                models.measurement_residual(model, z[:2], h1[0]),
                models.measurement_residual(model, z[2:], h2[0]),
            ]
        )
        return residual, J_T, J_q

    # First guess: the second's centre in F, and the direction second -> first (at x_f2)
    # in both frames.
    p_s = models.inverse_measurements(model, x_f1, z[None, :2])[0][0]
    p_f2 = models.inverse_measurements(model, x_s, z[None, 2:])[0][0]
    v_F, v_S = x_f2[:2] - p_s, p_f2 - x_s[:2]
    theta = models.wrap_angle(math.atan2(v_F[1], v_F[0]) - math.atan2(v_S[1], v_S[0]))
    T0 = np.array([*(p_s - se2.rotation(theta) @ x_s[:2]), theta])
    angle_rows = [1, 3] if model == models.RANGE_BEARING else []
    return _gauss_newton(T0, model_fn, V, Q, angle_rows)


def from_landmarks(points_a, P_a, points_b, P_b) -> RelativePose:
    """``T_AB`` from k >= 2 common (unique) landmarks: ``points_a`` (k, 2) in A with
    their 2k x 2k covariance ``P_a``, the same points in B (``points_b``, ``P_b``). The
    measurements are the A points, the inputs the B points (module docstring)."""
    pa = np.asarray(points_a, dtype=float).reshape(-1, 2)
    pb = np.asarray(points_b, dtype=float).reshape(-1, 2)
    k = pa.shape[0]
    if k < 2 or pb.shape[0] != k:
        raise ValueError(f"from_landmarks needs k >= 2 points in both maps, got {k}, {len(pb)}")
    d_a, d_b = pa[1] - pa[0], pb[1] - pb[0]
    if min(np.hypot(*d_a), np.hypot(*d_b)) < 1e-9:
        raise ValueError("from_landmarks: the first two points coincide (no rotation)")
    theta = models.wrap_angle(math.atan2(d_a[1], d_a[0]) - math.atan2(d_b[1], d_b[0]))
    T0 = np.array([*(pa.mean(axis=0) - se2.rotation(theta) @ pb.mean(axis=0)), theta])
    z = pa.reshape(-1)

    def model_fn(T):
        J_T, J_q = np.zeros((2 * k, 3)), np.zeros((2 * k, 2 * k))
        m = np.empty(2 * k)
        for i in range(k):
            p, dp_dT, dp_dpb = se2.transform_point(T, pb[i])
            m[2 * i : 2 * i + 2] = p
            J_T[2 * i : 2 * i + 2] = dp_dT
            J_q[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] = dp_dpb
        return z - m, J_T, J_q

    return _gauss_newton(T0, model_fn, np.asarray(P_a, float), np.asarray(P_b, float), [])
