"""Issue 12's fault worlds: two fiducials with one code, a biased sensor, a robot
misidentified at a sighting. Each is courtyard_scripted with one fault; the honest
robots must leave out what the fault corrupts (fusion_check.py: the anchor that does
not fit, or a biased robot's whole map), keep consistent maps (landmark and map NEES
inside two-sided 99.9 % chi-square bounds) and keep what the fault does not touch. The
world files' new keys are checked like every other (file and field named on a bad
value).
"""

from __future__ import annotations

import copy
import functools
import tempfile
from pathlib import Path

import numpy as np

import pytest
import yaml
from scipy.stats import chi2

from conftest import WORLDS
from test_world import BASE, assert_world_error

from maslam_robot import entries
from maslam_testbed.faults import without_faults
from maslam_testbed.metrics import evaluate
from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.sim import Simulator
from maslam_testbed.world import load_world

ROUNDS = 100


def run_world(w, seed: int = 0):
    loop, cores = run_in_process(w, seed, ROUNDS)
    results = {rid: core_result(c) for rid, c in cores.items()}
    summary = build_summary(w, seed, ROUNDS, "in-process", 0.0, loop, results)
    return {r["id"]: r for r in summary["robots"]}, {
        rid: res["fused"] for rid, res in results.items()
    }


@functools.lru_cache(maxsize=None)  # each world is run once for all the tests that read it
def summary_of(name: str, fault: bool = True):
    """``(summary entries, fused maps)`` per robot of seed 0; ``fault=False``: the same
    world without its fault (:func:`faults.without_faults`: the same laps and noise)."""
    path = WORLDS / f"{name}.yaml"
    if fault:
        return run_world(load_world(path))
    data = without_faults(yaml.safe_load(path.read_text()))
    with tempfile.TemporaryDirectory() as tmp:
        clean = Path(tmp) / "clean.yaml"
        clean.write_text(yaml.safe_dump(data))
        return run_world(load_world(clean))


def consistent(r) -> bool:
    n = r["nees"]
    return all(
        n.get(k) is None
        or chi2.ppf(0.0005, n[f"{k}_dof"]) <= n[k] <= chi2.ppf(0.9995, n[f"{k}_dof"])
        for k in ("landmarks", "map")
    )


def landmark_sq_errors(M, name: str, rid: int) -> dict:
    """``{landmark: squared error}`` of a fused map against the world's truth."""
    w = load_world(WORLDS / f"{name}.yaml")
    start = np.asarray(w.robot_by_id(rid).start)
    out = {}
    for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
        if entries.is_landmark_kind(k):
            err = M.x[entries.entry_columns(i)] - (np.asarray(w.landmark_by_id(e).point) - start)
            out[e] = float(err @ err)
    return out


@pytest.mark.parametrize(
    "name, honest, anchor, lied_to",
    [
        # robot 3 saw post 30, which carries post 13's code: the others drop that anchor
        ("courtyard_twin_fiducial", (1, 2), "[13]", {30}),
        # robot 1's sighting of robot 2, read as robot 3, and robot 3's clone of it
        ("courtyard_misidentified", (1, 2, 3), str(entries.sighting_id(3, 64, 1)), set()),
    ],
)
def test_honest_robots_drop_the_wrong_anchor_and_keep_the_rest(name, honest, anchor, lied_to):
    """A gross error of one anchor: the honest robots fuse every map without it, so their
    maps hold every landmark the run without the fault holds (but the post whose code
    was read on another), stay consistent, and their landmark RMSE over those landmarks
    stays within 10 % of the run without the fault (same seed, same noise)."""
    faulted, fused = summary_of(name)
    clean, clean_fused = summary_of(name, fault=False)
    assert all("fusion_refused" not in r and "anchors_dropped" not in r for r in clean.values())
    for rid in honest:
        r = faulted[rid]
        assert consistent(r), (rid, r["nees"])
        assert r["anchors_dropped"] >= 1
        assert any(anchor in reason for reason in r["anchors_dropped_reasons"])
        sq = landmark_sq_errors(fused[rid], name, rid)
        sq_clean = landmark_sq_errors(clean_fused[rid], name, rid)
        assert set(sq) == set(sq_clean) - lied_to
        rmse = np.sqrt(np.mean(list(sq.values())))
        rmse_clean = np.sqrt(np.mean([sq_clean[e] for e in sq]))
        assert rmse <= 1.1 * rmse_clean, (rid, rmse, rmse_clean)


@functools.lru_cache(maxsize=None)
def rounds_outside(name: str, tie_anchors: int = 0, seed: int = 0) -> dict:
    """``{robot: [rounds whose fused map's landmark or map NEES is outside the two-sided
    99.9 % bounds]}``, every round (not only the last); ``tie_anchors``: the world's, or
    this one."""
    w = load_world(WORLDS / f"{name}.yaml")
    out: dict = {r.id: [] for r in w.robots}

    def on_round(r, loop, cores):
        for rid, core in cores.items():
            n = evaluate(core.fused_map(), w, rid, loop.sim.pose(rid), loop.sighting_truth)
            if not consistent({"nees": n["nees"]}):
                out[rid].append(r)

    overrides = {"tie_anchors": tie_anchors} if tie_anchors else None
    run_in_process(w, seed, ROUNDS, overrides=overrides, on_round=on_round, track_coverage=False)
    return out


@pytest.mark.parametrize(
    "name, honest", [("courtyard_twin_fiducial", (1, 2)), ("courtyard_misidentified", (1, 2, 3))]
)
def test_honest_maps_are_consistent_at_every_round(name, honest):
    """A frame is tied only through two pairwise-consistent anchors (tie_anchors: 2): the
    twin fiducial's code alone no longer ties robot 3's frame 24.5 m off before a sighting
    outvotes it (rounds 13-19 with one anchor enough), so every round's fused map of the
    honest robots is consistent, not only the last."""
    outside = rounds_outside(name)
    assert all(outside[rid] == [] for rid in honest), outside


