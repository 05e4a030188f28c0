"""Faults: a robot process killed mid-run, the testbed stopping, replies lost; and long
runs: the same world and seed twice give the same summary, a soak stays sound.

Stated bounds (printed here, not asserted: no test asserts on wall-clock time): a dead
robot costs the testbed at most ``turn_timeout`` per round (its turn times out; once DDS
has noticed the death, the call is not even made), and each live robot that asks it for
maps at most ``2 exchange_timeout`` (wait for the service, then for the answer). The
timeouts below only keep a broken run from hanging the suite.
"""

import json
import os
import re
import signal
import threading
import time

import pytest

from conftest import WORLDS

from maslam_testbed.cli import run_in_process_cmd
from maslam_testbed.ros.launcher import start_dds
from maslam_testbed.montecarlo import run_montecarlo
from maslam_testbed.runner import run_in_process
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario  # end-to-end runs of whole worlds

TURN_TIMEOUT = 1.0
EXCHANGE_TIMEOUT = 0.25


@pytest.fixture(scope="module")
def tiny():
    return load_world(WORLDS / "tiny.yaml")


class TurnWatch:
    """Counts the turns of robots from their ``pose`` topic (published once per turn)."""

    def __init__(self, domain_id, robot_ids):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from geometry_msgs.msg import PoseWithCovarianceStamped

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("turn_watch", context=self.context)
        self.turns = {r: 0 for r in robot_ids}
        for r in robot_ids:
            self.node.create_subscription(
                PoseWithCovarianceStamped, f"/robot{r}/pose", lambda _m, r=r: self._count(r), 10
            )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _count(self, r):
        self.turns[r] += 1

    def wait(self, robot_id, n, timeout):
        deadline = time.monotonic() + timeout
        while self.turns[robot_id] < n:
            assert time.monotonic() < deadline, (
                f"robot {robot_id} made {self.turns[robot_id]} turns"
            )
            time.sleep(0.05)

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def cpu_seconds(pid) -> float:
    """User + system CPU time of a process, all its threads (from /proc/<pid>/stat)."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rounds_done(log_path) -> int:
    """Rounds the testbed has played, from its progress lines (one per 10 % in a log)."""
    try:
        found = re.findall(r"(\d+)/\d+ rounds", log_path.read_text())
    except FileNotFoundError:
        return 0
    return int(found[-1]) if found else 0


def test_robot_killed_mid_run(tiny, ros_domain, tmp_path):
    """SIGKILL robot 2 once the testbed has played 5 rounds: the run goes on and completes,
    robot 2 is lost, its turns and robot 1's calls to it time out."""
    rounds = 14
    run = start_dds(
        tiny,
        1,
        rounds,
        tmp_path,
        {"exchange_timeout": EXCHANGE_TIMEOUT},
        {"turn_timeout": TURN_TIMEOUT, "progress": True},
    )
    log = tmp_path / "logs" / "testbed.log"
    try:
        deadline = time.monotonic() + 90
        while rounds_done(log) < 5:
            assert time.monotonic() < deadline and run.testbed.poll() is None, log.read_text()
            time.sleep(0.01)
        os.kill(run.robots[2].pid, signal.SIGKILL)
        t_kill = time.monotonic()
        done = rounds_done(log)
        left = rounds - done
        bound = left * (TURN_TIMEOUT + 2 * EXCHANGE_TIMEOUT) + TURN_TIMEOUT  # stated, printed
        code = run.testbed.wait(timeout=300)  # only against a hang
        elapsed = time.monotonic() - t_kill
    finally:
        codes = run.stop()
    print(
        f"\nkill after {done} rounds; the run ended {elapsed:.1f} s later ({left} rounds "
        f"left, stated bound {bound:.1f} s + report and plots)"
    )
    assert code == 0, log.read_text()[-2000:]
    assert codes["robot1"] == 0 and codes["robot2"] == -signal.SIGKILL
    summary = json.loads((tmp_path / "summary.json").read_text())
    robots = {r["id"]: r for r in summary["robots"]}
    assert robots[2]["lost"] and not robots[1]["lost"]
    assert robots[1]["turn_failures"] == 0  # robot 1 answered every turn
    assert robots[2]["turn_failures"] >= left - 1
    assert robots[1]["exchanges"]["timeouts"] >= 1  # its calls to robot 2 timed out
    # every timed-out call was withdrawn: nothing left pending, in the testbed or robot 1
    assert summary["pending_requests"] == {"testbed": 0, "robots": {"1": 0}}
    assert robots[1]["landmark_rmse"] < 0.5
    print(
        f"robot 2: lost {robots[2]['lost']}, turn failures {robots[2]['turn_failures']}; "
        f"robot 1: exchange timeouts {robots[1]['exchanges']['timeouts']}; "
        f"testbed wall {summary['wall_s']:.1f} s for {rounds} rounds"
    )


