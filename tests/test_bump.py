"""The bump sensor: a move stopped by contact is reported (never how far it got) and the
filter replaces its prediction with a consistent one (maslam_robot.core,
RobotCore._replace_blocked_move). References: sampled truths from the filter's own prior
pushed through the testbed's contact rule (stop at the wall), chi-square bounds."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from maslam_robot import entries
from maslam_robot.core import RobotConfig, RobotCore
from maslam_robot.exchange import MapRequest
from maslam_robot.models import MOVE, Detection, MotionNoise
from maslam_robot.safety import first_contact
from maslam_testbed.runner import run_in_process
from maslam_testbed.sim import Simulator
from maslam_testbed.world import world_from_dict

MOTION = MotionNoise(0.05, 0.02)
R_ROBOT = 0.2
WALL_X = 1.0  # the east wall of the arena, own frame


def robot_facing_the_wall(P_pose, arena=True, fusion="exact") -> RobotCore:
    cfg = RobotConfig(
        1,
        0.0,
        MOTION,
        sensor_sigma=0.05,
        robot_radius=R_ROBOT,
        commands=((MOVE, 2.0), (MOVE, 2.0)),
        arena_in_own=(-10.0, -10.0, WALL_X, 10.0) if arena else None,
        fusion=fusion,
    )
    core = RobotCore(cfg)
    e = core.ekf
    e.set_state(
        np.array([0.0, 0.0, 0.0, 0.0, 0.0]), np.pad(P_pose, ((0, 2), (0, 2))), e.ids, e.kinds
    )
    return core


def blocked_estimate(P_pose, arena=True):
    core = robot_facing_the_wall(P_pose, arena)
    core.take_turn(0, [], [])  # predicts MOVE 2 m: more than the 0.8 m to the wall
    core.end_of_run(previous_bumped=True)
    return core


def true_poses(P_pose, n, rng):
    """Truths drawn from the filter's prior, driven 2 m (1 + e) east, stopped at the wall
    as the simulator stops them (contact distance minus 1e-6)."""
    X = rng.multivariate_normal(np.zeros(3), P_pose, size=n, method="eigh")
    f = 2.0 * (1.0 + MOTION.forward * rng.standard_normal(n))
    u = np.stack([np.cos(X[:, 2]), np.sin(X[:, 2])], axis=1)
    contact = (WALL_X - R_ROBOT - X[:, 0]) / u[:, 0] - 1e-6
    d = np.minimum(f, contact)
    assert np.all(d < f)  # every one of them is blocked
    out = X.copy()
    out[:, :2] += d[:, None] * u
    return out


P_PRIOR = np.diag([0.05**2, 0.05**2, 0.02**2])


def average_nees(core, truths):
    x, P = core.ekf.x[:3], core.ekf.P[:3, :3]
    w, V = np.linalg.eigh(P)
    keep = w > 1e-12 * w.max()
    E = (truths - x) @ V[:, keep]
    return float(np.mean(np.sum(E**2 / w[keep], axis=1))), int(keep.sum())


def test_a_bump_against_a_known_wall_is_consistent():
    core = blocked_estimate(P_PRIOR)
    assert core.stats.bumps == 1 and core.stats.contacts_used == 1
    truths = true_poses(P_PRIOR, 4000, np.random.default_rng(1))
    x, P = core.ekf.x[:3], core.ekf.P[:3, :3]
    # Along the wall's normal the truth is exact (stopped at contact): the filter says
    # CONTACT_SIGMA there and must not be over-confident about it.
    assert x[0] == pytest.approx(WALL_X - R_ROBOT, abs=1e-5)
    assert math.sqrt(P[0, 0]) < 2e-3
    assert np.all(np.abs(truths[:, 0] - x[0]) <= 3 * math.sqrt(P[0, 0]))
    # Lateral position and heading vary with the truth: their NEES is chi-square (2 dof)
    E = truths[:, 1:] - x[1:]
    nees = np.einsum("ij,jk,ik->i", E, np.linalg.inv(P[1:, 1:]), E)
    lo, hi = chi2.ppf([0.0005, 0.9995], 4000 * 2) / (4000 * 2)
    assert lo <= nees.mean() / 2 <= hi, nees.mean() / 2


def test_without_a_known_obstacle_the_uniform_travel_covers_the_truth():
    """No arena walls: nothing explains the bump; D ~ U[0, f] alone is conservative."""
    core = blocked_estimate(P_PRIOR, arena=False)
    assert core.stats.contacts_unexplained == 1
    assert core.ekf.x[0] == pytest.approx(1.0 * math.exp(-0.5 * 0.02**2), rel=1e-9)
    truths = true_poses(P_PRIOR, 4000, np.random.default_rng(2))
    anees, dof = average_nees(core, truths)
    assert anees / dof <= chi2.ppf(0.9995, 4000 * dof) / (4000 * dof)


def test_pushing_again_against_the_same_wall_goes_nowhere():
    core = blocked_estimate(P_PRIOR)
    x1, P1 = core.ekf.x.copy(), core.ekf.P.copy()
    core.take_turn(1, [], [])
    core.end_of_run(previous_bumped=True)
    assert core.stats.bumps_stuck == 1
    np.testing.assert_allclose(core.ekf.x, x1, atol=1e-12)
    np.testing.assert_allclose(core.ekf.P, P1, atol=1e-15)


def test_an_obstacle_the_robot_touches_is_not_in_its_way_when_it_moves_away():
    post = [((1.0, 0.0), 0.3, (0.0, 0.0))]
    touching = (1.0 - 0.3 - R_ROBOT, 0.0)
    assert first_contact(touching, 0.0, R_ROBOT, post)[2] == 0.0  # into it: blocked now
    assert first_contact(touching, math.pi, R_ROBOT, post) is None  # away from it: free
    wall = first_contact((0.0, 0.0), 0.0, R_ROBOT, [], (-5.0, -5.0, WALL_X, 5.0))
    assert wall[:2] == ("wall", 2) and wall[2] == pytest.approx(WALL_X - R_ROBOT)


def test_the_testbed_reports_every_contact_and_the_robot_counts_it():
    """A scripted robot driving into the east wall: every move the simulator stopped is
    a bump the robot was told of, in the same round order, and nothing else is."""
    world = world_from_dict(
        {
            "name": "wall",
            "bounds": [0.0, 0.0, 6.0, 4.0],
            "noise": {
                "sensor": {"range": 3.0, "sigma": 0.05},
                "motion": {"forward": 0.05, "turn": 0.02},
            },
            "radio": {"range": 10.0},
            "robot_radius": R_ROBOT,
            "landmarks": [{"id": 1, "circle": {"center": [1.0, 3.0], "radius": 0.2}}],
            "robots": [
                {"id": 1, "start": [2.0, 2.0], "heading": 0.0, "commands": [["move", 1.0]] * 6}
            ],
        }
    )
    loop, cores = run_in_process(world, 0, 6, track_coverage=False)
    core = cores[1]
    assert loop.sim.collisions[1] == core.stats.bumps >= 3
    assert core.stats.contacts_used >= 1 and core.stats.bumps_stuck >= 1
    true_x = loop.sim.pose(1)[0] - 2.0
    assert abs(core.ekf.x[0] - true_x) < 3 * math.sqrt(core.ekf.P[0, 0]) + 1e-3


@pytest.mark.parametrize("fusion", ["exact", "none"])
def test_a_bump_into_a_robot_in_view_travels_to_its_measured_offset(fusion):
    """The other robot was seen 1.5 m ahead (offset z, sensor noise 0.05) and stopped
    the move; no arena walls. Reference: truths of our pose from the prior and of the
    other robot's centre from the measurement, moved by the testbed itself
    (Simulator.apply with both robots in the world). The filter's new position has
    their mean (including the curvature of the discs' contact: off-axis truths stop
    further on, +4 mm) and their spread. Sharing on, the first sight is a sighting
    entry (pose + offset), which the model uses as the other disc; sharing off, the
    offset's noise is drawn apart."""
    core = robot_facing_the_wall(P_PRIOR, arena=False, fusion=fusion)
    z = np.array([1.5, 0.0])
    other = Detection(entries.DETECTED_ROBOT, 2, False, z[0], z[1], R_ROBOT, 0.0, 0.0)
    core.take_turn(0, [other], [2])  # seen at 1.5 m: in radio range (no peers to ask)
    core.end_of_run(previous_bumped=True)
    assert core.stats.bumps_robot == 1 and core.stats.contacts_unexplained == 0
    sighting = core.ekf.index(entries.sighting_id(2, 0, 1))
    assert (sighting is not None) == (fusion == "exact")
    rng = np.random.default_rng(4)
    ends = []
    for pose in rng.multivariate_normal(np.zeros(3), P_PRIOR, size=1500, method="eigh"):
        centre = pose[:2] + z + 0.05 * rng.standard_normal(2)
        world = world_from_dict(
            {
                "name": "two",
                "bounds": [-20.0, -20.0, 20.0, 20.0],
                "noise": {
                    "sensor": {"range": 3.0, "sigma": 0.05},
                    "motion": {"forward": 0.05, "turn": 0.02},
                },
                "radio": {"range": 10.0},
                "robot_radius": R_ROBOT,
                "landmarks": [],
                "robots": [
                    {"id": 1, "start": pose[:2].tolist(), "heading": float(pose[2])},
                    {"id": 2, "start": centre.tolist(), "heading": 0.0},
                ],
            }
        )
        sim = Simulator(world, seed=int(rng.integers(2**31)))
        assert sim.apply(1, MOVE, 2.0).collided
        ends.append(sim.pose(1)[:2])
    ends = np.array(ends)
    x, P = core.ekf.x[:2], core.ekf.P[:2, :2]
    se = np.sqrt(np.diag(np.cov(ends.T)) / len(ends))
    assert np.all(np.abs(ends.mean(axis=0) - x) < 4 * se + 2e-4), (ends.mean(axis=0), x)
    np.testing.assert_allclose(np.cov(ends.T)[0, 0], P[0, 0], rtol=0.12)
    assert ends.mean(axis=0)[0] > 1.5 - 2 * R_ROBOT + 0.002  # the curvature is real


