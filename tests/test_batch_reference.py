"""The whole robot, on a real world, against an independent reference: batch least squares.

With turn noise 0 (the heading is known exactly) and no contact, MASLAM's model is linear
and Gaussian: a move of f along the known heading u travels D ~ N(f, (s_f f)^2), and a
detection of landmark l from position p gives z = l - p + v, v ~ N(0, sigma^2 I). Then
the Kalman filter's final map is the batch least-squares estimate of all the moves' true
distances and all landmarks from every detection the robot got, whatever decided which
detections it got: same mean, same covariance (the Kalman filter is the recursive form of
that one linear solve). This test rebuilds that solve from the turns the testbed handed
the robot (not from anything the robot computed) on 150 rounds of the shuttle world
(20 m legs, turns of pi across the wrap), and compares.

It is what the README's consistency section rests on when it says that the shuttle's far
column is over-confident because of which detections exist (the schedule), not because
the filter is wrong: here the filter is exact.
"""

import math

import numpy as np
import pytest
import yaml

from conftest import WORLDS
from maslam_robot import entries
from maslam_robot.models import MOVE
from maslam_testbed.runner import InProcessPeers, TurnLoop, make_cores
from maslam_testbed.world import world_from_dict

pytestmark = pytest.mark.scenario


def recorded_run(world, seed, rounds):
    """Play the world in-process; keep what the robot was told and what it commanded."""
    cores = make_cores(world, {"fusion": "none"})
    peers = InProcessPeers(cores)
    loop = TurnLoop(world, seed, track_coverage=False)
    events = []

    def turn_fn(rid, round_, detections, neighbours, bumped):
        events.append(("detections", [(int(d.id), d.dx, d.dy) for d in detections]))
        kind, amount = cores[rid].take_turn(
            round_, detections, neighbours, peers, previous_bumped=bumped
        )
        events.append(("command", kind, amount))
        return kind, amount

    for r in range(rounds):
        loop.play_round(r, turn_fn)
    return loop, cores[1], events


def batch_least_squares(events, start_heading, s_f, sigma, turn_of):
    """Mean and covariance of (move distances, landmarks) from the recorded turns."""
    heading = start_heading
    moves = []  # (commanded f, unit vector along the heading)
    observations = []  # (landmark id, moves made so far, z)
    for ev in events:
        if ev[0] == "command":
            _, kind, amount = ev
            if kind == MOVE:
                moves.append((amount, np.array([math.cos(heading), math.sin(heading)])))
            heading = turn_of(heading, kind, amount)
        else:
            for lid, dx, dy in ev[1]:
                observations.append((lid, len(moves), np.array([dx, dy])))
    landmark_ids = sorted({lid for lid, _, _ in observations})
    column = {lid: len(moves) + 2 * k for k, lid in enumerate(landmark_ids)}
    n = len(moves) + 2 * len(landmark_ids)
    information, b = np.zeros((n, n)), np.zeros(n)
    for i, (f, _) in enumerate(moves):  # prior of each move's true distance
        information[i, i] += 1.0 / (s_f * f) ** 2
        b[i] += f / (s_f * f) ** 2
    units = np.array([u for _, u in moves]).reshape(-1, 2)
    for lid, made, z in observations:  # z = l - sum_{i < made} D_i u_i + v
        for axis in range(2):
            a = np.zeros(n)
            a[column[lid] + axis] = 1.0
            a[:made] -= units[:made, axis]
            information += np.outer(a, a) / sigma**2
            b += a * z[axis] / sigma**2
    mean = np.linalg.solve(information, b)
    return mean, np.linalg.inv(information), column


def test_robot_equals_batch_least_squares_when_the_model_is_linear():
    data = yaml.safe_load(open(WORLDS / "shuttle.yaml"))
    data["noise"]["motion"]["turn"] = 0.0
    world = world_from_dict(data)
    loop, core, events = recorded_run(world, seed=0, rounds=150)
    assert loop.sim.collisions[1] == 0  # precondition: no contact, so the model is linear
    seen = sum(len(ev[1]) for ev in events if ev[0] == "detections")
    assert seen > 100  # both columns, many visits

    def turn_of(heading, kind, amount):  # noise-free turns: the true heading
        return heading + amount if kind != MOVE else heading

    spec = world.robot_by_id(1)
    mean, cov, column = batch_least_squares(
        events, spec.heading, world.motion.forward, spec.sensor.sigma, turn_of
    )
    M = core.own_map()
    compared = 0
    for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
        if not entries.is_landmark_kind(k):
            continue
        j = column[e]
        cols = entries.entry_columns(i)
        np.testing.assert_allclose(M.x[entries.entry_slice(i)], mean[j : j + 2], atol=1e-8)
        np.testing.assert_allclose(
            M.P[np.ix_(cols, cols)], cov[j : j + 2, j : j + 2], rtol=1e-6, atol=1e-12
        )
        compared += 1
    assert compared == len(column) >= 4
    # and the robot's final position: the batch's sum of distances along the headings
    units = []
    heading = spec.heading
    for ev in events:
        if ev[0] == "command":
            if ev[1] == MOVE:
                units.append((math.cos(heading), math.sin(heading)))
            heading = turn_of(heading, ev[1], ev[2])
    U = np.array(units)
    np.testing.assert_allclose(core.ekf.x[:2], U.T @ mean[: len(units)], atol=1e-8)
