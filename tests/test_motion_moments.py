"""The predicted covariance of a move, against the sampled truth.

The filter predicts a move with the exact first two moments for a Gaussian heading
(maslam_robot.models.move_moments); here 10^5 samples of a prior state (pose and a
landmark) go through the testbed's own motion model (MotionNoise.sample_actual and
move_pose, what the simulator does) and their mean and covariance must equal the
prediction within sampling error. The linearised prediction is the control: after a
large turn it claims a (lateral, heading) direction of almost no variance that the
samples leave, and the same check refuses it.
"""

import math

import numpy as np
import pytest

from maslam_robot import entries, models
from maslam_robot.ekf import EkfSlam

MOTION = models.MotionNoise(0.05, 0.02)
N = 100_000


def prior(heading: float, heading_sd: float):
    """Pose + origin + one landmark, correlated, with the given heading uncertainty."""
    x = np.array([1.0, -0.5, heading, 0.0, 0.0, 3.0, 2.0])
    L = np.zeros((7, 7))
    L[0, 0], L[1, 0], L[1, 1] = 0.05, 0.01, 0.04
    L[2, 2] = heading_sd
    L[5, 0], L[5, 5], L[6, 1], L[6, 2], L[6, 6] = 0.04, 0.03, 0.03, 0.2 * heading_sd, 0.03
    return x, L @ L.T


def predicted(x, P, distance):
    ekf = EkfSlam(1, MOTION, heading=float(x[2]))
    ekf.set_state(x, P, [entries.origin_id(1), 7], [entries.ORIGIN, entries.LANDMARK])
    ekf.predict_move(distance)
    return ekf.x.copy(), ekf.P.copy()


def linearised(x, P, distance):
    """The first-order prediction (the filter before the exact moments)."""
    A = np.eye(7)
    A[:3, :3] = models.move_jacobian(float(x[2]), distance)
    Q = np.zeros((7, 7))
    Q[:3, :3] = MOTION.Q_move(float(x[2]), distance)
    x2 = x.copy()
    x2[:3] = models.move_pose(x[:3], distance)
    return x2, A @ P @ A.T + Q


def sampled(x, P, distance, seed=0):
    """Through the testbed's motion model: actual distance f (1 + e_f), move_pose."""
    rng = np.random.default_rng(seed)
    X = rng.multivariate_normal(x, P, size=N, method="eigh")
    f = np.array([MOTION.sample_actual(rng, models.MOVE, distance) for _ in range(N)])
    out = X.copy()
    out[:, 0] += f * np.cos(X[:, 2])
    out[:, 1] += f * np.sin(X[:, 2])
    return out


def assert_moments_match(x_pred, P_pred, S, k=5.0):
    mean, C = S.mean(axis=0), np.cov(S.T)
    keep = [0, 1, 2, 5, 6]  # the origin entry is exactly zero
    d = np.sqrt(np.diag(P_pred)[keep])
    assert np.all(np.abs(mean[keep] - x_pred[keep]) <= k * d / math.sqrt(N) + 1e-12)
    Cp = P_pred[np.ix_(keep, keep)]
    tol = k * np.sqrt((np.outer(np.diag(Cp), np.diag(Cp)) + Cp**2) / N)
    assert np.all(np.abs(C[np.ix_(keep, keep)] - Cp) <= tol), (C[np.ix_(keep, keep)] - Cp) / tol


def smallest_direction_ratio(P_pred, S) -> float:
    """Sampled variance over predicted variance along the predicted pose block's
    least-variance direction (1 when the prediction is right, >> 1 when it claims a
    direction of almost no variance that the truth leaves)."""
    w, V = np.linalg.eigh(P_pred[:3, :3])
    v = V[:, 0]
    return float(np.var(S[:, :3] @ v) / max(w[0], 1e-300))


@pytest.mark.parametrize(
    "heading, heading_sd, distance",
    [(0.3, 0.02, 1.0), (math.pi - 0.01, 0.063, 5.0), (-math.pi + 0.02, 0.2, 3.0), (1.9, 0.5, 2.0)],
)
def test_one_move_matches_the_sampled_truth(heading, heading_sd, distance):
    x, P = prior(heading, heading_sd)
    x_pred, P_pred = predicted(x, P, distance)
    S = sampled(x, P, distance)
    assert_moments_match(x_pred, P_pred, S)
    assert 0.9 < smallest_direction_ratio(P_pred, S) < 1.1


