"""Fast unit tests aimed at small realistic bugs that once passed the whole suite.

Each test names the planted bug it catches (issue "A test suite that catches real
bugs"): the chi-square gate with the wrong degrees of freedom or without the cross terms
of its innovation covariance, a heading left unwrapped after an update, R = sigma
instead of sigma^2, a reply that sends the requester its own map, a runner that plays one
round too few. References are independent: scipy's chi-square quantile, a dense Kalman
update written out here, sampling.
"""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from maslam_robot import entries
from maslam_robot.core import RobotConfig, RobotCore
from maslam_robot.ekf import EkfSlam
from maslam_robot.exchange import HeldMap, MapRequest
from maslam_robot.fusion import GaussianMap
from maslam_robot.models import Detection, MotionNoise
from maslam_testbed.runner import run_in_process
from maslam_testbed.world import load_world

from conftest import WORLDS

MOTION = MotionNoise(0.05, 0.02)
LANDMARK_ID = 7


def correlated_filter(gate_probability: float, heading: float = 0.3) -> EkfSlam:
    """A filter with pose, origin and one landmark, strongly correlated (cross terms
    between robot and landmark matter to the innovation covariance)."""
    ekf = EkfSlam(1, MOTION, heading=heading, gate_probability=gate_probability)
    x = np.array([0.4, -0.2, heading, 0.0, 0.0, 2.0, 1.0])
    L = np.array(
        [
            [0.30, 0.00, 0.00, 0, 0, 0.00, 0.00],
            [0.10, 0.25, 0.00, 0, 0, 0.00, 0.00],
            [0.05, 0.08, 0.12, 0, 0, 0.00, 0.00],
            [0.00, 0.00, 0.00, 0, 0, 0.00, 0.00],
            [0.00, 0.00, 0.00, 0, 0, 0.00, 0.00],
            [0.22, 0.05, 0.03, 0, 0, 0.15, 0.00],
            [0.04, 0.20, 0.02, 0, 0, 0.03, 0.12],
        ]
    )
    P = L @ L.T
    ids = [entries.origin_id(1), LANDMARK_ID]
    ekf.set_state(x, P, ids, [entries.ORIGIN, entries.LANDMARK])
    return ekf


def dense_H() -> np.ndarray:
    """z = p - r: the measurement matrix written out on the whole state."""
    H = np.zeros((2, 7))
    H[:, 0:2] = -np.eye(2)
    H[:, 5:7] = np.eye(2)
    return H


R = 0.2**2 * np.eye(2)


def innovation_covariance(ekf: EkfSlam) -> np.ndarray:
    H = dense_H()
    return H @ ekf.P @ H.T + R


# ------------------------------------------------------------------- the gate


@pytest.mark.parametrize("p", [0.9, 0.99, 0.999])
def test_gate_threshold_is_the_2_dof_quantile(p):
    """Catches the gate computed for 1 degree of freedom."""
    ekf = EkfSlam(1, MOTION, gate_probability=p)
    assert ekf.gate_threshold(2) == pytest.approx(chi2.ppf(p, 2), rel=1e-12)
    assert ekf.gate_threshold(2) > chi2.ppf(p, 1) * 1.2  # the two differ a lot


@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.0, 1.0), (0.6, -0.8)])
def test_detection_just_inside_the_gate_is_kept_just_outside_refused(direction):
    """Catches the wrong dof and an innovation covariance without its cross terms: the
    boundary is placed with the dense S = H P H^T + R computed here."""
    p = 0.99
    thr = chi2.ppf(p, 2)
    for scale, kept in ((1.0 - 1e-6, True), (1.0 + 1e-6, False)):
        ekf = correlated_filter(p)
        S = innovation_covariance(ekf)
        u = np.asarray(direction) / np.linalg.norm(direction)
        # nu = t u with nu^T S^-1 nu = scale * thr
        t = math.sqrt(scale * thr / float(u @ np.linalg.solve(S, u)))
        predicted = ekf.x[5:7] - ekf.x[0:2]
        accepted = ekf.update([LANDMARK_ID], [predicted + t * u], R)
        assert bool(accepted[0]) is kept
        assert ekf.gated_out == (0 if kept else 1)


def test_gate_refuses_the_fraction_1_minus_p_of_consistent_detections():
    p, n = 0.9, 4000
    rng = np.random.default_rng(11)
    ekf = correlated_filter(p)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    S = innovation_covariance(ekf)
    predicted = x0[5:7] - x0[0:2]
    refused = 0
    for nu in rng.multivariate_normal(np.zeros(2), S, size=n):
        ekf.set_state(x0, P0, ekf.ids, ekf.kinds)
        refused += int(not ekf.update([LANDMARK_ID], [predicted + nu], R)[0])
    sd = math.sqrt(n * p * (1 - p))
    assert abs(refused - n * (1 - p)) < 4 * sd, refused


