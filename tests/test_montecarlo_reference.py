"""The Monte Carlo's final errors: per-run RMSEs kept by seed, the mean's standard error,
and ``--reference`` (the ratio of two mean RMSEs with its delta-method standard error,
:func:`maslam_testbed.montecarlo.rmse_ratio`), checked against a bootstrap and through the
real ``./maslam`` entry point."""

import json
import math
import subprocess

import numpy as np
import pytest

from conftest import TOP, WORLDS
from maslam_testbed.montecarlo import mean_and_se, read_reference, rmse_ratio

MASLAM = str(TOP / "maslam")
TINY = str(WORLDS / "tiny.yaml")


@pytest.mark.parametrize("spread", [0.3, 0.6])
def test_ratio_standard_error_matches_a_bootstrap(spread):
    """Two independent samples of 50 skewed (log-normal) per-run RMSEs, as the exploring
    worlds give: the delta-method error of the ratio of their means is the spread of that
    ratio over bootstrap resamples (within 15 %), and the ratio is the means' ratio."""
    rng = np.random.default_rng(7)
    a = 0.15 * np.exp(spread * rng.standard_normal(50))
    b = 0.11 * np.exp(spread * rng.standard_normal(50))
    r = rmse_ratio(list(a) + [None], list(b))  # a run without landmarks is skipped
    assert r["runs"] == 50 and r["reference_runs"] == 50
    assert r["ratio"] == pytest.approx(a.mean() / b.mean(), rel=1e-12)
    boot = [rng.choice(a, a.size).mean() / rng.choice(b, b.size).mean() for _ in range(4000)]
    assert r["se"] == pytest.approx(float(np.std(boot)), rel=0.15)


def test_mean_and_se_edge_cases():
    assert mean_and_se([0.2, 0.4]) == pytest.approx((0.3, math.sqrt(0.02) / math.sqrt(2)))
    m, se = mean_and_se([0.5])
    assert m == 0.5 and math.isnan(se)
    assert all(math.isnan(v) for v in mean_and_se([]))
    assert rmse_ratio([None], [0.1])["ratio"] is None


def maslam(*args, cwd):
    return subprocess.run([MASLAM, *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def test_reference_run_through_the_cli(tmp_path):
    """The same world and seeds as the reference: per-run RMSEs kept by seed, their mean
    the reported mean, the ratio exactly 1 (the runs are deterministic); a reference
    without per-run errors is refused before any run, with nothing written."""
    args = ["montecarlo", "--world", TINY, "--runs", "3", "--rounds", "8", "--seed", "4"]
    first = maslam(*args, "--out", "a", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    data = json.loads((tmp_path / "a" / "consistency.json").read_text())
    for robot, f in data["final"].items():
        runs = f["landmark_rmse_runs"]
        assert sorted(runs) == ["4", "5", "6"], robot
        values = [v for v in runs.values() if v is not None]
        assert values, robot
        assert f["mean_landmark_rmse"] == pytest.approx(np.mean(values), rel=1e-12)
        assert f["landmark_rmse_se"] == pytest.approx(
            np.std(values, ddof=1) / math.sqrt(len(values)), rel=1e-12
        )
    second = maslam(*args, "--out", "b", "--reference", "a", cwd=tmp_path)
    assert second.returncode == 0, second.stderr
    ref = json.loads((tmp_path / "b" / "consistency.json").read_text())["reference"]
    assert ref["from"] == "a" and set(ref["robots"]) == set(data["final"])
    for robot, r in ref["robots"].items():
        assert r["ratio"] == pytest.approx(1.0, abs=1e-12), robot
        assert r["se"] > 0.0
    assert "1.00 +- " in second.stdout and "x the reference's" in second.stdout
    assert read_reference(tmp_path / "a") == {
        k: list(v["landmark_rmse_runs"].values()) for k, v in data["final"].items()
    }

    old = json.loads(json.dumps(data))
    for f in old["final"].values():
        del f["landmark_rmse_runs"]  # as written before the runs were kept
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "consistency.json").write_text(json.dumps(old))
    for bad, message in (("old", "no per-run errors"), ("missing", "cannot read")):
        out = maslam(*args, "--out", "c", "--reference", bad, cwd=tmp_path)
        assert out.returncode == 2, out
        assert message in out.stderr and "Traceback" not in out.stderr
        assert not (tmp_path / "c").exists()
