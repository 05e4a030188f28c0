"""Mutation-testing kills for maslam_robot.models (tools/mutation.py, docs/mutation.md).

Each test checks documented behaviour of the motion and sensor models against an
independent reference: the formulas of the module docstring computed here from scratch,
the same random draws taken from an identically seeded generator, or the range the
docstring promises.
"""

import math

import numpy as np
import pytest

from maslam_robot import models
from maslam_robot.models import MOVE, NONE, TURN, MotionNoise, SensorNoise


# ---------------------------------------------------------------- wrap_angle
@pytest.mark.parametrize("k", [-7, -3, -1, 1, 3, 7])
def test_wrap_angle_odd_multiples_of_pi_land_on_plus_pi(k):
    """(-pi, pi] is half-open: every odd multiple of pi (exactly representable ones) is +pi,
    never -pi."""
    a = k * math.pi
    w = models.wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert w == pytest.approx(math.pi, abs=1e-12)


def test_wrap_angle_minus_pi_is_plus_pi():
    assert models.wrap_angle(-math.pi) == math.pi
    assert models.wrap_angle(math.pi) == math.pi


def test_wrap_angle_random_against_atan2():
    rng = np.random.default_rng(3)
    for a in rng.uniform(-40.0, 40.0, 500):
        w = models.wrap_angle(float(a))
        assert -math.pi < w <= math.pi
        ref = math.atan2(math.sin(a), math.cos(a))
        assert math.isclose(math.cos(w), math.cos(ref), abs_tol=1e-12)
        assert math.isclose(math.sin(w), math.sin(ref), abs_tol=1e-12)


# ---------------------------------------------------------------- noise records
@pytest.mark.parametrize("forward, turn", [(-0.1, 0.1), (0.1, -0.1), (-0.1, -0.1)])
def test_motion_noise_refuses_negative_fractions(forward, turn):
    with pytest.raises(ValueError, match="must be >= 0"):
        MotionNoise(forward, turn)


def test_motion_noise_accepts_zero():
    MotionNoise(0.0, 0.0)


@pytest.mark.parametrize(
    "rng_, sigma", [(0.0, 0.1), (-1.0, 0.1), (1.0, 0.0), (1.0, -0.1), (0.0, 0.0)]
)
def test_sensor_noise_refuses_non_positive(rng_, sigma):
    with pytest.raises(ValueError, match="must be > 0"):
        SensorNoise(rng_, sigma)


@pytest.mark.parametrize("rng_, sigma", [(0.5, 0.05), (1e-3, 1e-6), (6.0, 0.3)])
def test_sensor_noise_accepts_positive(rng_, sigma):
    s = SensorNoise(rng_, sigma)
    np.testing.assert_array_equal(s.R, sigma**2 * np.eye(2))


# ---------------------------------------------------------------- samples
def test_sample_actual_is_the_documented_formula_for_the_same_draw():
    """f (1 + e_f) and theta (1 + e_t) with e ~ N(0, s^2): the same standard normal draw."""
    noise = MotionNoise(0.07, 0.03)
    for seed in range(5):
        ref = np.random.default_rng(seed)
        e = ref.standard_normal()
        got = noise.sample_actual(np.random.default_rng(seed), MOVE, 2.5)
        assert got == pytest.approx(2.5 * (1.0 + 0.07 * e), rel=1e-15)
        got = noise.sample_actual(np.random.default_rng(seed), TURN, -0.8)
        assert got == pytest.approx(-0.8 * (1.0 + 0.03 * e), rel=1e-15)


def test_sample_actual_none_does_not_move():
    noise = MotionNoise(0.07, 0.03)
    assert noise.sample_actual(np.random.default_rng(0), NONE, 3.0) == 0.0


def test_sensor_sample_is_offset_plus_sigma_draw():
    s = SensorNoise(6.0, 0.05)
    for seed in range(5):
        v = np.random.default_rng(seed).standard_normal(2)
        got = s.sample(np.random.default_rng(seed), (1.0, -2.0))
        np.testing.assert_allclose(got, np.array([1.0, -2.0]) + 0.05 * v, rtol=0, atol=1e-15)


# ---------------------------------------------------------------- Q_move
@pytest.mark.parametrize("heading", [0.0, 0.4, 2.0, -2.7, math.pi / 2])
@pytest.mark.parametrize("distance", [0.5, 1.0, 3.0])
def test_q_move_is_rank_one_along_the_heading(heading, distance):
    """Q_move = (s_f f)^2 u u^T, u = (cos phi, sin phi, 0), written out here."""
    noise = MotionNoise(0.05, 0.02)
    c, s = math.cos(heading), math.sin(heading)
    v = (0.05 * distance) ** 2
    ref = v * np.array([[c * c, c * s, 0.0], [c * s, s * s, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(noise.Q_move(heading, distance), ref, rtol=1e-12, atol=1e-18)


def test_q_move_is_the_exact_moments_at_zero_heading_variance():
    """The module docstring: with s = 0 the exact moments are exactly Q_move."""
    noise = MotionNoise(0.08, 0.02)
    for heading in (0.3, -1.2, 2.9):
        mu, m2 = noise.move_distance_moments(1.7)
        g, Q = models.move_moments(heading, mu, m2, 0.0)
        assert g == pytest.approx(1.7)
        np.testing.assert_allclose(noise.Q_move(heading, 1.7), Q, rtol=1e-9, atol=1e-15)


def test_q_move_against_monte_carlo_of_sample_actual():
    """The covariance of the displacement of many noisy moves (testbed side) is Q_move."""
    noise = MotionNoise(0.1, 0.0)
    heading, f = 0.9, 2.0
    rng = np.random.default_rng(11)
    d = np.array([noise.sample_actual(rng, MOVE, f) for _ in range(20000)])
    disp = np.stack([d * math.cos(heading), d * math.sin(heading), np.zeros_like(d)], axis=1)
    C = np.cov(disp.T)
    np.testing.assert_allclose(C, noise.Q_move(heading, f), atol=4e-4)