def test_nis_of_an_accepted_detection_equals_the_dense_formula():
    ekf = correlated_filter(1.0)
    S = innovation_covariance(ekf)
    nu = np.array([0.31, -0.17])
    ekf.update([LANDMARK_ID], [ekf.x[5:7] - ekf.x[0:2] + nu], R)
    assert ekf.last_nis[0] == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-10)


# ------------------------------------------------------------ heading wrap


def test_update_that_pushes_the_heading_across_pi_leaves_it_wrapped():
    """Catches the heading left unwrapped after an update (it moves through its
    correlation with the robot's position)."""
    eps = 1e-3
    ekf = correlated_filter(1.0, heading=math.pi - eps)
    x0, P0 = ekf.x.copy(), ekf.P.copy()
    H = dense_H()
    S = H @ P0 @ H.T + R
    K = P0 @ H.T @ np.linalg.inv(S)
    # an innovation that raises the heading by 0.05 rad in the dense update
    g = K[2]
    nu = 0.05 * g / float(g @ g)
    ekf.update([LANDMARK_ID], [x0[5:7] - x0[0:2] + nu], R)
    expected = x0 + K @ nu
    assert expected[2] > math.pi  # the unwrapped dense result crossed +pi
    assert -math.pi < ekf.x[2] <= math.pi
    assert ekf.x[2] == pytest.approx(expected[2] - 2 * math.pi, abs=1e-9)
    np.testing.assert_allclose(ekf.x[[0, 1, 5, 6]], expected[[0, 1, 5, 6]], atol=1e-9)


# ------------------------------------------------------------ sensor noise


def test_a_new_landmark_gets_sigma_squared_not_sigma():
    """Catches R = sigma I instead of sigma^2 I in the robot's turn."""
    sigma = 0.3
    core = RobotCore(RobotConfig(1, 0.0, MOTION, sensor_sigma=sigma, commands=()))
    d = Detection(entries.DETECTED_LANDMARK, LANDMARK_ID, False, 1.0, 0.5, 0.2, 0.0, 0.0)
    core.take_turn(0, [d], [])
    i = core.ekf.index(LANDMARK_ID)
    block = core.ekf.P[entries.entry_slice(i), entries.entry_slice(i)]
    np.testing.assert_allclose(block, sigma**2 * np.eye(2), atol=1e-15)  # pose still exact
    np.testing.assert_allclose(core.ekf.x[entries.entry_slice(i)], [1.0, 0.5])


# ------------------------------------------------------------ exchange


def own_map_of(robot_id: int, version: int) -> GaussianMap:
    return GaussianMap(
        robot_id,
        version,
        np.zeros(entries.state_dim(1)),
        np.zeros((entries.state_dim(1),) * 2),
        np.array([entries.origin_id(robot_id)], dtype=np.int64),
        np.array([entries.ORIGIN], dtype=np.uint8),
        np.zeros((1, 3)),
    )


@pytest.mark.parametrize("hard", [True, False])
def test_a_reply_never_holds_the_requesters_own_map(hard):
    """Catches a responder that sends the requester its own map among the maps."""
    core = RobotCore(RobotConfig(1, 0.0, MOTION, sensor_sigma=0.05, commands=()))
    core.take_turn(3, [], [2, 3])
    core.exchange.held[2] = HeldMap(own_map_of(2, 2), 2)
    core.exchange.held[3] = HeldMap(own_map_of(3, 2), 3)
    reply = core.handle_request(MapRequest(2, hard=hard))
    assert reply.answered
    senders = [int(M.robot_id) for M in reply.maps]
    assert senders == [1, 3]  # own first, then the relayed one; never robot 2's own
    # it also holds for a requester that says it holds robot 3's map already
    reply = core.handle_request(MapRequest(2, hard=hard, have={3: (2, 1)}))
    assert 2 not in [int(M.robot_id) for M in reply.maps]


# ------------------------------------------------------------ runner


@pytest.mark.parametrize("rounds", [1, 7])
def test_in_process_runner_plays_every_round_asked(rounds):
    """Catches a runner that plays one round too few: each robot makes one prediction
    (one path pose) per round, and the simulator records one true pose per command."""
    world = load_world(WORLDS / "tiny.yaml")
    loop, cores = run_in_process(world, 0, rounds, track_coverage=False)
    for rid, core in cores.items():
        assert core.round == rounds - 1
        assert len(core.path_in_own) == rounds + 1
        assert len(loop.sim.path(rid)) == rounds + 1
