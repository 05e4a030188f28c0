"""End to end over real DDS: one process for the testbed and one per robot.

Checks summary.json against ground truth, the in-process mode against the DDS mode
(same world and seed: same final estimates to 1e-9), and that every executable is found
the way `ros2 run <pkg> <exe>` finds it."""

import json
import os
import pathlib
import re
import subprocess

import pytest

from maslam_robot.ros.executors import events_executor_class

from conftest import TOP, assert_clean_run, WORLDS

from maslam_testbed.cli import run_in_process_cmd
from maslam_testbed.multihost_bench import estimates  # every number of the evaluation, keyed
from maslam_testbed.ros.launcher import executable, run_dds
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario  # end-to-end runs of whole worlds

ROUNDS = 40


@pytest.fixture(scope="module")
def tiny():
    return load_world(WORLDS / "tiny.yaml")


def test_dds_run_matches_ground_truth_and_in_process(tiny, ros_domain, tmp_path):
    dds = run_dds(tiny, 3, ROUNDS, tmp_path / "dds", {"fusion": "exact"}, progress=False)
    assert dds["mode"] == "dds" and dds["rounds"] == ROUNDS and dds["seed"] == 3
    assert (tmp_path / "dds" / "map.png").stat().st_size > 10_000
    assert_clean_run(dds)
    for r in dds["robots"]:
        # against ground truth: a few cm after 40 rounds of 5 % odometry noise (2-3 cm
        # now; the in-process run below gives the same figure to 1e-9)
        assert r["landmark_rmse"] < 0.05
        assert r["pose_error"]["xy"] < 1.0
        assert r["landmarks_known"] >= 4
        # the two robots meet: each learned the other's origin, by sight
        assert [o["of"] for o in r["origins"]] == [3 - r["id"]]
        assert r["origins"][0]["how"] == "sight"
        assert r["origins"][0]["error"] < 0.5
        assert r["exchanges"]["hard"] >= 1 and r["exchanges"]["bytes_received"] > 0
    local = run_in_process_cmd(
        tiny, 3, ROUNDS, tmp_path / "local", {"fusion": "exact"}, progress=False
    )
    assert_clean_run(local)
    a, b = estimates(dds), estimates(local)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-9), k


