"""SE(2) transforms and relative poses without a compass (issue 11, slice 3): Jacobians
against finite differences, covariances (relay, mutual sighting, common landmarks)
against Monte Carlo sampling of the true inputs' noise."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from numeric import numeric_jacobian

from maslam_robot import models, se2
from maslam_robot.consistency import nees
from maslam_robot.rendezvous import from_landmarks, mutual_sighting


def test_se2_jacobians_match_finite_differences():
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = np.array([*rng.uniform(-5, 5, 2), rng.uniform(-3, 3)])
        b = np.array([*rng.uniform(-5, 5, 2), rng.uniform(-3, 3)])
        p = rng.uniform(-5, 5, 2)
        T, J1, J2 = se2.compose(a, b)
        np.testing.assert_allclose(
            J1, numeric_jacobian(lambda q: se2.compose(q, b)[0], a), atol=1e-7
        )
        np.testing.assert_allclose(
            J2, numeric_jacobian(lambda q: se2.compose(a, q)[0], b), atol=1e-7
        )
        inv, J = se2.inverse(a)
        np.testing.assert_allclose(J, numeric_jacobian(lambda q: se2.inverse(q)[0], a), atol=1e-7)
        np.testing.assert_allclose(se2.compose(a, inv)[0], 0.0, atol=1e-12)
        q, JT, Jp = se2.transform_point(a, p)
        np.testing.assert_allclose(
            JT, numeric_jacobian(lambda s: se2.transform_point(s, p)[0], a), atol=1e-7
        )
        np.testing.assert_allclose(
            Jp, numeric_jacobian(lambda s: se2.transform_point(a, s)[0], p), atol=1e-7
        )
        # composing transforms is transforming points one after the other
        np.testing.assert_allclose(
            se2.transform_point(T, p)[0],
            se2.transform_point(a, se2.transform_point(b, p)[0])[0],
            atol=1e-12,
        )


def sample(rng, mean, P, n):
    w, U = np.linalg.eigh(P)  # P may be singular (a turn-free move keeps the heading)
    L = U * np.sqrt(np.clip(w, 0.0, None))
    return mean + rng.standard_normal((n, len(mean))) @ L.T


def check_against_samples(errors, Ps, P_pred, dof=3):
    """Errors over trials: mean NEES inside the two-sided 99 % chi-square bounds, and
    the sample covariance equal to the predicted (first-order) one to 12 % (relative to
    the standard deviations: about 4 sampling errors)."""
    n = len(errors)
    mean_nees = np.mean([nees(e, P)[0] for e, P in zip(errors, Ps)])
    lo, hi = chi2.ppf([0.005, 0.995], dof * n) / n
    assert lo <= mean_nees <= hi, (mean_nees, lo, hi)
    C = np.cov(np.array(errors).T)
    scale = np.sqrt(np.outer(np.diag(P_pred), np.diag(P_pred)))
    assert np.max(np.abs(C - P_pred) / scale) < 0.12, (C, P_pred)


def test_relay_covariance_matches_a_monte_carlo():
    rng = np.random.default_rng(1)
    T_ab, T_bc = np.array([4.0, -1.0, 0.7]), np.array([3.0, 2.0, -2.0])
    P_ab = np.diag([0.02, 0.03, 0.004])
    P_bc = np.array([[0.03, 0.01, 0.002], [0.01, 0.02, 0.0], [0.002, 0.0, 0.003]])
    T_ac_true = se2.compose(T_ab, T_bc)[0]
    errors, Ps = [], []
    for a, b in zip(sample(rng, T_ab, P_ab, 4000), sample(rng, T_bc, P_bc, 4000)):
        T, P = se2.compose_with_covariance(a, P_ab, b, P_bc)
        errors.append(se2.pose_error(T, T_ac_true))
        Ps.append(P)
    check_against_samples(errors, Ps, se2.compose_with_covariance(T_ab, P_ab, T_bc, P_bc)[1])


def sighting_case():
    """First robot (frame F) at x_f1 looks at the second, then moves 0.8 m; the second
    (frame S, turned by 2 rad and shifted) looks back at it."""
    T_FS = np.array([3.0, -1.0, 2.0])
    x_f1 = np.array([1.0, 2.0, 0.3])
    x_f2 = models.move_pose(x_f1, 0.8)
    p_s_in_F = x_f1[:2] + 3.0 * np.array([math.cos(1.1), math.sin(1.1)])
    T_SF = se2.inverse(T_FS)[0]
    x_s = np.array([*se2.transform_point(T_SF, p_s_in_F)[0], -2.5])
    # the first robot's two poses: correlated (the second is the first moved)
    A = np.array([[0.05, 0.0, 0.0], [0.01, 0.04, 0.0], [0.0, 0.0, 0.03]])
    P_f1 = A @ A.T
    Jm = models.move_jacobian(x_f1[2], 0.8)
    P_first = np.zeros((6, 6))
    P_first[:3, :3] = P_f1
    P_first[:3, 3:] = P_f1 @ Jm.T
    P_first[3:, :3] = Jm @ P_f1
    P_first[3:, 3:] = Jm @ P_f1 @ Jm.T + np.diag([0.02**2, 0.01**2, 0.0])
    P_s = np.diag([0.06, 0.05, 0.02]) ** 2
    return T_FS, np.concatenate([x_f1, x_f2]), P_first, x_s, P_s


@pytest.mark.parametrize("model", [models.RANGE_BEARING, models.DXDY_ROBOT])
def test_mutual_sighting_matches_a_monte_carlo(model):
    T_FS, x_first, P_first, x_s, P_s = sighting_case()
    sigma_b = 0.01 if model == models.RANGE_BEARING else 0.0
    R = models.measurement_covariance(model, 0.03, sigma_b)
    T_SF = se2.inverse(T_FS)[0]
    z1 = models.predict_measurements(
        model, x_first[:3], se2.transform_point(T_FS, x_s[:2])[0][None]
    )[0][0]
    z2 = models.predict_measurements(model, x_s, se2.transform_point(T_SF, x_first[3:5])[0][None])[
        0
    ][0]
    # noise free: the truth, exactly
    exact = mutual_sighting(model, x_first, P_first, x_s, P_s, z1, R, z2, R)
    np.testing.assert_allclose(exact.T, T_FS, atol=1e-9)
    rng = np.random.default_rng(2)
    n = 1200
    fs, ss = sample(rng, x_first, P_first, n), sample(rng, x_s, P_s, n)
    z1s, z2s = sample(rng, z1, R, n), sample(rng, z2, R, n)
    errors, Ps, biased = [], [], []
    for f, s, a, b in zip(fs, ss, z1s, z2s):
        est = mutual_sighting(model, f, P_first, s, P_s, a, R, b, R)
        errors.append(se2.pose_error(est.T, T_FS))
        Ps.append(est.P)
        if len(biased) >= 200:
            continue
        # the move between the two looks ignored: x_f2 taken to be x_f1
        wrong = mutual_sighting(model, np.concatenate([f[:3], f[:3]]), P_first, s, P_s, a, R, b, R)
        biased.append(nees(se2.pose_error(wrong.T, T_FS), wrong.P)[0])
    check_against_samples(errors, Ps, exact.P)
    # the gains give the same covariance: G_z V G_z^T + G_q Q G_q^T
    V = np.zeros((4, 4))
    V[:2, :2] = V[2:, 2:] = R
    Q = np.zeros((9, 9))
    Q[:6, :6], Q[6:, 6:] = P_first, P_s
    np.testing.assert_allclose(
        exact.gain_z @ V @ exact.gain_z.T + exact.gain_inputs @ Q @ exact.gain_inputs.T,
        exact.P,
        rtol=1e-9,
        atol=1e-15,
    )
    assert np.mean(biased) > 10.0  # ignoring the motion: far over-confident


def test_relative_pose_from_common_landmarks_matches_a_monte_carlo():
    rng = np.random.default_rng(3)
    T_AB = np.array([-2.0, 5.0, -1.2])
    pts_b = np.array([[1.0, 1.0], [6.0, 2.0], [3.0, -4.0]])
    pts_a = np.array([se2.transform_point(T_AB, p)[0] for p in pts_b])
    P_a = np.kron(np.eye(3), np.diag([0.02, 0.03]) ** 2)
    P_a[0:2, 2:4] = P_a[2:4, 0:2] = 0.0002  # correlated in A's map
    P_b = np.kron(np.eye(3), np.diag([0.03, 0.02]) ** 2)
    for k in (2, 3):
        sl = slice(0, 2 * k)
        exact = from_landmarks(pts_a[:k], P_a[sl, sl], pts_b[:k], P_b[sl, sl])
        np.testing.assert_allclose(exact.T, T_AB, atol=1e-9)
        errors, Ps = [], []
        for a, b in zip(
            sample(rng, pts_a[:k].reshape(-1), P_a[sl, sl], 800),
            sample(rng, pts_b[:k].reshape(-1), P_b[sl, sl], 800),
        ):
            est = from_landmarks(a.reshape(-1, 2), P_a[sl, sl], b.reshape(-1, 2), P_b[sl, sl])
            errors.append(se2.pose_error(est.T, T_AB))
            Ps.append(est.P)
        check_against_samples(errors, Ps, exact.P)
    with pytest.raises(ValueError, match="k >= 2"):
        from_landmarks(pts_a[:1], P_a[:2, :2], pts_b[:1], P_b[:2, :2])


def test_coverage_pieces_move_by_rotation_and_translation():
    import shapely

    from maslam_robot.coverage import transform_se2, translate

    piece = shapely.Polygon([(0, 0), (2, 0), (2, 1), (0.5, 1.5)]).union(
        shapely.Point(5, 5).buffer(1)
    )
    T = np.array([3.0, -2.0, 2.1])
    moved = transform_se2(piece, T)
    for ring_a, ring_b in zip(shapely.get_parts(piece), shapely.get_parts(moved)):
        a = np.array(ring_a.exterior.coords)
        b = np.array(ring_b.exterior.coords)
        np.testing.assert_allclose(b, [se2.transform_point(T, p)[0] for p in a], atol=1e-12)
    assert moved.area == pytest.approx(piece.area, rel=1e-12)  # rigid
    # no rotation: the compass mode's translation
    assert transform_se2(piece, [3.0, -2.0, 0.0]).equals_exact(
        translate(piece, [3.0, -2.0]), 1e-12
    )
