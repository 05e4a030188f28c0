"""Tests of maslam_robot.ekf against independent references.

References: central finite differences, Monte Carlo of the initialisation, and a dense
EKF (full A, full J for augmentation, filterpy.kalman.update with the full H, Joseph
form) run side by side with the filter.  All randomness from seeded default_rng.
"""

import math
import tracemalloc

import numpy as np
import pytest
from filterpy.kalman import update as dense_update

from maslam_robot import entries, models
from maslam_robot.ekf import (
    EkfSlam,
    ObserveResult,
    _subtract_gram_chunked,
    check_covariance,
    entry_cols,
)

NOISE = models.MotionNoise(forward=0.05, turn=0.03)


# ----------------------------------------------------------------- dense reference
def displacement_moments(phi, s2, f, s_f):
    """Moments of the displacement f (1 + e) (cos, sin)(phi + d), e ~ N(0, s_f^2),
    d ~ N(0, s2), by Gauss-Hermite quadrature (independent of models.move_moments'
    closed form): the mean, the Jacobian column for the heading (Stein's lemma:
    Cov(state, displacement) = Cov(state, d) E[d displacement / d phi]) and the noise
    part Q (the displacement's covariance minus what the heading explains)."""
    t, wq = np.polynomial.hermite_e.hermegauss(60)
    wq = wq / wq.sum()
    W = np.stack([np.cos(phi + math.sqrt(s2) * t), np.sin(phi + math.sqrt(s2) * t)])
    mean_w = W @ wq
    cov_w = (W * wq) @ W.T * (1 + s_f**2) - np.outer(mean_w, mean_w)
    deriv = f * (np.stack([-W[1], W[0]]) @ wq)
    return f * mean_w, deriv, f * f * cov_w - s2 * np.outer(deriv, deriv)


class DenseEkf:
    """Textbook dense EKF-SLAM with the same model, written without the filter's code."""

    def __init__(self, heading, s_f, s_t):
        self.x = np.array([0.0, 0.0, heading, 0.0, 0.0])
        self.P = np.zeros((5, 5))
        self.ids = [entries.origin_id(1)]
        self.s_f, self.s_t = s_f, s_t

    def move(self, f):
        n = self.x.size
        mean, deriv, Q2 = displacement_moments(self.x[2], self.P[2, 2], f, self.s_f)
        A = np.eye(n)
        A[0:2, 2] = deriv
        Q = np.zeros((n, n))
        Q[:2, :2] = Q2
        self.x[:2] += mean
        self.P = A @ self.P @ A.T + Q

    def turn(self, theta):
        self.x[2] = (self.x[2] + theta + math.pi) % (2 * math.pi) - math.pi
        self.P[2, 2] += (self.s_t * theta) ** 2

    def augment(self, ids, zs, Rs):
        n, a = self.x.size, len(ids)
        J = np.zeros((n + 2 * a, n))
        J[:n, :n] = np.eye(n)
        Rfull = np.zeros((n + 2 * a, n + 2 * a))
        for i in range(a):
            J[n + 2 * i : n + 2 * i + 2, 0:2] = np.eye(2)
            Rfull[n + 2 * i : n + 2 * i + 2, n + 2 * i : n + 2 * i + 2] = Rs[i]
        self.x = J @ self.x + np.concatenate([np.zeros(n), np.ravel(zs)])
        self.P = J @ self.P @ J.T + Rfull
        self.ids += list(ids)

    def H_of(self, ids):
        H = np.zeros((2 * len(ids), self.x.size))
        for a, e in enumerate(ids):
            c = 3 + 2 * self.ids.index(e)
            H[2 * a : 2 * a + 2, 0:2] = -np.eye(2)
            H[2 * a : 2 * a + 2, c : c + 2] += np.eye(2)
        return H

    def update(self, ids, zs, Rs):
        if not len(ids):
            return
        H = self.H_of(ids)
        R = np.zeros((2 * len(ids), 2 * len(ids)))
        for a in range(len(ids)):
            R[2 * a : 2 * a + 2, 2 * a : 2 * a + 2] = Rs[a]
        self.x, self.P = dense_update(self.x, self.P, np.ravel(zs), R, H)
        self.x[2] = (self.x[2] + math.pi) % (2 * math.pi) - math.pi