def test_robots_idle_and_exit_cleanly_when_the_testbed_stops(tiny, ros_domain, tmp_path):
    """The testbed dies mid-run: robots keep waiting (they neither exit nor crash), and
    exit with status 0 on SIGINT (robot 1) and on SIGTERM (robot 2). Their CPU use while
    waiting is printed, not asserted."""
    watch = TurnWatch(ros_domain, [1, 2])
    run = start_dds(tiny, 1, 100_000, tmp_path, {}, {})
    try:
        watch.wait(2, 3, timeout=90)
        os.kill(run.testbed.pid, signal.SIGKILL)
        run.testbed.wait(timeout=10)
        time.sleep(0.5)  # a turn in progress ends
        procs = run.robots
        cpu0 = {r: cpu_seconds(p.pid) for r, p in procs.items()}
        time.sleep(3.0)
        cpu = {r: cpu_seconds(p.pid) - cpu0[r] for r, p in procs.items()}
        print(f"\nCPU used in 3 s of waiting: {cpu}")
        assert all(p.poll() is None for p in procs.values()), {
            r: p.returncode for r, p in procs.items()
        }  # still waiting for a testbed
        exit_s = {}
        for r, sig in ((1, signal.SIGINT), (2, signal.SIGTERM)):
            t = time.monotonic()
            procs[r].send_signal(sig)
            assert procs[r].wait(timeout=10) == 0, (r, sig)
            exit_s[r] = time.monotonic() - t
        print(f"exit after SIGINT (robot 1) / SIGTERM (robot 2): {exit_s} s")
    finally:
        run.stop()
        watch.close()


def test_lost_replies_runs_complete_and_stay_consistent(tiny, tmp_path):
    """30 % of replies lost (deterministic per robot): never over-confident."""
    overrides = {"drop_reply_probability": 0.3}
    res = run_montecarlo(
        tiny,
        runs=10,
        rounds=80,
        seed=7,
        out=tmp_path,
        overrides=overrides,
        progress=False,
        plot=False,
    )
    assert (
        res["checks"]["nonfinite"] == res["checks"]["not_psd"] == res["checks"]["asymmetric"] == 0
    )
    for rid, other in ((1, 2), (2, 1)):
        for key in (f"robot{rid}/map", f"robot{rid}/origin{other}"):
            s = res["summary"][key]
            print(f"{key}: {s}")
            assert s["steps"] > 50 and s["fraction_not_over"] >= 0.9, (key, s)
    # the drops happen, are counted, and are the same in a second run
    dropped = []
    for _ in range(2):
        loop, cores = run_in_process(tiny, 7, 80, overrides)
        # (lost, replies that arrived: every request but the timed-out ones, as reported)
        dropped.append(
            {
                rid: (
                    c.stats.dropped,
                    c.stats.hard + c.stats.conditional - c.stats.timeouts,
                    c.report()["exchanges"]["dropped"],
                )
                for rid, c in cores.items()
            }
        )
    assert dropped[0] == dropped[1]
    for rid, (n, replies, reported) in dropped[0].items():
        assert n == reported and 0.15 * replies <= n <= 0.45 * replies, dropped[0]


@pytest.mark.parametrize(
    "world,overrides", [("tiny", {"drop_reply_probability": 0.3}), ("relay", {})]
)
def test_same_world_and_seed_twice_same_summary(world, overrides, tmp_path):
    w = load_world(WORLDS / f"{world}.yaml")
    texts = []
    for name in ("a", "b"):
        s = run_in_process_cmd(w, 11, 60, tmp_path / name, overrides, progress=False)
        s.pop("wall_s")
        texts.append(json.dumps(s, sort_keys=True))
    assert texts[0] == texts[1]


def test_soak_loop_short():
    from maslam_testbed.soak import soak

    t = time.monotonic()
    r = soak(WORLDS / "loop.yaml", 1500)
    print(f"\nsoak of 1500 rounds: {time.monotonic() - t:.1f} s")
    assert r["ok"], r["failures"]
    assert r["checks"] == 3000
    assert r["peak_rss_mb_end"] - r["peak_rss_mb_1000"] < 20.0


def test_slow_robot_commands_refused_and_it_is_told(tiny, ros_domain, tmp_path):
    """Robot 2 answers every turn 1.5 s late; the testbed waits turn_timeout (0.5 s) for it
    and goes on: every one of its turns fails and none of its commands is carried out.
    Robot 2 learns its commands were not carried out and undoes their predictions, so its
    estimate stays right although it never moves. (Time per round: printed only.)"""
    rounds, timeout, delay = 6, 0.5, 1.5
    run = start_dds(
        tiny,
        2,
        rounds,
        tmp_path,
        {"exchange_timeout": EXCHANGE_TIMEOUT},
        {"turn_timeout": timeout},
        per_robot={2: {"turn_delay": delay}},
    )
    try:
        code = run.testbed.wait(timeout=120)  # only against a hang
    finally:
        run.stop()
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    robots = {r["id"]: r for r in summary["robots"]}
    per_round = summary["wall_s"] / rounds  # printed below, not asserted
    # robot 2 answered nothing in time, robot 1 every turn
    assert robots[2]["turn_failures"] == rounds
    assert robots[1]["turn_failures"] == 0
    # robot 2 never moved, and knows it: each late turn is told the previous command was
    # not carried out (and the report the last one), and undoes its prediction. Its late
    # turns queue up, so it works through only some of them before the run ends.
    assert robots[2]["pose_error"]["xy"] < 0.05 and robots[2]["pose_error"]["heading"] < 0.01
    assert robots[2]["exchanges"]["unapplied_undone"] >= 1
    print(
        f"\nslow robot: {per_round:.2f} s per round with turn_timeout {timeout} s; "
        f"robot 2 undid {robots[2]['exchanges']['unapplied_undone']} predictions"
    )