def test_turn_then_straight_has_no_false_zero_variance_direction():
    """The issue's case: a robot at its origin (P = 0) turns by pi, then drives 5 m."""
    x = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 2.0])
    P = np.zeros((7, 7))
    P[5, 5] = P[6, 6] = 0.01
    ekf = EkfSlam(1, MOTION, heading=0.0)
    ekf.set_state(x, P, [entries.origin_id(1), 7], [entries.ORIGIN, entries.LANDMARK])
    ekf.predict_turn(math.pi)
    x_turned, P_turned = ekf.x.copy(), ekf.P.copy()
    ekf.predict_move(5.0)
    x_pred, P_pred = ekf.x.copy(), ekf.P.copy()
    # truth: the same two commands through the motion model
    rng = np.random.default_rng(3)
    X = rng.multivariate_normal(x, P, size=N, method="eigh")
    theta = math.pi * (1.0 + MOTION.turn * rng.standard_normal(N))
    X[:, 2] = X[:, 2] + theta  # left unwrapped around pi, the filter's wrapped mean
    f = 5.0 * (1.0 + MOTION.forward * rng.standard_normal(N))
    X[:, 0] += f * np.cos(X[:, 2])
    X[:, 1] += f * np.sin(X[:, 2])
    assert abs(x_turned[2] - math.pi) < 1e-12 and P_turned[2, 2] > 0
    assert_moments_match(x_pred, P_pred, X)
    assert 0.9 < smallest_direction_ratio(P_pred, X) < 1.1
    # the control: the linearised prediction's least-variance direction is far too tight
    x_lin, P_lin = linearised(x_turned, P_turned, 5.0)
    assert smallest_direction_ratio(P_lin, X) > 50.0


def test_without_heading_uncertainty_the_moments_are_the_linearisation():
    g, Q = models.move_moments(0.7, 2.0, 4.0 * (1 + 0.05**2), 0.0)
    assert g == 2.0
    np.testing.assert_allclose(Q, MOTION.Q_move(0.7, 2.0), atol=1e-15)


def test_small_heading_variance_gives_the_product_term():
    """Lateral variance of the noise part: (s_f f)^2 s^2 to leading order."""
    s2, f = 1e-4, 3.0
    _, Q = models.move_moments(0.0, f, f * f * (1 + 0.05**2), s2)
    assert Q[1, 1] == pytest.approx((0.05 * f) ** 2 * s2, rel=0.01)


# ---------------------------------------------------------------- the mode (no compass)
def test_mode_without_heading_uncertainty_is_the_linearisation():
    g, Q = models.move_mode_moments(0.7, 2.0, 4.0 * (1 + 0.05**2), 0.0)
    assert g == 2.0
    np.testing.assert_allclose(Q, MOTION.Q_move(0.7, 2.0), atol=1e-15)


def test_mode_keeps_the_product_term_and_is_psd():
    """The lateral noise is the product term (s_f f)^2 s^2 exactly, the moments' to
    leading order; Q is PSD for any heading variance (the moments' Q with the mode's
    distance would not be: its lateral part goes negative once s^2 > s_f^2)."""
    s2, f = 1e-4, 3.0
    _, Q = models.move_mode_moments(0.0, f, f * f * (1 + 0.05**2), s2)
    assert Q[1, 1] == pytest.approx((0.05 * f) ** 2 * s2, rel=1e-12)
    _, Q_moments = models.move_moments(0.0, f, f * f * (1 + 0.05**2), s2)
    assert Q[1, 1] == pytest.approx(Q_moments[1, 1], rel=0.01)
    rng = np.random.default_rng(5)
    for _ in range(200):
        phi, f, s2 = rng.uniform(-math.pi, math.pi), rng.uniform(0, 5), rng.uniform(0, 1)
        _, Q = models.move_mode_moments(phi, f, f * f * (1 + 0.05**2), s2)
        assert np.linalg.eigvalsh(Q).min() >= -1e-15 and np.allclose(Q, Q.T)
        assert np.all(Q[2, :] == 0.0)


