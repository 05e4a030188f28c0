"""Issue 12's fault worlds: two fiducials with one code, a biased sensor, a robot
misidentified at a sighting. Each is courtyard_scripted with one fault; the honest
robots must refuse what the fault corrupts (fusion_check.py), keep consistent maps
(landmark and map NEES inside two-sided 99.9 % chi-square bounds) and keep what the
fault does not touch. The world files' new keys are checked like every other (file and
field named on a bad value).
"""

from __future__ import annotations

import copy
import functools

import pytest
from scipy.stats import chi2

from conftest import WORLDS
from test_world import BASE, assert_world_error

from maslam_robot import entries
from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.sim import Simulator
from maslam_testbed.world import load_world

ROUNDS = 100


@functools.lru_cache(maxsize=None)  # each world is run once for all the tests that read it
def summary_of(name: str, seed: int = 0) -> dict:
    w = load_world(WORLDS / f"{name}.yaml")
    loop, cores = run_in_process(w, seed, ROUNDS)
    results = {rid: core_result(c) for rid, c in cores.items()}
    return {
        r["id"]: r
        for r in build_summary(w, seed, ROUNDS, "in-process", 0.0, loop, results)["robots"]
    }


def consistent(r) -> bool:
    n = r["nees"]
    return all(
        chi2.ppf(0.0005, n[f"{k}_dof"]) <= n[k] <= chi2.ppf(0.9995, n[f"{k}_dof"])
        for k in ("landmarks", "map")
    )


@pytest.fixture(scope="module")
def clean():
    return summary_of("courtyard_scripted")


@pytest.mark.parametrize(
    "name, bad, honest, anchor",
    [
        ("courtyard_twin_fiducial", {3}, (1, 2), "[13]"),
        ("courtyard_biased", {3}, (1, 2), None),
        # robot 1's sighting and robot 3's clone of it: the two maps do not fit together
        ("courtyard_misidentified", {1, 3}, (2,), str(entries.sighting_id(3, 64, 1))),
    ],
)
def test_honest_robots_refuse_the_fault_and_stay_consistent(clean, name, bad, honest, anchor):
    """``bad``: the robots whose maps cannot all be fused with an honest robot's."""
    faulted = summary_of(name)
    assert all("fusion_refused" not in r for r in clean.values())  # nothing refused clean
    for rid in honest:
        r = faulted[rid]
        assert consistent(r), (rid, r["nees"])
        assert r["fusion_refused"] >= 1
        reasons = " ".join(r["fusion_refused_reasons"])
        assert any(f"robot {b}'s map" in reasons for b in bad)
        if anchor is not None:  # PCM names the anchor that does not fit
            assert anchor in reasons
        fused = {o["of"] for o in r["origins"]} | {rid}
        assert not bad <= fused
        assert set(honest) <= fused  # what the fault does not touch is kept


def test_honest_robot_keeps_a_map_whose_component_holds_the_faulty_one():
    """courtyard_misidentified: robot 1's own map holds the wrong sighting. Robot 1 keeps
    robot 2's map (map by map after a refusal, from its own map on) though robot 3's,
    fused with robot 2's in one component, does not fit."""
    r = summary_of("courtyard_misidentified")[1]
    assert {o["of"] for o in r["origins"]} == {2}
    assert consistent(r)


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
    ],
)
def test_bad_fault_keys_name_file_and_field(tmp_path, change, field, pattern):
    assert_world_error(tmp_path, world_with(**change), field, pattern)
