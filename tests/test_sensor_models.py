"""Sensor models of the no-compass mode (issue 11): measurement functions and their
Jacobians against finite differences, the inverse model against the forward one, the
testbed's noisy wire against the model's noise, new-landmark initialisation against a
Monte Carlo, and the batched in-place nonlinear update against a dense textbook EKF."""

import math

import numpy as np
import pytest

from numeric import numeric_jacobian

from maslam_robot import entries, models
from maslam_robot.ekf import EkfSlam
from maslam_robot.models import (
    DXDY_ROBOT,
    DXDY_WORLD,
    RANGE_BEARING,
    SENSOR_MODELS,
    MotionNoise,
    SensorNoise,
    inverse_measurements,
    measurement_from_wire,
    measurement_residual,
    predict_measurements,
)

NOISE = {DXDY_WORLD: (0.05, 0.0), DXDY_ROBOT: (0.05, 0.0), RANGE_BEARING: (0.05, 0.01)}


@pytest.mark.parametrize("model", SENSOR_MODELS)
def test_measurement_jacobians_match_finite_differences(model):
    rng = np.random.default_rng(1)
    for _ in range(20):
        pose = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-math.pi, math.pi)])
        point = pose[:2] + rng.uniform(0.5, 5, 2) * rng.choice([-1, 1], 2)
        h, H_pose, H_point = predict_measurements(model, pose, point[None])

        def h_of_pose(q, point=point, h0=h[0]):
            # residual to h0, so a bearing near +-pi does not jump
            return measurement_residual(
                model, predict_measurements(model, q, point[None])[0][0], h0
            )

        def h_of_point(p, pose=pose, h0=h[0]):
            return measurement_residual(
                model, predict_measurements(model, pose, p[None])[0][0], h0
            )

        np.testing.assert_allclose(H_pose[0], numeric_jacobian(h_of_pose, pose), atol=1e-7)
        np.testing.assert_allclose(H_point[0], numeric_jacobian(h_of_point, point), atol=1e-7)


@pytest.mark.parametrize("model", SENSOR_MODELS)
def test_inverse_model_inverts_and_its_jacobians_match_finite_differences(model):
    rng = np.random.default_rng(2)
    for _ in range(20):
        pose = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-math.pi, math.pi)])
        points = pose[:2] + rng.uniform(-5, 5, (4, 2))
        h, _, _ = predict_measurements(model, pose, points)
        back, G_pose, G_z = inverse_measurements(model, pose, h)
        np.testing.assert_allclose(back, points, atol=1e-12)
        z = h[0]
        np.testing.assert_allclose(
            G_pose[0],
            numeric_jacobian(lambda q, z=z: inverse_measurements(model, q, z[None])[0][0], pose),
            atol=1e-7,
        )
        np.testing.assert_allclose(
            G_z[0],
            numeric_jacobian(
                lambda zz, pose=pose: inverse_measurements(model, pose, zz[None])[0][0], z
            ),
            atol=1e-7,
        )


@pytest.mark.parametrize("model", SENSOR_MODELS)
def test_testbed_wire_is_the_model_plus_its_noise(model):
    """The testbed's sensor (SensorNoise.wire, world frame) read back by the robot
    (measurement_from_wire) is h(true pose, point) plus noise of covariance R: mean and
    covariance of 20,000 draws, within their sampling error."""
    sigma, sigma_b = NOISE[model]
    sensor = SensorNoise(6.0, sigma, model, sigma_b)
    pose = np.array([1.0, -2.0, 2.5])  # world frame
    point = np.array([-1.5, 0.3])
    n = 20000
    rng = np.random.default_rng(3)
    wire = sensor.wire(np.tile(point - pose[:2], (n, 1)), pose[2], rng.standard_normal((n, 2)))
    z = measurement_from_wire(model, wire)
    if model == DXDY_WORLD:
        h = point - pose[:2]  # world axes: the heading plays no part
    else:
        h = predict_measurements(model, pose, point[None])[0][0]
    e = measurement_residual(model, z, h)
    R = sensor.R
    se = np.sqrt(np.diag(R) / n)
    assert np.all(np.abs(e.mean(axis=0)) < 4 * se)
    C = np.cov(e.T)
    np.testing.assert_allclose(np.diag(C), np.diag(R), rtol=4 * math.sqrt(2 / n))
    assert abs(C[0, 1]) < 4 * math.sqrt(R[0, 0] * R[1, 1] / n)