def test_executables_resolve_like_ros2_run(ros_domain, tmp_path):
    from ament_index_python.packages import get_package_prefix

    for pkg, exe in [
        ("maslam_robot", "slam_robot"),
        ("maslam_testbed", "testbed"),
        ("maslam_testbed", "maslam"),
    ]:
        path = pathlib.Path(get_package_prefix(pkg)) / "lib" / pkg / exe
        assert path.is_file() and os.access(path, os.X_OK), path
        assert executable(pkg, exe) == str(path)
    # the CLI entry point starts and lists its subcommands
    out = subprocess.run(
        [executable("maslam_testbed", "maslam"), "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0
    for sub in ("run", "montecarlo", "bench", "demo", "test"):
        assert sub in out.stdout
    # the testbed refuses a bad world with exit status 2 and no traceback
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\n")
    out = subprocess.run(
        [executable("maslam_testbed", "testbed"), "--ros-args", "-p", f"world_file:={bad}"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2, out.stderr
    assert "bad.yaml" in out.stderr and "Traceback" not in out.stderr


def test_route_robots_same_over_dds_and_in_process(ros_domain, tmp_path):
    """Closed-loop routes (maslam_robot.route): the way-points reach each node as the
    ``route`` parameter in its own frame; the robots steer the same way in both modes."""
    world = load_world(WORLDS / "shuttle_team_route.yaml")
    dds = run_dds(world, 2, 20, tmp_path / "dds", {"fusion": "exact"}, progress=False)
    local = run_in_process_cmd(
        world, 2, 20, tmp_path / "local", {"fusion": "exact"}, progress=False
    )
    assert_clean_run(dds)
    a, b = estimates(dds), estimates(local)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-9), k
    # they drove their routes to the turnarounds, where neighbours sight each other
    learned = {r["id"]: {o["of"]: o["how"] for o in r["origins"]} for r in dds["robots"]}
    assert learned[1][2] == learned[2][1] == learned[2][3] == learned[3][2] == "sight", learned


@pytest.mark.parametrize(
    "sharing, executor", [("full", "default"), ("lean", "default"), ("lean", "events")]
)
def test_exploring_robots_same_over_dds_and_in_process(ros_domain, tmp_path, sharing, executor):
    """Exploration, coverage exchange and all: the two modes make the same decisions.
    With ``sharing: lean`` (grid coverage, coverage views, maps resent less) the views
    cross the ROS messages (``Coverage.source_views``, ``GetMap.coverage_views``), so
    the two modes leave out the same chunks, byte for byte. With ``executor: events``
    every node spins in rclpy's EventsExecutor (one thread; the turn waits for its own
    replies): the same run."""
    if executor == "events" and events_executor_class() is None:
        pytest.skip("this rclpy has no EventsExecutor")
    world = load_world(WORLDS / "courtyard.yaml")
    overrides = {"fusion": "exact", **({"sharing": "lean"} if sharing == "lean" else {})}
    over_dds = {**overrides, **({"executor": executor} if executor != "default" else {})}
    dds = run_dds(world, 1, 30, tmp_path / "dds", over_dds, progress=False)
    local = run_in_process_cmd(world, 1, 30, tmp_path / "local", overrides, progress=False)
    spun = {
        "testbed": "EventsExecutor" if executor == "events" else "SingleThreadedExecutor",
        "robot1": "EventsExecutor" if executor == "events" else "MultiThreadedExecutor",
    }
    for name, kind in spun.items():
        log = (tmp_path / "dds" / "logs" / f"{name}.log").read_text()
        assert f"spinning in rclpy's {kind}" in log, (name, log[-2000:])
    # each robot logs where its turns went, at its end: 30 turns, the turn's wall time
    # at least its CPU time and its waits for replies; the robots answered as many
    # requests as they asked (hard and conditional, in the summary; none timed out)
    asked = sum(r["exchanges"]["hard"] + r["exchanges"]["conditional"] for r in dds["robots"])
    answered_all = 0
    for r in dds["robots"]:
        log = (tmp_path / "dds" / "logs" / f"robot{r['id']}.log").read_text()
        m = re.search(
            r"messaging: (\d+) turns, ([\d.]+) ms a turn \(([\d.]+) ms CPU\), of it "
            r"([\d.]+) ms waiting for replies \(([\d.]+) waits a turn\); answered (\d+) "
            r"requests, ([\d.]+) ms CPU each",
            log,
        )
        assert m is not None, log[-2000:]
        turns, wall, cpu, wait, waits, answered, each = (float(g) for g in m.groups())
        assert turns == 30 and 0.0 < cpu <= wall + 0.1 and 0.0 < wait <= wall
        assert 0.0 < waits and each > 0.0
        answered_all += int(answered)
    assert sum(r["exchanges"]["timeouts"] for r in dds["robots"]) == 0
    assert answered_all == asked > 0
    assert_clean_run(dds)
    assert_clean_run(local)
    a, b = estimates(dds), estimates(local)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-9), k
    for ra, rb in zip(dds["robots"], local["robots"]):
        assert ra["coverage"] == rb["coverage"]
        assert ra["exchanges"]["bytes_received"] == rb["exchanges"]["bytes_received"] > 0
    assert (tmp_path / "dds" / "coverage.png").exists()


def test_the_demo_command_runs_and_says_where_the_report_is(ros_domain, tmp_path):
    """`./maslam demo` (what `make demo` runs), cut to 3 rounds: the whole path through
    cmd_demo and cmd_run over DDS, in a domain the command reserves itself."""
    out = subprocess.run(
        [str(TOP / "maslam"), "demo", "--rounds", "3", "--out", str(tmp_path / "demo")],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    report = tmp_path / "demo" / "report.html"
    assert f"report: {report.resolve()}" in out.stdout
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["rounds"] == 3 and len(summary["robots"]) == 3
    assert summary["health"]["status"] == "clean"


def test_messaging_times_sum_and_say_it_per_turn():
    from maslam_robot.ros.node import MessagingTimes

    t = MessagingTimes()
    assert t.line().startswith("messaging: 0 turns, 0.0 ms a turn")  # (no division by 0)
    t.add_turn(0.030, 0.020)
    t.add_turn(0.010, 0.006)
    t.add_wait(0.004)
    t.add_wait(0.002)
    t.add_wait(0.003)
    t.add_answer(0.001)
    t.add_answer(0.002)
    assert t.line() == (
        "messaging: 2 turns, 20.0 ms a turn (13.0 ms CPU), of it 4.5 ms waiting for "
        "replies (1.50 waits a turn); answered 2 requests, 1.50 ms CPU each"
    )


def test_relay_hops_cross_dds_and_give_the_in_process_run(ros_domain, tmp_path):
    """``relay_hops`` over real DDS: the hop counts travel in GetMap's response, and the
    run is the in-process run to 1e-9, the bytes and the coverage the same; the limit
    changes what travels (the run without it receives other bytes)."""
    world = load_world(WORLDS / "relay.yaml")
    lean = {"fusion": "exact", "sharing": "lean"}
    over = {**lean, "relay_hops": 1}
    dds = run_dds(world, 2, 30, tmp_path / "dds", over, progress=False)
    local = run_in_process_cmd(world, 2, 30, tmp_path / "local", over, progress=False)
    plain = run_in_process_cmd(world, 2, 30, tmp_path / "plain", lean, progress=False)
    assert_clean_run(dds)
    a, b = estimates(dds), estimates(local)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-9), k
    for ra, rb, rp in zip(dds["robots"], local["robots"], plain["robots"]):
        assert ra["coverage"] == rb["coverage"]
        assert ra["exchanges"]["bytes_received"] == rb["exchanges"]["bytes_received"] > 0
        assert ra["exchanges"]["bytes_received"] != rp["exchanges"]["bytes_received"]
