"""``./maslam bench --section dds``: DDS runs (each executor) and an in-process run of
one world, timed, and checked to have computed the same thing.

CI-sized: ``courtyard`` lean for 4 rounds, one pair, in this test's ROS domain (the
figures the README quotes are the command's own: ``scale20`` lean, 20 rounds, 3 pairs).
The ratios are the DDS loop times over the in-process one, read back from the runs'
own summaries; every DDS run equals the in-process run but for how and when it ran.
"""

import copy
import json

import pytest

from conftest import WORLDS
from maslam_robot.ros.executors import events_executor_class
from maslam_testbed.dds_bench import computed, format_dds_table, run_dds_bench
from maslam_testbed.world import load_world


def test_computed_leaves_out_only_how_the_run_ran():
    summary = {
        "wall_s": 1.0,
        "mode": "dds",
        "rounds": 4,
        "robots": [{"id": 1, "pending_requests": 0, "x": [0.5, 1.5]}],
    }
    other = copy.deepcopy(summary)
    other["wall_s"], other["mode"] = 2.0, "in_process"
    other["robots"][0]["pending_requests"] = 3
    assert computed(summary) == computed(other)
    other["robots"][0]["x"][1] = 1.5 + 1e-12  # a different estimate is a different run
    assert computed(summary) != computed(other)
    assert computed(summary) == {"rounds": 4, "robots": [{"id": 1, "x": [0.5, 1.5]}]}


def test_dds_bench_times_both_modes_of_the_same_run(ros_domain, tmp_path):
    world = load_world(WORLDS / "courtyard.yaml")
    seen = []
    result = run_dds_bench(world, tmp_path, ros_domain, rounds=4, pairs=1, progress=seen.append)
    executors = ["default"] + (["events"] if events_executor_class() else [])
    assert result["world"] == "courtyard" and result["rounds"] == 4
    assert result["overrides"] == {"fusion": "exact", "sharing": "lean"}
    [row] = result["pairs"]
    assert seen == [row]
    assert list(row["dds_s"]) == executors
    local = json.loads((tmp_path / "pair1" / "in_process" / "summary.json").read_text())
    after = json.loads((tmp_path / "pair1" / "in_process_after" / "summary.json").read_text())
    # the reference is the mean of the in-process runs before and after the DDS ones
    assert row["in_process_before_s"] == local["wall_s"] > 0
    assert row["in_process_after_s"] == after["wall_s"] > 0
    assert row["in_process_s"] == pytest.approx((local["wall_s"] + after["wall_s"]) / 2)
    assert row["repeatable"] is True and computed(after) == computed(local)
    for e in executors:
        dds = json.loads((tmp_path / "pair1" / f"dds_{e}" / "summary.json").read_text())
        assert dds["mode"] != local["mode"] and dds["rounds"] == local["rounds"] == 4
        assert row["dds_s"][e] == dds["wall_s"] > 0
        assert row["ratio"][e] == pytest.approx(dds["wall_s"] / row["in_process_s"])
        assert row["same"][e] is True  # the same estimates, coverage and bytes
    text = format_dds_table(result)
    assert "target: ratio <= 1.5" in text
    assert f"default: ratio {row['ratio']['default']:.2f}-" in text
    assert f"median {row['ratio']['default']:.2f}, <= 1.5 in " in text


def test_dds_table_reports_the_median_and_both_references():
    def row(pair, ratio):
        return {
            "pair": pair,
            "in_process_s": 10.0,
            "in_process_before_s": 9.0,
            "in_process_after_s": 11.0,
            "dds_s": {"events": 10.0 * ratio},
            "ratio": {"events": ratio},
            "same": {"events": True},
            "repeatable": True,
        }

    rows = [row(1, 1.2), row(2, 1.9), row(3, 1.4), row(4, 1.6)]
    text = format_dds_table({"world": "w", "rounds": 5, "overrides": {}, "pairs": rows})
    # sorted 1.2, 1.4, 1.6, 1.9: median 1.5, two of four at or under 1.5
    assert "events: ratio 1.20-1.90, median 1.50, <= 1.5 in 2 of 4" in text
    assert "9.0s, 11.0s" in text
