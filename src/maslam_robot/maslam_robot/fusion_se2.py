r"""Fusion of two robots' maps whose frames differ by an unknown rotation and translation
(issue 11, slice 4's core; not yet used by the robots). Pure numpy.

Inputs: robot a's map in frame A, ``x_a ~ N(xhat_a, P_a)``, and robot b's in frame B,
``x_b ~ N(xhat_b, P_b)``, independent (each robot's own-sensor map, the exact fusion's
first layer), each ``[pose (x, y, phi), 2-D points...]`` with ids; ``common`` ids name
points both hold (landmarks every robot recognises). The unknowns are

    z = (u_a, T_AB, u_b')      u_a: a's whole state; T_AB = (t, theta): B in A (se2.py);
                               u_b': b's state but its common points, in B

and b's common points follow from them, ``c_b = R(theta)^T (u_a[c] - t)``, so the maps
agree on them exactly. The fused map is the maximum a posteriori estimate

    z* = argmin  |u_a - xhat_a|^2_{P_a^-1} + |u_b(z) - xhat_b|^2_{P_b^-1}

(angles wrapped), found by Gauss-Newton iterated to convergence from the relative pose
of the common points (:func:`rendezvous.from_landmarks`), with covariance the inverse of
the information at the optimum, ``Cov(z) = (J^T J)^-1`` (J the whitened residuals'
Jacobian). The result is expressed in A: a's state, then b's pose and its other points
moved into A (``T (+) pose_b``, ``R p + t``), its covariance ``G Cov(z) G^T`` with G the
Jacobian of that map. Maps must have positive definite covariances here (drop exact
entries such as a robot's own origin first: b's origin in A is ``t`` itself).
``tests/test_fusion_se2.py`` checks mean and covariance against
``scipy.optimize.least_squares`` on the same problem to 1e-6.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import entries, models, se2
from .rendezvous import from_landmarks


class FusedSE2(NamedTuple):
    x: np.ndarray  # fused state in A: a's state, b's pose in A, b's other points in A
    P: np.ndarray
    ids_b: list  # ids of b's points appended (b's non-common points, in b's order)
    T: np.ndarray  # T_AB
    P_T: np.ndarray  # its 3x3 covariance
    iterations: int


def _point_index(ids) -> dict:
    return {int(e): i for i, e in enumerate(ids)}


def fuse_two(x_a, P_a, ids_a, x_b, P_b, ids_b, common, iterations=100, tol=1e-12) -> FusedSE2:
    """The MAP fusion of the module docstring. ``ids_a``, ``ids_b``: the points' ids
    (one per point, after the pose); ``common``: ids in both (at least 2)."""
    x_a, x_b = np.asarray(x_a, float), np.asarray(x_b, float)
    ia, ib = _point_index(ids_a), _point_index(ids_b)
    common = [int(c) for c in common]
    if len(common) < 2 or any(c not in ia or c not in ib for c in common):
        raise ValueError("fuse_two needs at least 2 common point ids held by both maps")
    na, nb = x_a.size, x_b.size
    cols_a = [j for c in common for j in entries.entry_columns(ia[c])]  # in x_a
    cols_bc = [j for c in common for j in entries.entry_columns(ib[c])]  # in x_b
    keep_b = [i for i in range(nb) if i not in set(cols_bc)]  # u_b': pose + other points
    L_a = np.linalg.cholesky(P_a)
    L_b = np.linalg.cholesky(P_b)
    nz = na + 3 + len(keep_b)
    sl_T = slice(na, na + 3)

    def unpack(z):
        u_a, T = z[:na], z[sl_T]
        u_b = np.empty(nb)
        u_b[keep_b] = z[na + 3 :]
        R = se2.rotation(T[2])
        c_a = u_a[cols_a].reshape(-1, 2)
        u_b[cols_bc] = ((c_a - T[:2]) @ R).reshape(-1)  # R^T (c - t), row-wise
        return u_a, T, u_b

    def residual_and_jacobian(z):
        u_a, T, u_b = unpack(z)
        r_a, r_b = u_a - x_a, u_b - x_b
        r_a[2] = models.wrap_angle(float(r_a[2]))
        r_b[2] = models.wrap_angle(float(r_b[2]))
        # d u_b / d z: identity on u_b', and for the common points
        # c_b = R^T (c_a - t): d/dc_a = R^T, d/dt = -R^T, d/dtheta = R'^T (c_a - t)
        D = np.zeros((nb, nz))
        D[keep_b, na + 3 + np.arange(len(keep_b))] = 1.0
        R, dR = se2.rotation(T[2]), se2.rotation_derivative(T[2])
        for k, c in enumerate(common):
            rows = cols_bc[2 * k : 2 * k + 2]
            ca = cols_a[2 * k : 2 * k + 2]
            D[np.ix_(rows, ca)] = R.T
            D[rows, na : na + 2] = -R.T
            D[rows, na + 2] = dR.T @ (u_a[ca] - T[:2])
        J = np.zeros((na + nb, nz))
        J[:na, :na] = np.linalg.solve(L_a, np.eye(na))
        J[na:] = np.linalg.solve(L_b, D)
        r = np.concatenate([np.linalg.solve(L_a, r_a), np.linalg.solve(L_b, r_b)])
        return r, J

    # start: a's map as it is, the relative pose of the common points, b's other parts
    T0 = from_landmarks(
        x_a[cols_a].reshape(-1, 2),
        P_a[np.ix_(cols_a, cols_a)],
        x_b[cols_bc].reshape(-1, 2),
        P_b[np.ix_(cols_bc, cols_bc)],
    ).T
    z = np.concatenate([x_a, T0, x_b[keep_b]])
    it = 0
    for it in range(1, iterations + 1):
        r, J = residual_and_jacobian(z)
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        z = z + step
        if float(np.max(np.abs(step))) < tol:
            break
    r, J = residual_and_jacobian(z)
    cov_z = np.linalg.inv(J.T @ J)
    cov_z = 0.5 * (cov_z + cov_z.T)

    # the fused map in A and its Jacobian G w.r.t. z
    u_a, T, u_b = unpack(z)
    others = [i for i in range(len(ids_b)) if int(ids_b[i]) not in set(common)]
    n_out = na + entries.state_dim(len(others))  # b's pose and its other points
    out = np.empty(n_out)
    G = np.zeros((n_out, nz))
    out[:na] = u_a
    G[:na, :na] = np.eye(na)
    kb = {col: na + 3 + j for j, col in enumerate(keep_b)}  # x_b column -> z index
    pose_b, J1, J2 = se2.compose(T, u_b[:3])
    out[na : na + 3] = pose_b
    G[na : na + 3, sl_T] = J1
    G[na : na + 3, [kb[0], kb[1], kb[2]]] = J2
    for j, i in enumerate(others):
        cb = entries.entry_columns(i)
        p, dT, dp = se2.transform_point(T, u_b[cb])
        start = na + entries.entry_start(j)
        rows = slice(start, start + 2)
        out[rows] = p
        G[rows, sl_T] = dT
        G[rows, [kb[cb[0]], kb[cb[1]]]] = dp
    P_out = G @ cov_z @ G.T
    return FusedSE2(
        out,
        0.5 * (P_out + P_out.T),
        [int(ids_b[i]) for i in others],
        T.copy(),
        cov_z[sl_T, sl_T].copy(),
        it,
    )