def random_spd(rng, d, scale=1.0):
    A = rng.standard_normal((d, d))
    return scale * (A @ A.T / d + 0.1 * np.eye(d))


def random_R(rng):
    """Per-measurement 2x2 noise, anisotropic and correlated."""
    return random_spd(rng, 2, scale=0.02)


def built_filter(rng, n_landmarks=6, gate_probability=0.999):
    """A filter with a non-trivial P: some motion, landmarks, updates."""
    ekf = EkfSlam(1, NOISE, heading=0.4, gate_probability=gate_probability)
    ekf.predict_move(2.0)
    ekf.predict_turn(0.7)
    ekf.predict_move(1.5)
    ids = list(range(1, n_landmarks + 1))
    ekf.augment_points(
        ids, entries.LANDMARK, rng.normal(0, 3, (n_landmarks, 2)), [random_R(rng) for _ in ids]
    )
    ekf.predict_turn(-1.2)
    ekf.predict_move(1.0)
    ekf.update(
        ids[:3],
        ekf.x[entry_cols([1, 2, 3])].reshape(3, 2) - ekf.x[:2] + rng.normal(0, 0.05, (3, 2)),
        [random_R(rng) for _ in range(3)],
    )
    return ekf


def empirical_cov_tolerance(Sigma, N, k=5.0):
    """k-sigma tolerance of a sample covariance:
    var(S_ij) = (Sigma_ii Sigma_jj + Sigma_ij^2) / N."""
    d = np.diag(Sigma)
    return k * np.sqrt((np.outer(d, d) + Sigma**2) / N) + 1e-12


def sample_gaussian(rng, mean, cov, N):
    """Samples of N(mean, cov) for a PSD (possibly singular) cov, via eigh."""
    w, V = np.linalg.eigh(cov)
    w[w < 1e-12 * max(w.max(), 1e-300)] = (
        0.0  # rounding-size eigenvalues: exact zeros (origin rows)
    )
    L = V * np.sqrt(w)
    return mean + rng.standard_normal((N, mean.size)) @ L.T


# -------------------------------------------------------------------- construction
def test_construction():
    ekf = EkfSlam(3, NOISE, heading=4.0)
    assert ekf.n == 5 and ekf.m == 1
    np.testing.assert_array_equal(ekf.x, [0, 0, models.wrap_angle(4.0), 0, 0])
    assert (
        ekf.P.shape == (5, 5)
        and not ekf.P.any()
        and ekf.P.flags.c_contiguous
        and ekf.P.dtype == np.float64
    )
    assert ekf.ids.tolist() == [entries.origin_id(3)] and ekf.kinds.tolist() == [entries.ORIGIN]
    assert ekf.index(entries.origin_id(3)) == 0 and ekf.index(99) is None
    assert ekf.gated_out == 0 and ekf.updates == 0 and ekf.last_nis == []


# ------------------------------------------------------------------------ motion
def test_move_jacobian_against_central_differences():
    rng = np.random.default_rng(1)
    for _ in range(20):
        pose = np.array([rng.normal(), rng.normal(), rng.uniform(-math.pi, math.pi)])
        f = rng.uniform(0.0, 3.0)
        h = 1e-6
        J_fd = np.empty((3, 3))
        for c in range(3):
            d = np.zeros(3)
            d[c] = h
            J_fd[:, c] = (models.move_pose(pose + d, f) - models.move_pose(pose - d, f)) / (2 * h)
        np.testing.assert_allclose(models.move_jacobian(pose[2], f), J_fd, atol=1e-8)