def test_mode_turn_then_straight_has_no_false_zero_variance_direction():
    """The moments' reason to be (the turn by pi, then 5 m) holds at the mode too: its
    least-variance direction has the sampled variance, the covariance is the sampled one
    to second order in the heading's std (0.063 rad after the turn)."""
    x = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 2.0])
    P = np.zeros((7, 7))
    P[5, 5] = P[6, 6] = 0.01
    ekf = EkfSlam(1, MOTION, heading=0.0, move_prediction=models.MOVE_MODE)
    ekf.set_state(x, P, [entries.origin_id(1), 7], [entries.ORIGIN, entries.LANDMARK])
    ekf.predict_turn(math.pi)
    ekf.predict_move(5.0)
    assert ekf.x[0] == pytest.approx(-5.0, abs=1e-12)  # the mode: the full 5 m
    rng = np.random.default_rng(3)
    X = rng.multivariate_normal(x, P, size=N, method="eigh")
    X[:, 2] += math.pi * (1.0 + MOTION.turn * rng.standard_normal(N))
    f = 5.0 * (1.0 + MOTION.forward * rng.standard_normal(N))
    X[:, 0] += f * np.cos(X[:, 2])
    X[:, 1] += f * np.sin(X[:, 2])
    assert 0.9 < smallest_direction_ratio(ekf.P, X) < 1.1
    Cp, C = ekf.P[:3, :3], np.cov(X[:, :3].T)
    sampling = 5.0 * np.sqrt((np.outer(np.diag(Cp), np.diag(Cp)) + Cp**2) / N)
    assert np.all(np.abs(C - Cp) <= sampling + 0.01 * np.abs(Cp)), (C - Cp) / sampling


@pytest.mark.parametrize("prediction", [models.MOVE_MOMENTS, models.MOVE_MODE])
def test_what_the_sensor_sees_after_a_move_is_not_shortened(prediction):
    """Why the mode without a compass: in the robot's own axes a move is f straight
    ahead whatever the map-frame heading, so a landmark's (dx, dy) changes by (-f, 0) on
    average; sampled here through the testbed's motion model from a prior with a 0.2 rad
    heading std. The mode predicts exactly that change; the moments predict
    (-f exp(-s^2 / 2), 0), a bias of 2 % of the step here, the same sign every step,
    while a landmark placed from the robot (the inverse sensor model) is not shortened:
    the map's shape along the path is biased."""
    x, P = prior(0.4, 0.2)
    ekf = EkfSlam(
        1, MOTION, heading=0.4, sensor_model=models.DXDY_ROBOT, move_prediction=prediction
    )
    ekf.set_state(x, P, [entries.origin_id(1), 7], [entries.ORIGIN, entries.LANDMARK])
    h_before, _, _ = models.predict_measurements(models.DXDY_ROBOT, ekf.x[:3], ekf.x[5:7])
    ekf.predict_move(2.0)
    h_after, _, _ = models.predict_measurements(models.DXDY_ROBOT, ekf.x[:3], ekf.x[5:7])
    predicted_change = (h_after - h_before)[0]
    # the truth: prior samples moved by the testbed's motion model, seen in their own axes
    X = sampled(x, P, 0.0, seed=13)  # the prior samples, not moved
    Y = sampled(x, P, 2.0, seed=13)  # the same samples (same seed), moved 2 m
    change = np.stack(
        [
            models.predict_measurements(models.DXDY_ROBOT, Y[i, :3], Y[i, 5:7])[0][0]
            - models.predict_measurements(models.DXDY_ROBOT, X[i, :3], X[i, 5:7])[0][0]
            for i in range(0, N, 10)
        ]
    )
    se = change.std(axis=0) / math.sqrt(change.shape[0])
    np.testing.assert_allclose(change.mean(axis=0), [-2.0, 0.0], atol=5 * se.max() + 1e-12)
    shrink = 2.0 * (1.0 - math.exp(-0.5 * P[2, 2]))
    if prediction == models.MOVE_MODE:
        np.testing.assert_allclose(predicted_change, [-2.0, 0.0], atol=1e-12)
    else:
        np.testing.assert_allclose(predicted_change, [-2.0 + shrink, 0.0], atol=1e-12)
        assert shrink > 20 * se.max()  # the bias is far outside the truth's sampling error
