"""``./maslam pool``: Monte Carlo results of disjoint seed sets pooled into the result of
all their runs, checked against one Monte Carlo of those runs (the reference)."""

import json
import math

import numpy as np
import pytest

from maslam_testbed import cli
from maslam_testbed.mc_pool import pool_montecarlo
from maslam_testbed.montecarlo import run_montecarlo
from maslam_testbed.world import load_world, with_oracle_ids

WORLD = "config/worlds/courtyard_hidden.yaml"  # ids hidden: association counts too
ROUNDS = 22  # enough for the robots to meet: origin and map series


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Seeds 0-1 and 2-4 as two Monte Carlos, and seeds 0-4 as one."""
    top = tmp_path_factory.mktemp("mc")
    world = load_world(WORLD)
    out = {}
    for name, seed, n in (("a", 0, 2), ("b", 2, 3), ("all", 0, 5)):
        run_montecarlo(world, n, ROUNDS, seed, top / name, progress=False, plot=False)
        out[name] = top / name
    return out


def _read(d):
    return json.loads((d / "consistency.json").read_text())


def _nan(values):
    return np.array([np.nan if v is None else v for v in values], dtype=float)


def test_pooled_seed_sets_are_the_monte_carlo_of_all_their_runs(runs, tmp_path, capsys):
    assert cli.main(["pool", str(runs["b"]), str(runs["a"]), "--out", str(tmp_path / "p")]) == 0
    assert "pooled 2 Monte Carlo results (seeds 0-1, seeds 2-4)" in capsys.readouterr().out
    pooled, ref = _read(tmp_path / "p"), _read(runs["all"])
    assert (tmp_path / "p" / "report.html").exists()
    assert (pooled["runs"], pooled["seed"], pooled["rounds"]) == (5, 0, ROUNDS)
    assert pooled["checks"] == ref["checks"]
    assert set(pooled["series"]) == set(ref["series"])
    with_data = [k for k, v in ref["summary"].items() if v["steps"]]
    assert any("/origin" in k for k in with_data) and any("/map" in k for k in with_data)
    for key, s in ref["series"].items():
        p = pooled["series"][key]
        assert p["dof"] == s["dof"] and p["runs"] == s["runs"], key
        for field in ("anees", "lo", "hi"):
            np.testing.assert_allclose(_nan(p[field]), _nan(s[field]), rtol=1e-12, err_msg=key)
        want, got = ref["summary"][key], pooled["summary"][key]
        for field in ("steps", "fraction_inside", "fraction_above", "fraction_below", "verdict"):
            assert got[field] == pytest.approx(want[field], nan_ok=True), (key, field)
        assert got["mean_anees"] == pytest.approx(want["mean_anees"], rel=1e-12, nan_ok=True)
        if "outside_support" in want:
            assert got["outside_support"]["max"] == want["outside_support"]["max"]
            assert got["outside_support"]["fraction_over_1e-6"] == pytest.approx(
                want["outside_support"]["fraction_over_1e-6"], abs=1e-12
            )
    assert list(pooled["summary"]) == list(ref["summary"])  # the same order in the text
    for robot, f in ref["final"].items():
        g = pooled["final"][robot]
        assert g["landmark_rmse_runs"] == f["landmark_rmse_runs"]
        assert g["mean_landmark_rmse"] == pytest.approx(f["mean_landmark_rmse"], rel=1e-12)
        assert g["landmark_rmse_se"] == pytest.approx(f["landmark_rmse_se"], rel=1e-9)
        assert g["mean_pose_error_xy"] == pytest.approx(f["mean_pose_error_xy"], rel=1e-12)
        for k in ("collisions", "rejected", "fusion_refused", "timeouts", "turn_failures"):
            assert g[k] == f[k]
        assert set(g["mean_origin_error"]) == set(f["mean_origin_error"])
        for b, e in f["mean_origin_error"].items():
            assert g["mean_origin_error"][b]["runs"] == e["runs"]
            assert g["mean_origin_error"][b]["m"] == pytest.approx(e["m"], rel=1e-12)
        a, b = g["association"], f["association"]
        assert set(a) == set(b) and a["pairings"] > 0
        for k, v in b.items():
            assert a[k] == (v if v is None or isinstance(v, int) else pytest.approx(v)), k


def test_pooled_reference_ratio(runs, tmp_path):
    # pooled against the full run of the same seeds: the same runs, a ratio of 1
    out = tmp_path / "p"
    result = pool_montecarlo([runs["a"], runs["b"]], out, plot=False, reference=None)
    assert cli.main(["pool", str(runs["a"]), str(runs["b"]), "--out", str(out),
                     "--reference", str(runs["all"])]) == 0  # fmt: skip
    ratio = _read(out)["reference"]["robots"]["robot1"]
    assert ratio["ratio"] == pytest.approx(1.0, rel=1e-12) and ratio["runs"] == 5
    assert not math.isnan(result["final"]["robot1"]["mean_landmark_rmse"])


@pytest.mark.parametrize(
    "case, message",
    [
        ("overlap", "overlap seeds 0-4"),
        ("one", "at least two"),
        ("missing", "cannot read a consistency.json"),
        ("world", "world 'tiny'"),
        ("oracle", "landmark_ids 'known', but"),
    ],
)
def test_pool_refuses_what_is_not_one_experiment(runs, tmp_path, capsys, case, message):
    other = tmp_path / "other"
    if case == "world":  # another world's result
        run_montecarlo(load_world("config/worlds/tiny.yaml"), 1, 3, 9, other, progress=False,
                       plot=False)  # fmt: skip
    if case == "oracle":  # the same world and name with the oracle's ids, other seeds
        oracle = with_oracle_ids(load_world(WORLD))
        run_montecarlo(oracle, 1, ROUNDS, 7, other, progress=False, plot=False)
    args = {
        "overlap": [runs["all"], runs["b"]],
        "one": [runs["a"]],
        "missing": [runs["a"], tmp_path / "nothing"],
        "world": [runs["a"], other],
        "oracle": [runs["a"], other],
    }[case]
    out = tmp_path / "p"
    assert cli.main(["pool", *map(str, args), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("maslam pool: ") and message in err, err
    assert not out.exists()  # nothing written


def _copy_with_overrides(src, dst, overrides):
    """``src``'s result as if its runs had been given ``overrides`` (a file written before
    montecarlo kept fusion out of them has ``{"fusion": ...}`` there)."""
    dst.mkdir()
    data = _read(src)
    data["overrides"] = overrides
    (dst / "consistency.json").write_text(json.dumps(data))
    return dst


def test_a_monte_carlos_fusion_is_kept_once_and_does_not_split_an_experiment(
    runs, tmp_path, capsys
):
    # the CLI hands the runs {"fusion": "exact"}; a script hands them nothing: one experiment
    out = tmp_path / "cli"
    argv = ["montecarlo", "--world", "config/worlds/tiny.yaml", "--runs", "1", "--rounds", "3"]
    assert cli.main([*argv, "--seed", "4", "--out", str(out), "--jobs", "1"]) == 0
    written = _read(out)
    assert written["fusion"] == "exact" and written["overrides"] == {}
    assert _read(runs["a"])["overrides"] == {}
    # a result written before: fusion inside its overrides too; it pools with one without
    old = _copy_with_overrides(runs["b"], tmp_path / "old", {"fusion": "exact"})
    capsys.readouterr()
    assert cli.main(["pool", str(runs["a"]), str(old), "--out", str(tmp_path / "p")]) == 0
    pooled = _read(tmp_path / "p")
    assert pooled["overrides"] == {} and pooled["runs"] == 5
    # another parameter given to one set's runs is another experiment: refused, nothing written
    given = {"fusion": "exact", "first_estimates": True}
    other = _copy_with_overrides(runs["b"], tmp_path / "fe", given)
    assert cli.main(["pool", str(runs["a"]), str(other), "--out", str(tmp_path / "q")]) == 2
    err = capsys.readouterr().err
    assert "overrides {'first_estimates': True}, but" in err and "{}" in err, err
    assert not (tmp_path / "q").exists()