def test_prediction_against_dense():
    rng = np.random.default_rng(2)
    ekf = built_filter(rng)
    ref_x, ref_P = ekf.x.copy(), ekf.P.copy()
    n = ekf.n
    for step in range(10):
        if step % 2:
            f = rng.uniform(0, 2)
            mean, deriv, Q2 = displacement_moments(ref_x[2], ref_P[2, 2], f, NOISE.forward)
            A = np.eye(n)
            A[0:2, 2] = deriv
            Q = np.zeros((n, n))
            Q[:2, :2] = Q2
            ref_x[:2] += mean
            ref_P = A @ ref_P @ A.T + Q
            ekf.predict_move(f)
        else:
            th = rng.uniform(-3, 3)
            ref_x[2] = models.wrap_angle(ref_x[2] + th)
            ref_P[2, 2] += (NOISE.turn * th) ** 2
            ekf.predict_turn(th)
        np.testing.assert_allclose(ekf.x, ref_x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(ekf.P, ref_P, rtol=0, atol=1e-12)
        assert np.array_equal(ekf.P, ekf.P.T)  # mirrored, exactly symmetric in the pose rows/cols


def test_predict_dispatch():
    a, b = EkfSlam(1, NOISE), EkfSlam(1, NOISE)
    a.predict(models.MOVE, 1.0)
    a.predict(models.TURN, 0.5)
    a.predict(models.NONE, 0.0)
    b.predict_move(1.0)
    b.predict_turn(0.5)
    np.testing.assert_array_equal(a.x, b.x)
    np.testing.assert_array_equal(a.P, b.P)
    with pytest.raises(ValueError):
        a.predict(42, 1.0)


# --------------------------------------------------------------------- augmentation
def test_new_landmarks_against_monte_carlo():
    rng = np.random.default_rng(3)
    ekf = built_filter(rng, n_landmarks=4)
    x0, P0, n = ekf.x.copy(), ekf.P.copy(), ekf.n
    zs = np.array([[1.0, -2.0], [0.5, 3.0]])
    Rs = [random_R(rng), random_R(rng)]
    ekf.augment_points(
        [50, 51], [entries.LANDMARK, entries.UNIQUE_LANDMARK], zs, Rs, [[0.3, 0, 0], [0, 1, 0.1]]
    )
    # Monte Carlo of the initialisation: prior state, measurement noise -> new points.
    N = 200_000
    xs = sample_gaussian(rng, x0, P0, N)
    vs = [rng.multivariate_normal(np.zeros(2), R, N) for R in Rs]
    ps = [xs[:, 0:2] + z + v for z, v in zip(zs, vs)]
    joint = np.hstack([xs] + ps)
    emp = np.cov(joint, rowvar=False)
    assert ekf.n == n + 4 and ekf.P.flags.c_contiguous
    np.testing.assert_allclose(ekf.x[n:], np.ravel(x0[:2] + zs), atol=1e-12)
    assert np.all(np.abs(emp - ekf.P) <= empirical_cov_tolerance(ekf.P, N))
    # Exact structure (the formula of the docstring).
    np.testing.assert_array_equal(ekf.P[:n, :n], P0)
    np.testing.assert_allclose(ekf.P[n : n + 2, n : n + 2], P0[:2, :2] + Rs[0], atol=1e-15)
    np.testing.assert_allclose(ekf.P[n : n + 2, n + 2 : n + 4], P0[:2, :2], atol=1e-15)
    np.testing.assert_allclose(ekf.P[n : n + 2, :n], P0[:2, :], atol=1e-15)
    assert ekf.index(50) == ekf.m - 2 and ekf.index(51) == ekf.m - 1
    assert ekf.kinds[-2:].tolist() == [entries.LANDMARK, entries.UNIQUE_LANDMARK]
    np.testing.assert_array_equal(ekf.shapes[-1], [0, 1, 0.1])
    check_covariance(ekf.P)


def test_clone_position_against_monte_carlo():
    rng = np.random.default_rng(4)
    ekf = built_filter(rng, n_landmarks=3)
    x0, P0, n = ekf.x.copy(), ekf.P.copy(), ekf.n
    sid = entries.sighting_id(1, 7, 2)
    i = ekf.clone_position(sid)
    assert i == ekf.m - 1 and ekf.index(sid) == i and ekf.kinds[i] == entries.SIGHTING
    N = 100_000
    xs = sample_gaussian(rng, x0, P0, N)
    emp = np.cov(np.hstack([xs, xs[:, :2]]), rowvar=False)
    assert np.all(np.abs(emp - ekf.P) <= empirical_cov_tolerance(ekf.P, N))
    np.testing.assert_array_equal(ekf.x[n:], x0[:2])
    np.testing.assert_array_equal(ekf.P[n:, :n], P0[:2, :])
    np.testing.assert_array_equal(ekf.P[n:, n:], P0[:2, :2])


def test_augment_rejects_known_and_duplicate_ids():
    ekf = EkfSlam(1, NOISE)
    ekf.augment_points([5], entries.LANDMARK, [[1, 1]], np.eye(2))
    with pytest.raises(ValueError, match="already"):
        ekf.augment_points([5], entries.LANDMARK, [[1, 1]], np.eye(2))
    with pytest.raises(ValueError, match="duplicate"):
        ekf.augment_points([6, 6], entries.LANDMARK, [[1, 1], [2, 2]], np.eye(2))
    with pytest.raises(ValueError, match="kinds"):
        ekf.augment_points([7], 17, [[1, 1]], np.eye(2))
    assert ekf.m == 2


# ------------------------------------------------------------------------- updates
def test_batched_update_against_dense_reference():
    """50 predict/observe steps, changing visible sets, new landmarks appearing.

    The reference augments first, then updates (the paper's order); the filter updates
    first and augments from the posterior: both must give the same x and P.
    """
    rng = np.random.default_rng(5)
    landmarks = {i + 1: rng.uniform(-8, 8, 2) for i in range(25)}
    ekf = EkfSlam(1, NOISE, heading=0.3, gate_probability=1.0)
    ref = DenseEkf(0.3, NOISE.forward, NOISE.turn)
    true_pose = np.array([0.0, 0.0, 0.3])
    n_known_updates = 0
    for step in range(50):
        if step % 3 == 2:
            th = rng.uniform(-2.5, 2.5)
            true_pose = models.turn_pose(true_pose, NOISE.sample_actual(rng, models.TURN, th))
            ekf.predict_turn(th)
            ref.turn(th)
        else:
            f = rng.uniform(0.2, 1.5)
            true_pose = models.move_pose(true_pose, NOISE.sample_actual(rng, models.MOVE, f))
            ekf.predict_move(f)
            ref.move(f)
        near = [i for i, p in landmarks.items() if np.hypot(*(p - true_pose[:2])) < 7.0]
        seen = [i for i in near if rng.random() < 0.7]
        rng.shuffle(seen)
        Rs = [random_R(rng) for _ in seen]
        zs = np.array(
            [rng.multivariate_normal(landmarks[i] - true_pose[:2], R) for i, R in zip(seen, Rs)]
        ).reshape(-1, 2)
        new = [a for a, i in enumerate(seen) if i not in ref.ids]
        old = [a for a, i in enumerate(seen) if i in ref.ids]
        res = ekf.observe(seen, entries.LANDMARK, zs, Rs if Rs else np.zeros((0, 2, 2)))
        assert isinstance(res, ObserveResult)
        assert sorted(res.added) == sorted(seen[a] for a in new) and res.rejected == []
        ref.augment([seen[a] for a in new], zs[new], [Rs[a] for a in new])
        ref.update([seen[a] for a in old], zs[old], [Rs[a] for a in old])
        n_known_updates += bool(old)
        assert ekf.ids.tolist() == ref.ids
        np.testing.assert_allclose(ekf.x, ref.x, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ekf.P, ref.P, rtol=1e-9, atol=1e-9)
        assert ekf.P.flags.c_contiguous
    assert ekf.updates == n_known_updates >= 40 and ekf.m > 15 and ekf.gated_out == 0


def test_update_diagnostics_are_per_measurement_nis():
    rng = np.random.default_rng(6)
    ekf = built_filter(rng)
    ids = [2, 4, 5]
    Rs = [random_R(rng) for _ in ids]
    zs = np.array([ekf.entry_position(i) - ekf.x[:2] for i in ids]) + rng.normal(0, 0.1, (3, 2))
    P0, x0 = ekf.P.copy(), ekf.x.copy()
    acc = ekf.update(ids, zs, Rs)
    assert acc.all()
    nis, nus = [], []
    for i, z, R in zip(ids, zs, Rs):
        c = 3 + 2 * ekf.index(i)
        H = np.zeros((2, ekf.n))
        H[:, 0:2], H[:, c : c + 2] = -np.eye(2), np.eye(2)
        nu = z - H @ x0
        nus.append(nu)
        nis.append(nu @ np.linalg.solve(H @ P0 @ H.T + R, nu))
    np.testing.assert_allclose(ekf.last_nis, nis, rtol=1e-10)
    np.testing.assert_allclose(ekf.last_innovation, np.ravel(nus), rtol=1e-12)
    assert ekf.last_S.shape == (6, 6)


def test_same_entry_twice_in_one_batch_against_dense_reference():
    rng = np.random.default_rng(16)
    ekf = built_filter(rng, gate_probability=1.0)
    ids = [3, 5, 3]
    Rs = [random_R(rng) for _ in ids]
    zs = np.array([ekf.entry_position(i) - ekf.x[:2] for i in ids]) + rng.normal(0, 0.1, (3, 2))
    H = np.zeros((6, ekf.n))
    for a, i in enumerate(ids):
        H[2 * a : 2 * a + 2, 0:2] = -np.eye(2)
        H[2 * a : 2 * a + 2, 3 + 2 * ekf.index(i) : 5 + 2 * ekf.index(i)] = np.eye(2)
    R = np.zeros((6, 6))
    for a in range(3):
        R[2 * a : 2 * a + 2, 2 * a : 2 * a + 2] = Rs[a]
    x_ref, P_ref = dense_update(ekf.x.copy(), ekf.P.copy(), np.ravel(zs), R, H)
    assert ekf.update(ids, zs, Rs).all()
    np.testing.assert_allclose(ekf.x, x_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ekf.P, P_ref, rtol=1e-9, atol=1e-9)


def test_update_linear_against_dense_reference_correlated_R():
    rng = np.random.default_rng(7)
    ekf = built_filter(rng, n_landmarks=8)
    for trial in range(5):
        cols = rng.choice(ekf.n, size=7, replace=False)
        if trial == 4:
            cols[1] = cols[0]  # a repeated column is a sum in the full H
        m = 5
        Hs = rng.standard_normal((m, cols.size))
        R = random_spd(rng, m, scale=0.1)  # correlated
        H = np.zeros((m, ekf.n))
        np.add.at(H.T, cols, Hs.T)
        z = H @ ekf.x + rng.multivariate_normal(np.zeros(m), H @ ekf.P @ H.T + R)
        x_ref, P_ref = dense_update(ekf.x.copy(), ekf.P.copy(), z, R, H)
        x_ref[2] = models.wrap_angle(x_ref[2])
        assert ekf.update_linear(cols, Hs, z, R)
        np.testing.assert_allclose(ekf.x, x_ref, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(ekf.P, P_ref, rtol=1e-9, atol=1e-9)
        assert len(ekf.last_nis) == 1 and ekf.last_S.shape == (m, m)
    with pytest.raises(ValueError):
        ekf.update_linear([0, 1], np.eye(2), [0.0, 0.0, 0.0], np.eye(3))
    with pytest.raises(ValueError):
        ekf.update_linear([0, ekf.n], np.eye(2), [0.0, 0.0], np.eye(2))


def test_update_linear_gate():
    rng = np.random.default_rng(8)
    ekf = built_filter(rng)
    cols = ekf.cols_of([2, 3])
    Hs = np.hstack([np.eye(2), -np.eye(2)])
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    z_bad = Hs @ ekf.x[cols] + 1e3
    assert not ekf.update_linear(cols, Hs, z_bad, 0.01 * np.eye(2), gate=True)
    assert ekf.gated_out == 1
    np.testing.assert_array_equal(ekf.x, x0)
    np.testing.assert_array_equal(ekf.P, P0)
    assert ekf.update_linear(cols, Hs, Hs @ ekf.x[cols] + 0.01, 0.01 * np.eye(2), gate=True)


def test_update_input_validation():
    ekf = EkfSlam(1, NOISE)
    ekf.augment_points([5], entries.LANDMARK, [[1, 1]], np.eye(2))
    with pytest.raises(KeyError):
        ekf.update([123], [[1.0, 2.0]], np.eye(2))
    with pytest.raises(ValueError, match="positive definite"):
        ekf.update([5], [[1.0, 2.0]], np.diag([1.0, 0.0]))
    with pytest.raises(ValueError, match="symmetric"):
        ekf.update([5], [[1.0, 2.0]], np.array([[1.0, 0.5], [0.0, 1.0]]))
    with pytest.raises(ValueError, match="offsets"):
        ekf.update([5], [[1.0, 2.0], [3.0, 4.0]], np.eye(2))
    with pytest.raises(ValueError, match="semi-definite"):
        ekf.augment_points([6], entries.LANDMARK, [[1, 1]], -np.eye(2))


# ------------------------------------------------------------------------- gating
def test_gross_outlier_alone_leaves_state_bit_for_bit():
    rng = np.random.default_rng(9)
    ekf = built_filter(rng)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    buf, updates = ekf.P.ctypes.data, ekf.updates
    z = ekf.entry_position(4) - ekf.x[:2] + np.array([50.0, -40.0])
    res = ekf.observe([4], entries.LANDMARK, [z], 0.01 * np.eye(2))
    assert res.rejected == [4] and res.accepted == [] and res.added == []
    assert ekf.gated_out == 1 and ekf.updates == updates and ekf.last_nis == []
    assert ekf.P.ctypes.data == buf
    assert np.array_equal(ekf.x, x0) and np.array_equal(ekf.P, P0)


def test_outlier_in_a_batch_is_dropped_and_the_rest_fused():
    rng = np.random.default_rng(10)
    ekf = built_filter(rng)
    other = ekf.copy()
    good = {i: ekf.entry_position(i) - ekf.x[:2] + rng.normal(0, 0.05, 2) for i in (1, 3, 6)}
    R = 0.01 * np.eye(2)
    bad = ekf.entry_position(2) - ekf.x[:2] + 30.0
    acc = ekf.update([1, 2, 3, 6], [good[1], bad, good[3], good[6]], R)
    assert acc.tolist() == [True, False, True, True] and ekf.gated_out == 1
    other.update([1, 3, 6], [good[1], good[3], good[6]], R)
    assert other.gated_out == 0
    np.testing.assert_allclose(ekf.x, other.x, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(ekf.P, other.P, rtol=1e-13, atol=1e-13)


# -------------------------------------------------------------- long random run
def test_long_random_run_keeps_P_valid_and_heading_wrapped():
    rng = np.random.default_rng(11)
    landmarks = {i + 1: rng.uniform(-10, 10, 2) for i in range(20)}
    sensor = models.SensorNoise(range=6.0, sigma=0.1)
    ekf = EkfSlam(1, NOISE, heading=3.1)
    true_pose = np.array([0.0, 0.0, 3.1])
    for step in range(300):
        if rng.random() < 0.4:
            th = rng.uniform(-math.pi, math.pi)
            true_pose = models.turn_pose(true_pose, NOISE.sample_actual(rng, models.TURN, th))
            ekf.predict_turn(th)
        else:
            f = rng.uniform(0.0, 1.0)
            true_pose = models.move_pose(true_pose, NOISE.sample_actual(rng, models.MOVE, f))
            ekf.predict_move(f)
        ids = [i for i, p in landmarks.items() if np.hypot(*(p - true_pose[:2])) < sensor.range]
        zs = [sensor.sample(rng, landmarks[i] - true_pose[:2]) for i in ids]
        if ids and rng.random() < 0.1:
            zs[0] = zs[0] + 25.0  # an occasional gross outlier
        ekf.observe(ids, entries.LANDMARK, np.reshape(zs, (-1, 2)), sensor.R)
        if step % 50 == 25:
            ekf.clone_position(entries.sighting_id(1, step, 2))
        d = check_covariance(ekf.P)
        assert d["ok"] and d["asymmetry_rel"] <= 1e-9
        assert -math.pi < ekf.x[2] <= math.pi
        assert ekf.P.flags.c_contiguous
    assert ekf.gated_out >= 10 and ekf.m > 15


# ------------------------------------------------------------------ in place, memory
def _big_filter(rng, n_points=499):
    ekf = EkfSlam(1, NOISE, heading=0.2)
    ekf.predict_move(3.0)
    ekf.predict_turn(1.0)
    ekf.predict_move(2.0)
    ekf.augment_points(
        np.arange(1, n_points + 1),
        entries.LANDMARK,
        rng.uniform(-20, 20, (n_points, 2)),
        0.01 * np.eye(2),
    )
    return ekf


def test_update_is_in_place_and_allocates_little():
    rng = np.random.default_rng(12)
    ekf = _big_filter(rng)  # n = 3 + 2 * 500 = 1003
    assert ekf.n == 1003
    ids = rng.choice(np.arange(1, 500), size=10, replace=False)
    zs = np.array([ekf.entry_position(i) - ekf.x[:2] for i in ids]) + rng.normal(0, 0.05, (10, 2))
    P = ekf.P
    buf = P.ctypes.data
    ekf.update(ids, zs, 0.01 * np.eye(2))  # warm-up (scipy imports, caches)
    assert ekf.P is P and ekf.P.ctypes.data == buf
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        ekf.update(ids, zs, 0.01 * np.eye(2))
        ekf.predict_move(0.5)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert ekf.P is P and ekf.P.ctypes.data == buf and np.shares_memory(ekf.P, P)
    assert peak < 0.2 * P.nbytes, (peak, P.nbytes)


def test_chunked_fallback_matches_blas():
    rng = np.random.default_rng(13)
    A = random_spd(rng, 60)
    Wt = 0.1 * rng.standard_normal((6, 60))
    B = A.copy()
    _subtract_gram_chunked(B, Wt)
    np.testing.assert_allclose(B, A - Wt.T @ Wt, atol=1e-13)


# ------------------------------------------------------------------ state handling
def test_set_state_validation():
    rng = np.random.default_rng(14)
    ekf = EkfSlam(1, NOISE)
    P = random_spd(rng, 7)
    ekf.set_state(np.arange(7.0), P, [-1, 4], [entries.ORIGIN, entries.LANDMARK])
    assert ekf.n == 7 and ekf.m == 2 and ekf.index(4) == 1 and ekf.index(-1) == 0
    assert ekf.P is not P and ekf.P.flags.c_contiguous
    assert ekf.x[2] == models.wrap_angle(2.0)
    bad = [
        (dict(x=np.zeros(6)), "x has"),
        (dict(P=np.zeros((7, 6))), "square"),
        (dict(x=np.r_[np.zeros(6), np.nan]), "non-finite"),
        (dict(P=P + np.triu(np.ones((7, 7)), 1)), "symmetric"),
        (dict(ids=[4, 4]), "unique"),
        (dict(kinds=[0, 9]), "kinds"),
        (dict(shapes=np.zeros((3, 3))), "shapes"),
    ]
    for change, msg in bad:
        args = dict(
            x=np.zeros(7), P=P, ids=[-1, 4], kinds=[entries.ORIGIN, entries.LANDMARK], shapes=None
        )
        args.update(change)
        with pytest.raises(ValueError, match=msg):
            ekf.set_state(**args)
    assert ekf.index(4) == 1 and ekf.n == 7  # a failed set_state leaves the state alone


def test_copy_is_independent():
    rng = np.random.default_rng(15)
    ekf = built_filter(rng)
    c = ekf.copy()
    c.predict_move(1.0)
    c.augment_points([77], entries.LANDMARK, [[1, 1]], np.eye(2))
    assert ekf.index(77) is None and c.index(77) == c.m - 1
    assert not np.shares_memory(c.P, ekf.P) and c.n == ekf.n + 2
    np.testing.assert_array_equal(ekf.copy().P, ekf.P)


def test_check_covariance_detects_problems():
    assert check_covariance(np.zeros((5, 5)))["ok"]
    with pytest.raises(ValueError, match="symmetric"):
        check_covariance(np.array([[1.0, 0.5], [0.4, 1.0]]))
    with pytest.raises(ValueError, match="positive definite"):
        check_covariance(np.array([[1.0, 0.0], [0.0, -1e-6]]))
    with pytest.raises(ValueError, match="non-finite"):
        check_covariance(np.array([[np.inf]]))
    d = check_covariance(np.ones((2, 3)), raise_on_error=False)
    assert not d["ok"] and d["problems"]


# ------------------------------------------------------------------------- BLAS
def test_limit_blas_threads_reaches_numpy_and_scipy(monkeypatch):
    from maslam_robot import blas

    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.setenv(var, "0")  # restored after the test
    try:
        assert blas.limit_blas_threads(1)
        libs = blas.blas_threads()
        assert libs and all(t == 1 for _, t in libs)
        assert any("scipy" in (path or "") for path, _ in libs)
    finally:
        if blas._limiter is not None:
            blas._limiter.restore_original_limits()
    with pytest.raises(ValueError):
        blas.limit_blas_threads(0)