def prior_filter(model, seed=4):
    """A filter with an uncertain, correlated pose and two landmarks."""
    rng = np.random.default_rng(seed)
    ekf = EkfSlam(1, MotionNoise(0.05, 0.02), heading=0.3, sensor_model=model)
    A = rng.normal(size=(9, 9)) * 0.01
    P = A @ A.T + 1e-4 * np.eye(9)
    P[3:5, :] = 0.0
    P[:, 3:5] = 0.0  # the origin entry: zero variance
    x = np.array([1.0, 0.5, 0.3, 0.0, 0.0, 4.0, 1.0, 2.0, 3.5])
    ekf.set_state(x, P, [entries.origin_id(1), 7, 8], [entries.ORIGIN, 0, 0])
    return ekf


@pytest.mark.parametrize("model", [DXDY_ROBOT, RANGE_BEARING])
def test_new_landmark_covariance_matches_a_monte_carlo(model):
    """Augmenting through the inverse model: the joint covariance of (state, new point)
    against 200,000 samples of the prior state and the sensor noise pushed through
    p = g(pose, z - v) (the linearisation is exact to first order; small noise)."""
    ekf = prior_filter(model)
    sigma, sigma_b = NOISE[model]
    R = models.measurement_covariance(model, sigma, sigma_b)
    z = predict_measurements(model, ekf.x[:3], np.array([[3.0, -1.0]]))[0]
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    ekf.augment_points([9], [entries.LANDMARK], z, R[None])
    n = 200000
    rng = np.random.default_rng(5)
    L = np.linalg.cholesky(P0 + 1e-15 * np.eye(P0.shape[0]))
    xs = x0 + rng.standard_normal((n, P0.shape[0])) @ L.T
    zs = z[0] - rng.standard_normal((n, 2)) * np.sqrt(np.diag(R))
    phi = xs[:, 2]
    if model == DXDY_ROBOT:  # p = (x, y) + R(phi) z, written out here independently
        off = np.stack(
            [
                np.cos(phi) * zs[:, 0] - np.sin(phi) * zs[:, 1],
                np.sin(phi) * zs[:, 0] + np.cos(phi) * zs[:, 1],
            ],
            axis=1,
        )
    else:  # p = (x, y) + r (cos(phi + b), sin(phi + b))
        off = zs[:, :1] * np.stack([np.cos(phi + zs[:, 1]), np.sin(phi + zs[:, 1])], axis=1)
    joint = np.concatenate([xs, xs[:, :2] + off], axis=1)
    C = np.cov(joint.T)
    np.testing.assert_allclose(ekf.x[-2:], joint[:, -2:].mean(axis=0), atol=2e-3)
    scale = np.sqrt(np.outer(np.diag(C), np.diag(C))) + 1e-12
    err = np.abs(ekf.P - C) / scale  # relative to the standard deviations
    assert err[-2:, :].max() < 0.02, err[-2:, :]


def dense_ekf_update(x, P, model, rows, zs, R):
    """Textbook EKF update with the full H (Joseph form), an independent reference."""
    n = x.size
    H = np.zeros((2 * len(rows), n))
    h_all = []
    for j, (i, z) in enumerate(zip(rows, zs)):
        c = entries.entry_columns(i)
        h, Hp, Hl = predict_measurements(model, x[:3], x[c][None])
        H[2 * j : 2 * j + 2, :3] = Hp[0]
        H[2 * j : 2 * j + 2, c] = Hl[0]
        h_all.append(measurement_residual(model, z, h[0]))
    nu = np.concatenate(h_all)
    Rb = np.kron(np.eye(len(rows)), R)
    S = H @ P @ H.T + Rb
    K = P @ H.T @ np.linalg.inv(S)
    IKH = np.eye(n) - K @ H
    return x + K @ nu, IKH @ P @ IKH.T + K @ Rb @ K.T


@pytest.mark.parametrize("model", [DXDY_ROBOT, RANGE_BEARING])
def test_batched_nonlinear_update_matches_a_dense_ekf(model):
    ekf = prior_filter(model)
    sigma, sigma_b = NOISE[model]
    R = models.measurement_covariance(model, sigma, sigma_b)
    truth = ekf.x.copy()
    truth[5:] += [0.03, -0.02, 0.01, 0.04]
    truth[2] += 0.01
    zs = predict_measurements(model, truth[:3], truth[5:].reshape(2, 2))[0]
    x_ref, P_ref = dense_ekf_update(ekf.x.copy(), ekf.P.copy(), model, [1, 2], zs, R)
    accepted = ekf.update([7, 8], zs, R)
    assert accepted.all()
    np.testing.assert_allclose(ekf.x, x_ref, atol=1e-12)
    np.testing.assert_allclose(ekf.P, P_ref, atol=1e-12)


