"""CI-sized Monte Carlo consistency runs (bounds computed for the number of runs used).

Single robot (loop world): the EKF's pose and landmark ANEES stay inside the chi-square
bounds. Two robots (tiny world): the default fusion's map and origin ANEES stay inside
them (never over-confident, nor under-confident), the paper's naive fusion is
over-confident (so this test can fail), and sharing lowers the error of landmarks both
robots saw."""

import copy
import json

import numpy as np
import pytest

from conftest import WORLDS, assert_clean_montecarlo, clean_in_process_summary

from maslam_testbed.montecarlo import run_montecarlo
from maslam_robot.exchange import MapRequest
from maslam_testbed.runner import InProcessPeers, TurnLoop, make_cores, run_in_process
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario  # end-to-end runs of whole worlds


def test_single_robot_loop_is_consistent(tmp_path):
    world = load_world(WORLDS / "loop.yaml")
    res = run_montecarlo(
        world, runs=12, rounds=150, seed=100, out=tmp_path, progress=False, plot=False
    )
    s = res["summary"]
    assert_clean_montecarlo(res)
    assert (
        res["checks"]["nonfinite"] == res["checks"]["not_psd"] == res["checks"]["asymmetric"] == 0
    )
    assert s["robot1/pose"]["fraction_inside"] >= 0.85, s["robot1/pose"]
    assert s["robot1/landmarks"]["fraction_inside"] >= 0.85, s["robot1/landmarks"]
    assert s["robot1/nis"]["fraction_inside"] >= 0.85, s["robot1/nis"]


@pytest.fixture(scope="module")
def tiny():
    return load_world(WORLDS / "tiny.yaml")


def test_exact_fusion_consistent_naive_over_confident(tiny, tmp_path):
    exact = run_montecarlo(
        tiny, runs=10, rounds=80, seed=7, out=tmp_path / "e", progress=False, plot=False
    )
    naive = run_montecarlo(
        tiny,
        runs=10,
        rounds=80,
        seed=7,
        out=tmp_path / "n",
        overrides={"fusion": "naive"},
        progress=False,
        plot=False,
    )
    assert_clean_montecarlo(exact)
    assert_clean_montecarlo(naive)
    for rid, other in ((1, 2), (2, 1)):
        for key in (f"robot{rid}/map", f"robot{rid}/origin{other}"):
            s = exact["summary"][key]
            assert s["steps"] > 50
            assert s["fraction_not_over"] >= 0.9, (key, s)
            # Two-sided: ANEES inside the 95 % chi-square bounds, neither over- nor
            # under-confident (a fused covariance inflated 1.5x passes the check above,
            # with the map ANEES below the lower bound at every step). Measured: 1.0 for
            # all four series (seed 7).
            assert s["fraction_inside"] >= 0.85, (key, s)
            assert naive["summary"][key]["fraction_not_over"] < 0.5, (key, naive["summary"][key])


def test_sharing_lowers_error_of_common_landmarks(tiny):
    """Mean squared error, over seeds, of landmarks both robots saw, in robot 1's frame."""

    def errors(fusion):
        out = []
        for seed in range(16):
            loop, cores = run_in_process(tiny, seed, 80, {"fusion": fusion})
            clean_in_process_summary(tiny, seed, 80, loop, cores)
            own = {rid: set(c.landmarks_own) for rid, c in cores.items()}
            common = own[1] & own[2]
            assert common
            M = cores[1].fused_map()
            start = tiny.robot_by_id(1).start
            for lid in sorted(common):
                err = M.point(lid) - (tiny.landmark_by_id(lid).point - start)
                out.append(float(err @ err))
        return np.mean(out)

    shared, alone = errors("exact"), errors("none")
    assert shared < alone, (shared, alone)


def test_same_reply_twice_changes_nothing(tiny):
    cores = make_cores(tiny)
    peers = InProcessPeers(cores)
    loop = TurnLoop(tiny, 0)

    def turn(rid, r, d, n, bumped=False):  # the runner's TurnFunction
        return cores[rid].take_turn(r, d, n, peers, previous_bumped=bumped)

    for r in range(40):
        loop.play_round(r, turn)
    a, b = cores[1], cores[2]
    reply = b.handle_request(MapRequest(1, hard=True))
    assert reply.answered
    a.receive(2, copy.deepcopy(reply))
    once = a.fused_map().copy()
    a.receive(2, copy.deepcopy(reply))
    twice = a.fused_map()
    np.testing.assert_allclose(twice.x, once.x, atol=1e-9)
    np.testing.assert_allclose(twice.P, once.P, atol=1e-9)


def test_parallel_runs_give_the_same_result(tiny, tmp_path):
    """--jobs: the runs in forked workers give the serial result, every series, counter
    and final error to the bit (each run is seeded; they are aggregated in seed order)."""
    args = dict(runs=3, rounds=25, seed=3, progress=False, plot=False)
    serial = run_montecarlo(tiny, out=tmp_path / "s", **args)
    parallel = run_montecarlo(tiny, out=tmp_path / "p", jobs=2, **args)
    for res in (serial, parallel):
        res.pop("wall_s"), res.pop("text")
    assert serial["series"] and serial["final"]
    assert json.dumps(serial, sort_keys=True) == json.dumps(parallel, sort_keys=True)