@pytest.mark.parametrize("applied, bumped", [(True, True), (False, False)])
def test_a_sighting_clone_taken_before_the_report_is_retaken_from_the_corrected_pose(
    applied, bumped
):
    """Robot 2 sees robot 1 between robot 1's move and its next turn and asks for a
    clone of its position: the clone copies the predicted pose. When the next turn says
    the move was stopped (or not carried out), the corrected estimate must be the one
    with the clone taken from the corrected pose: the same as settling first and
    cloning after (reference), bit for bit up to rounding."""
    sid = entries.sighting_id(1, 0, 2)
    with_clone = robot_facing_the_wall(P_PRIOR)
    with_clone.take_turn(0, [], [2])  # predicts MOVE 2 m
    reply = with_clone.handle_request(MapRequest(2, hard=True, sighting_round=0))
    assert reply.answered and with_clone.ekf.index(sid) is not None
    with_clone.end_of_run(previous_applied=applied, previous_bumped=bumped)

    reference = robot_facing_the_wall(P_PRIOR)
    reference.take_turn(0, [], [2])
    reference.end_of_run(previous_applied=applied, previous_bumped=bumped)
    reference.ekf.clone_position(sid, entries.SIGHTING)

    assert with_clone.ekf.ids.tolist() == reference.ekf.ids.tolist()
    np.testing.assert_allclose(with_clone.ekf.x, reference.ekf.x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(with_clone.ekf.P, reference.ekf.P, rtol=0, atol=1e-12)
    # and it did change something: the clone no longer sits at the predicted 2 m
    assert with_clone.ekf.entry_position(sid)[0] < 1.0
    s = with_clone.stats
    assert (s.bumps_kept, s.unapplied_kept, s.clones_redone) == (0, 0, 1)
    assert (s.bumps, s.unapplied_undone) == ((1, 0) if bumped else (0, 1))
