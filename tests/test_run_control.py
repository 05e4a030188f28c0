"""Controlling a running DDS run from outside, with real processes over real DDS.

- ``./maslam post-task`` posts a gathering task to a robot of a running run, signed with
  the run's key from its parameter files: a way-point outside the arena is refused with
  its reason (exit 1), a good task is accepted (exit 0), the same id again is refused;
  summary.json then records the task, learned by the robot it was posted to. The same
  request without the run's id and key (what ``ros2 service call`` sends) is refused
  and changes nothing.
- SIGTERM to ``./maslam run`` ends it as Ctrl-C does: every process of the run (the
  robots and the testbed) is stopped, none is left behind.
"""

import json
import os
import pathlib
import signal
import subprocess
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from conftest import TOP, WORLDS

from maslam_msgs_py.srv import PostTask

from maslam_testbed.ros.launcher import start_dds
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario

MASLAM = str(TOP / "maslam")


def post(out, domain, task_id, x, y):
    cmd = [MASLAM, "post-task", "--out", str(out), "--domain", str(domain), "--robot", "1"]
    cmd += ["--task-id", str(task_id), "--waypoint", str(x), str(y)]
    cmd += ["--robots-needed", "1", "--radius", "1.5"]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120)


def unsigned_post(domain, task_id):
    """The request ``ros2 service call /robot1/post_task ...`` would send: no key."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    node = rclpy.create_node("unsigned_poster", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        client = node.create_client(PostTask, "/robot1/post_task")
        assert client.wait_for_service(timeout_sec=60.0)
        req = PostTask.Request()
        req.task_id, req.waypoint_x, req.waypoint_y = task_id, 2.0, 1.0
        req.robots_needed, req.radius = 1, 1.5
        future = client.call_async(req)
        executor.spin_until_future_complete(future, timeout_sec=30.0)
        assert future.done()
        return future.result()
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)


def test_post_task_is_signed_with_the_runs_key(tmp_path, ros_domain):
    world = load_world(WORLDS / "tiny.yaml")
    out = tmp_path / "run"
    results, unsigned = [], []

    def before_first_turn():  # the robots are up; the testbed starts after this
        unsigned.append(unsigned_post(ros_domain, 9))
        for x, y in ((1e6, 0.0), (2.0, 1.0), (2.0, 1.0)):
            results.append(post(out, ros_domain, 7, x, y))

    run = start_dds(world, 0, 20, out, {}, domain=ros_domain, before_testbed=before_first_turn)
    try:
        code = run.testbed.wait(timeout=300)  # only against a hang
    finally:
        run.stop()
    assert code == 0
    outside, accepted, again = results
    assert outside.returncode == 1 and "outside the arena" in outside.stderr, outside
    assert accepted.returncode == 0 and "task 7 accepted by robot 1" in accepted.stdout, accepted
    assert again.returncode == 1 and "already known" in again.stderr, again
    (refused,) = unsigned
    assert not refused.accepted and "refused (foreign_run)" in refused.reason  # no run id
    summary = json.loads((out / "summary.json").read_text())
    (task,) = summary["gather"]  # task 9 was never taken
    assert task["id"] == 7 and task["robot"] == 1 and "1" in task["learned"], task
    robot1 = next(r for r in summary["robots"] if r["id"] == 1)
    assert robot1["refused"] == {"foreign_run": 1, "unauthenticated": 0, "replayed": 0}


def run_processes(out: pathlib.Path) -> list:
    """Pids of the processes started with a parameter file under ``out``."""
    pids = []
    for p in pathlib.Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmdline = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if f"{out}/params/" in cmdline:
            pids.append(int(p.name))
    return pids


def test_sigterm_stops_every_process_of_the_run(tmp_path):
    out = tmp_path / "run"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    cmd = [MASLAM, "run", "--world", str(WORLDS / "tiny.yaml"), "--rounds", "100000"]
    proc = subprocess.Popen(
        cmd + ["--no-record", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120
        while len(run_processes(out)) < 3 and time.monotonic() < deadline:
            time.sleep(0.5)
        assert len(run_processes(out)) == 3, "the two robots and the testbed never came up"
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) == 130
        deadline = time.monotonic() + 30
        while run_processes(out) and time.monotonic() < deadline:
            time.sleep(0.5)
        assert run_processes(out) == [], "processes of the run outlived it"
    finally:
        if proc.poll() is None:
            proc.kill()
        for pid in run_processes(out):
            os.kill(pid, signal.SIGKILL)