def test_honest_robots_refuse_a_biased_map_and_stay_consistent():
    """Robot 3's sensor is biased: its anchors split into two groups that each agree
    within themselves (its measurements; the others' of it), and its measurements are
    shifted against its positions, so its map is refused whole (the bias test, PCM or the
    residual), and the honest robots' maps, without it, stay consistent."""
    faulted, fused = summary_of("courtyard_biased")
    for rid in (1, 2):
        r = faulted[rid]
        assert consistent(r), (rid, r["nees"])
        assert r["fusion_refused"] >= 1
        assert any("robot 3's map" in reason for reason in r["fusion_refused_reasons"])
        assert {o["of"] for o in r["origins"]} == {1, 2} - {rid}


def test_honest_maps_stay_consistent_with_a_biased_robot_at_every_round():
    """Seed 3 of courtyard_biased: robot 3's map came in through its sighting of robot 2
    and robot 2's of it, which disagree by the bias (0.5 m) but passed the residual's and
    PCM's 1 - 1e-9 gate (NIS 32.8 on 2 dof), and the honest maps were outside the 99.9 %
    bounds on 47 rounds (robot 2 rounds 20-54, robot 1 21-32: map NEES about 1,030 on 46
    dof, robot 3's origin against its own landmarks, known to 0.01 m, off by the bias).
    With the bias test (bias_test: true, fusion_check.py) that map is refused and the
    honest robots' maps are inside at every round."""
    outside = rounds_outside("courtyard_biased", seed=3)
    assert outside[1] == [] and outside[2] == [], outside


def test_misidentify_changes_one_robot_detection_only():
    w = load_world(WORLDS / "courtyard_misidentified.yaml")
    clean = load_world(WORLDS / "courtyard_scripted.yaml")
    a, b = Simulator(w, 3), Simulator(clean, 3)
    for k in range(66):
        for spec in w.robots:
            da, db = a.detections(spec.id), b.detections(spec.id)
            if spec.id == 1 and k == 64:
                changed = [(x, y) for x, y in zip(da, db) if x != y]
                assert changed and all(
                    x.id == 3 and y.id == 2 and x._replace(id=2) == y for x, y in changed
                )
            else:
                assert da == db
        for spec in w.robots:
            cmd = spec.commands[k % len(spec.commands)]
            a.apply(spec.id, *cmd)
            b.apply(spec.id, *cmd)


def test_twin_fiducial_reports_its_code():
    w = load_world(WORLDS / "courtyard_twin_fiducial.yaml")
    twin = w.landmark_by_id(30)
    assert twin.unique and twin.code == 13 and twin.reported_id == 13
    assert w.landmark_by_id(13).reported_id == 13


def world_with(**changes):
    data = copy.deepcopy(BASE)
    data["landmarks"] = [
        {"id": 1, "circle": {"center": [5.0, 5.0], "radius": 0.5}, "unique": True},
        {"id": 2, "circle": {"center": [12.0, 5.0], "radius": 0.5}},
    ]
    data["robots"] = [
        {"id": 1, "start": [1.0, 1.0], "heading": 0.0},
        {"id": 2, "start": [2.0, 1.0], "heading": 0.0},
    ]
    for key, value in changes.items():
        if key == "landmark":
            data["landmarks"].append(value)
        elif key == "faults":
            data["robots"][0]["faults"] = value
        else:
            data[key] = value
    return data


@pytest.mark.parametrize(
    "change, field, pattern",
    [
        (
            {"landmark": {"id": 3, "circle": {"center": [8, 8], "radius": 0.3}, "code": 1}},
            "landmarks[2].code",
            "only a unique landmark",
        ),
        (
            {
                "landmark": {
                    "id": 3,
                    "circle": {"center": [8, 8], "radius": 0.3},
                    "unique": True,
                    "code": 2,
                }
            },
            "landmarks[2].code",
            "another unique landmark",
        ),
        (
            {
                "landmark": {
                    "id": 3,
                    "circle": {"center": [8, 8], "radius": 0.3},
                    "unique": True,
                    "code": 9,
                }
            },
            "landmarks[2].code",
            "another unique landmark",
        ),
        (
            {"faults": {"misidentify": [{"round": -1, "seen": 2, "as": 2}]}},
            "robots[0].faults.misidentify[0].round",
            "integer >= 0",
        ),
        (
            {"faults": {"misidentify": [{"round": 3, "seen": 2, "as": 2}]}},
            "robots[0].faults.misidentify[0].as",
            "must differ",
        ),
        (
            {"faults": {"misidentify": [{"round": 3, "seen": 2, "as": 7}]}},
            "robots[0].faults.misidentify[0].as",
            "another robot",
        ),
        (
            {"faults": {"misidentify": [{"round": 3, "seen": 1, "as": 2}]}},
            "robots[0].faults.misidentify[0].seen",
            "another robot",
        ),
        ({"tie_anchors": 0}, "tie_anchors", "positive integer"),
        ({"tie_anchors": 1.5}, "tie_anchors", "must be an integer"),
        ({"bias_test": 1}, "bias_test", "true or false"),
        (
            {
                "bias_test": True,
                "compass": False,
                "noise": {
                    **BASE["noise"],
                    "sensor": {**BASE["noise"]["sensor"], "model": "dxdy_robot"},
                },
            },
            "bias_test",
            "needs compass: true",
        ),
    ],
)
def test_bad_fault_keys_name_file_and_field(tmp_path, change, field, pattern):
    assert_world_error(tmp_path, world_with(**change), field, pattern)
