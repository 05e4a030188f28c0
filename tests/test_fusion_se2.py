"""MAP fusion of two maps with an unknown relative pose (issue 11): the same mean and
covariance as scipy.optimize.least_squares on the same stacked problem, written out
here independently, to 1e-6; and the truth inside the fused covariance over samples."""

import math

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.stats import chi2

from maslam_robot.fusion_se2 import fuse_two


def rot(t):
    return np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def scenario(seed):
    """World points 1-7; robot a holds 1-5, robot b holds 3-7 (3, 4, 5 common)."""
    rng = np.random.default_rng(seed)
    pts = {i: rng.uniform(-8, 8, 2) for i in range(1, 8)}
    frame_a = (np.array([0.5, -1.0]), 0.4)  # A's origin and axis angle in the world
    frame_b = (np.array([3.0, 2.0]), -2.2)
    pose_a_w = np.array([1.0, 1.0, 0.9])
    pose_b_w = np.array([-2.0, 3.0, -1.0])

    def in_frame(frame, p):
        return rot(frame[1]).T @ (p - frame[0])

    def state(frame, pose_w, ids):
        pose = [*in_frame(frame, pose_w[:2]), wrap(pose_w[2] - frame[1])]
        return np.concatenate([pose] + [in_frame(frame, pts[i]) for i in ids])

    ids_a, ids_b = [1, 2, 3, 4, 5], [3, 4, 5, 6, 7]
    truth_a, truth_b = state(frame_a, pose_a_w, ids_a), state(frame_b, pose_b_w, ids_b)

    def cov(n):
        A = rng.normal(size=(n, n)) * 0.05
        return A @ A.T + 0.01**2 * np.eye(n)

    P_a, P_b = cov(truth_a.size), cov(truth_b.size)
    # the relative pose B in A, and b's pose and points 6, 7 in A (the fused map's tail)
    theta = frame_b[1] - frame_a[1]
    T_true = np.array([*in_frame(frame_a, frame_b[0]), wrap(theta)])
    tail = np.concatenate(
        [
            [*in_frame(frame_a, pose_b_w[:2]), wrap(pose_b_w[2] - frame_a[1])],
            in_frame(frame_a, pts[6]),
            in_frame(frame_a, pts[7]),
        ]
    )
    return (truth_a, P_a, ids_a, truth_b, P_b, ids_b), np.concatenate([truth_a, tail]), T_true


def reference(x_a, P_a, x_b, P_b):
    """least_squares on (u_a, t, theta, b's pose, b's points 6 and 7), whitened."""
    Wa = np.linalg.inv(np.linalg.cholesky(P_a))
    Wb = np.linalg.inv(np.linalg.cholesky(P_b))
    na = x_a.size

    def u_b_of(z):
        u_a, t, th = z[:na], z[na : na + 2], z[na + 2]
        pose_b, others = z[na + 3 : na + 6], z[na + 6 :]
        common = [rot(th).T @ (u_a[3 + 2 * i : 5 + 2 * i] - t) for i in (2, 3, 4)]
        return u_a, np.concatenate([pose_b, *common, others])

    def residual(z):
        u_a, u_b = u_b_of(z)
        ra, rb = u_a - x_a, u_b - x_b
        ra[2], rb[2] = wrap(ra[2]), wrap(rb[2])
        return np.concatenate([Wa @ ra, Wb @ rb])

    def output(z):
        u_a, t, th = z[:na], z[na : na + 2], z[na + 2]
        pose_b, others = z[na + 3 : na + 6], z[na + 6 :].reshape(-1, 2)
        tail = [rot(th) @ pose_b[:2] + t, [pose_b[2] + th]] + [rot(th) @ p + t for p in others]
        return np.concatenate([u_a] + [np.asarray(v) for v in tail])

    # a start near the truth: theta from points 3 -> 4 in both maps
    d_a, d_b = x_a[7:9] - x_a[5:7], x_b[5:7] - x_b[3:5]
    th0 = math.atan2(d_a[1], d_a[0]) - math.atan2(d_b[1], d_b[0])
    t0 = x_a[5:7] - rot(th0) @ x_b[3:5]
    z0 = np.concatenate([x_a, t0, [th0], x_b[:3], x_b[9:]])
    sol = least_squares(residual, z0, jac="3-point", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    cov_z = np.linalg.inv(sol.jac.T @ sol.jac)
    eps = 1e-6
    G = np.stack(
        [
            (output(sol.x + eps * e) - output(sol.x - eps * e)) / (2 * eps)
            for e in np.eye(sol.x.size)
        ],
        axis=1,
    )
    return output(sol.x), G @ cov_z @ G.T, sol.x[na : na + 3]


@pytest.mark.parametrize("seed", [0, 1])
def test_fused_map_is_the_least_squares_optimum_with_its_covariance(seed):
    (x_a, P_a, ids_a, x_b, P_b, ids_b), truth, _ = scenario(seed)
    rng = np.random.default_rng(10 + seed)
    x_a = x_a + np.linalg.cholesky(P_a) @ rng.standard_normal(x_a.size)
    x_b = x_b + np.linalg.cholesky(P_b) @ rng.standard_normal(x_b.size)
    fused = fuse_two(x_a, P_a, ids_a, x_b, P_b, ids_b, [3, 4, 5])
    mean_ref, cov_ref, T_ref = reference(x_a, P_a, x_b, P_b)
    assert fused.ids_b == [6, 7]
    d = fused.x - mean_ref
    d[[2, x_a.size + 2]] = [wrap(v) for v in d[[2, x_a.size + 2]]]
    np.testing.assert_allclose(d, 0.0, atol=1e-6)
    scale = np.sqrt(np.outer(np.diag(cov_ref), np.diag(cov_ref)))
    assert np.max(np.abs(fused.P - cov_ref) / scale) < 1e-6
    np.testing.assert_allclose(fused.T[:2], T_ref[:2], atol=1e-6)


def test_fused_map_holds_the_truth_over_samples():
    """NEES of the whole fused map (29 dof) over 300 draws of the two maps' noise:
    mean inside the two-sided 99 % chi-square bounds."""
    (x_a0, P_a, ids_a, x_b0, P_b, ids_b), truth, T_true = scenario(2)
    rng = np.random.default_rng(4)
    values, values_T = [], []
    n = 300
    for _ in range(n):
        x_a = x_a0 + np.linalg.cholesky(P_a) @ rng.standard_normal(x_a0.size)
        x_b = x_b0 + np.linalg.cholesky(P_b) @ rng.standard_normal(x_b0.size)
        f = fuse_two(x_a, P_a, ids_a, x_b, P_b, ids_b, [3, 4, 5])
        e = f.x - truth
        for i in (2, x_a0.size + 2):
            e[i] = wrap(e[i])
        values.append(e @ np.linalg.solve(f.P, e))
        eT = f.T - T_true
        eT[2] = wrap(eT[2])
        values_T.append(eT @ np.linalg.solve(f.P_T, eT))
    dof = truth.size
    lo, hi = chi2.ppf([0.005, 0.995], dof * n) / n
    assert lo <= np.mean(values) <= hi, (np.mean(values), lo, hi)
    lo, hi = chi2.ppf([0.005, 0.995], 3 * n) / n
    assert lo <= np.mean(values_T) <= hi, (np.mean(values_T), lo, hi)