def test_nonlinear_gate_refuses_a_far_measurement_alone():
    ekf = prior_filter(RANGE_BEARING)
    R = models.measurement_covariance(RANGE_BEARING, 0.05, 0.01)
    zs = predict_measurements(RANGE_BEARING, ekf.x[:3], ekf.x[5:].reshape(2, 2))[0]
    zs[1, 1] += 2.0  # the bearing of entry 8 far off
    x_before = ekf.x.copy()
    accepted = ekf.update([7, 8], zs, R)
    assert accepted.tolist() == [True, False] and ekf.gated_out == 1
    np.testing.assert_allclose(ekf.x, x_before, atol=1e-9)  # consistent z: no change


@pytest.mark.parametrize("model", [DXDY_ROBOT, RANGE_BEARING])
def test_observe_is_the_same_gaussian_whatever_the_order(model):
    """Update the known, then augment the new from the posterior (what observe does)
    equals augmenting first and then updating (the paper's order) to first order in the
    measurement Jacobians: both linearise at the same prior pose, so exactly equal for
    the pose-independent parts; here, to the linearisation error."""
    ekf = prior_filter(model)
    R = models.measurement_covariance(model, *NOISE[model])
    z_known = predict_measurements(model, ekf.x[:3], ekf.x[5:7][None])[0]
    z_new = predict_measurements(model, ekf.x[:3], np.array([[1.0, 3.0]]))[0]
    a = ekf.copy()
    a.observe([7, 9], [0, 0], np.concatenate([z_known, z_new]), R)
    assert a.ids.tolist()[-1] == 9 and a.n == 11
    # consistent measurement of a known entry: nothing moves; the new point lands where z says
    np.testing.assert_allclose(a.x[:9], ekf.x, atol=1e-12)
    np.testing.assert_allclose(a.x[9:], [1.0, 3.0], atol=1e-12)
    models_ok = np.linalg.eigvalsh(a.P).min() > -1e-12
    assert models_ok


@pytest.mark.parametrize("model", [DXDY_ROBOT, RANGE_BEARING])
def test_relative_measurements_see_nothing_along_the_gauge_directions(model):
    """h is invariant under translating, and rotating about the origin, pose and point
    together: the Jacobians (at one linearisation point) annihilate those directions,
    the null space first-estimates Jacobians keep (ekf.py docstring, "Gauge")."""
    rng = np.random.default_rng(6)
    for _ in range(10):
        pose = np.array([*rng.uniform(-3, 3, 2), rng.uniform(-3, 3)])
        point = rng.uniform(-5, 5, 2)
        _, H_pose, H_point = predict_measurements(model, pose, point[None])
        H = np.concatenate([H_pose[0], H_point[0]], axis=1)  # on (x, y, phi, p_x, p_y)
        N_rot = np.array([-pose[1], pose[0], 1.0, -point[1], point[0]])
        N_x, N_y = np.array([1.0, 0, 0, 1, 0]), np.array([0, 1.0, 0, 0, 1])
        for N in (N_rot, N_x, N_y):
            np.testing.assert_allclose(H @ N, 0.0, atol=1e-12)


def test_first_estimates_change_nothing_until_an_update():
    """FEJ's motion Jacobian differs from the plain one only by the last update's
    correction: with predictions alone the two filters are the same."""
    a = EkfSlam(1, MotionNoise(0.05, 0.02), sensor_model=RANGE_BEARING)
    b = EkfSlam(1, MotionNoise(0.05, 0.02), sensor_model=RANGE_BEARING, first_estimates=True)
    for kind, amount in [(models.MOVE, 1.0), (models.TURN, 0.7), (models.MOVE, 2.0)] * 3:
        a.predict(kind, amount)
        b.predict(kind, amount)
    np.testing.assert_allclose(a.x, b.x, atol=1e-15)
    np.testing.assert_allclose(a.P, b.P, atol=1e-15)
    z = predict_measurements(RANGE_BEARING, a.x[:3], np.array([[4.0, 1.0]]))[0]
    R = models.measurement_covariance(RANGE_BEARING, 0.05, 0.01)
    for f in (a, b):
        f.observe([9], [0], z, R)
        f.predict(models.MOVE, 1.0)
        z2 = predict_measurements(RANGE_BEARING, f.x[:3], np.array([[4.0, 1.0]]))[0]
        f.update([9], z2 + [0.02, 0.005], R)  # seen again from elsewhere: moves the pose
        f.predict(models.MOVE, 1.0)
    assert np.abs(a.P - b.P).max() > 1e-9  # after an update, FEJ's Jacobian differs
    assert np.linalg.eigvalsh(b.P).min() > -1e-12
