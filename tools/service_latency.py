#!/usr/bin/env python3
"""Where a GetMap round trip's time goes: a client/server ping-pong between two processes.

    tools/service_latency.py --domain D [--calls 300] [--maps 3] [--entries 40]
        [--configs robot,minimal,...] [--listeners 0,19] [--repeat 1] [--load 0]

Each setting starts a server process (this file, ``--role server``) and a caller process
(``--role caller``) that calls it ``--calls`` times, one call after another (after
``--warmup`` calls), with a reply of ``--maps`` maps of ``--entries`` entries each (a lean
map reply of ``scale20`` is 1-3 maps of 20-100 entries). It prints the round trip's
percentiles, the median's ratio to the first setting's, and the round trip in legs:

- ``to server``: from just before the request is built to the server's callback
  (the request's message and serialisation, DDS, the server's executor);
- ``server``: the server's callback (building the reply message);
- ``back``: from the end of the server's callback to the caller holding the reply
  (the reply's serialisation, DDS, the caller's executor and how it waits).

The clocks are CLOCK_MONOTONIC of the same host, so the legs of one call add up.
Configurations, ``server-caller`` (one name: both sides):

- ``minimal``: a plain node spun by ``SingleThreadedExecutor.spin`` / a plain node's
  ``call_async`` and ``spin_until_future_complete`` in the calling thread;
- ``robot``: ``SlamRobotNode`` (its services, callback groups, 19 peer clients,
  publishers) spun as ``slam_robot`` spins it (``MultiThreadedExecutor(4)``,
  ``spin_once(1.0)`` in a loop), its get_map answering a prepared reply through
  ``reply_to_msg`` / the same node type asking through ``RosPeers.request_all`` from a
  thread of its own (where a turn runs) while its main thread spins: the robots' code;
- ``robot-testbed``: the testbed's ``_call`` (``spin_once(timeout_sec=left)`` until done);
- ``robot-minimal``, ``minimal-robot``: one side of each.

``--listeners 0,19`` runs every configuration once with no other robot and once with
19 idle robots (``SlamRobotNode`` each, spun as ``slam_robot``, each with a get_map
client of every other robot, the server's too: what a 20-robot run has), and prints the
CPU time those used per call (``/proc``, measured over the calls alone). ``--repeat``
alternates the settings that often; ``--load N`` runs N busy processes meanwhile.

Runs on whatever load the machine has: compare settings of one invocation, not numbers
of different ones. Prints no verdict. Needs the built workspace (``source
install/setup.bash``; the robot code is whatever that install holds, so sourcing another
tree's install measures that tree) and ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np

from maslam_testbed.ros.launcher import child_env

SERVER_ID = 2
CLIENT_ID = 1
TEAM = 20  # robots in scale20: each node has a client for each of the other 19
CONFIGS = ("minimal", "robot", "robot-minimal", "minimal-robot", "robot-testbed")


def make_reply(maps: int, entries: int, seed: int = 0):
    """A MapReply of ``maps`` maps of ``entries`` entries (random, symmetric P)."""
    from maslam_robot.exchange import MapReply
    from maslam_robot.fusion import GaussianMap

    rng = np.random.default_rng(seed)
    out = []
    for k in range(maps):
        n = 3 + 2 * entries
        A = rng.standard_normal((n, n))
        out.append(
            GaussianMap(
                SERVER_ID + k,
                10,
                rng.standard_normal(n),
                A @ A.T,
                np.arange(1, entries + 1),
                np.zeros(entries, dtype=np.uint8),
                np.zeros((entries, 3)),
            )
        )
    return MapReply(True, "", out)


def mark(k: int, args) -> None:
    """Tell the bench when the measured calls start (after the warm-up) and end."""
    if k == args.warmup:
        print("START", flush=True)
    elif k == args.warmup + args.calls:
        print("END", flush=True)


def stamp_reason(t0: float) -> str:
    return f"{t0:.9f} {time.monotonic():.9f}"


# ------------------------------------------------------------------ servers
def serve_minimal(reply, args) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from maslam_msgs_py.msg import MapState
    from maslam_msgs_py.srv import GetMap
    from maslam_robot.ros.conversions import reply_to_msg

    rclpy.init()
    node = Node("slam_robot", namespace=f"/robot{SERVER_ID}")

    def on_get_map(request, response):
        t0 = time.monotonic()
        msg = reply_to_msg(reply, GetMap, MapState)
        msg.reason = stamp_reason(t0)
        return msg

    node.create_service(GetMap, "get_map", on_get_map)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass


def robot_node(robot_id: int, reply=None):
    """A SlamRobotNode of robot ``robot_id`` in a team of :data:`TEAM`; with ``reply``
    its get_map answers that (stamped) instead of asking its core."""
    from rclpy.parameter import Parameter

    from maslam_msgs_py.msg import MapState
    from maslam_msgs_py.srv import GetMap
    from maslam_robot.ros.conversions import reply_to_msg
    from maslam_robot.ros.node import SlamRobotNode

    class BenchRobot(SlamRobotNode):
        def _get_map(self, request, response):
            t0 = time.monotonic()
            with self.lock:  # as the node: the core's lock around the reply
                msg = reply_to_msg(reply, GetMap, MapState, self.get_clock().now().to_msg())
            msg.reason = stamp_reason(t0)
            return msg

    cls = SlamRobotNode if reply is None else BenchRobot
    peers = ",".join(str(i) for i in range(1, TEAM + 1))
    return cls(
        namespace=f"/robot{robot_id}",
        parameter_overrides=[
            Parameter("robot_id", value=robot_id),
            Parameter("peers", value=peers),
            Parameter("exchange_timeout", value=2.0),
        ],
    )


def spin_like_slam_robot(executor, stop) -> None:
    """``maslam_robot.ros.node.main``'s loop."""
    import rclpy

    while rclpy.ok() and not stop():
        executor.spin_once(timeout_sec=1.0)


def run_robot(robot_id: int, reply=None) -> None:
    """Robot ``robot_id`` (answering with ``reply``, if given) spun as ``slam_robot`` spins
    it, until interrupted."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor

    rclpy.init()
    node = robot_node(robot_id, reply)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    try:
        spin_like_slam_robot(executor, lambda: False)
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass


def serve_robot(reply, args) -> None:
    run_robot(SERVER_ID, reply)


# ------------------------------------------------------------------ callers
def call_plain(args, wait):
    """Per call (send, server start, server end, reply held) monotonic times of a plain
    rclpy node's client; ``wait(executor, client, future)`` waits for each reply."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from maslam_msgs_py.srv import GetMap
    from maslam_robot.exchange import MapRequest
    from maslam_robot.ros.conversions import reply_from_msg, request_to_msg

    rclpy.init()
    node = Node("caller")
    client = node.create_client(GetMap, f"/robot{SERVER_ID}/get_map")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    if not client.wait_for_service(timeout_sec=30.0):
        raise SystemExit("server not found")
    times = []
    try:
        for k in range(args.warmup + args.calls + 1):
            mark(k, args)
            if k == args.warmup + args.calls:
                break
            t_send = time.monotonic()
            msg = request_to_msg(MapRequest(CLIENT_ID, hard=True), GetMap)
            future = client.call_async(msg)
            wait(executor, client, future)
            reply = reply_from_msg(future.result())
            t_back = time.monotonic()
            if k >= args.warmup:
                a, b = map(float, reply.reason.split())
                times.append((t_send, a, b, t_back))
    finally:
        node.destroy_node()
        rclpy.shutdown()
    return times


def wait_minimal(executor, client, future) -> None:
    """rclpy's own wait: ``spin_until_future_complete``."""
    executor.spin_until_future_complete(future, timeout_sec=10.0)


def wait_like_testbed(executor, client, future) -> None:
    """The testbed's ``_call``: ``spin_once(timeout_sec=left)`` until done."""
    deadline = time.monotonic() + 10.0
    while not future.done():
        executor.spin_once(timeout_sec=deadline - time.monotonic())
    client.remove_pending_request(future)


def call_robot(args):
    import rclpy
    from rclpy.executors import MultiThreadedExecutor

    from maslam_robot.exchange import MapRequest

    rclpy.init()
    node = robot_node(CLIENT_ID)
    executor = MultiThreadedExecutor(num_threads=4)
    executor.add_node(node)
    times: list = []
    done = threading.Event()
    failed: list = []

    def turn():  # as a take_turn callback: in a thread while the main thread spins
        try:
            client = node.peers._client(SERVER_ID)
            if not client.wait_for_service(timeout_sec=30.0):
                raise RuntimeError("server not found")
            for k in range(args.warmup + args.calls + 1):
                mark(k, args)
                if k == args.warmup + args.calls:
                    break
                t_send = time.monotonic()
                (reply,) = node.peers.request_all([(SERVER_ID, MapRequest(CLIENT_ID, hard=True))])
                t_back = time.monotonic()
                if reply is None:  # a first reply may be lost while the reply path matches
                    if k < args.warmup:
                        continue
                    raise RuntimeError("no reply")
                if k >= args.warmup:
                    a, b = map(float, reply.reason.split())
                    times.append((t_send, a, b, t_back))
        except Exception as exc:  # reported by the caller
            failed.append(exc)
        finally:
            done.set()

    threading.Thread(target=turn, daemon=True).start()
    try:
        spin_like_slam_robot(executor, done.is_set)
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.shutdown()
    if failed:
        raise SystemExit(f"caller failed: {failed[0]!r}")
    return times


def listen(args) -> None:
    """An idle robot (robot ``args.listener_id``) spun as ``slam_robot`` is: like every
    robot of a team it holds a get_map client of every other robot, the server's too."""
    run_robot(args.listener_id)


SERVERS = {"minimal": serve_minimal, "robot": serve_robot}
CALLERS = {
    "minimal": lambda args: call_plain(args, wait_minimal),
    "robot": call_robot,
    "testbed": lambda args: call_plain(args, wait_like_testbed),
}


def split(config: str):
    server, _, caller = config.partition("-")
    return server, caller or server


def measure(config: str, args, listeners=()):
    """The calls' times (rows of send, server start, server end, reply held) and the CPU
    seconds ``listeners`` used while the calls were made (after the warm-up)."""
    server, caller = split(config)
    env = child_env(args.domain)
    cmd = [sys.executable, os.path.abspath(__file__), "--role", "server", "--server", server]
    cmd += ["--maps", str(args.maps), "--entries", str(args.entries)]
    proc = subprocess.Popen(cmd, env=env)
    rows, cpu = [], 0.0
    try:
        # the caller runs in a child too: one rclpy context per process, fresh each time
        call = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__), "--role", "caller", "--caller", caller]
            + ["--calls", str(args.calls), "--warmup", str(args.warmup)],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert call.stdout is not None
        for line in call.stdout:
            if line.startswith("START"):
                cpu -= sum(cpu_seconds(p.pid) for p in listeners)
            elif line.startswith("END"):
                cpu += sum(cpu_seconds(p.pid) for p in listeners)
            elif line.startswith("T "):
                rows.append([float(v) for v in line.split()[1:]])
        if call.wait() != 0:
            raise SystemExit(f"{config}: the caller failed (its output above)")
    finally:
        stop([proc])
    return np.array(rows), cpu


def describe(t: np.ndarray) -> dict:
    ms = 1e3
    return {
        "round trip": (t[:, 3] - t[:, 0]) * ms,
        "to server": (t[:, 1] - t[:, 0]) * ms,
        "server": (t[:, 2] - t[:, 1]) * ms,
        "back": (t[:, 3] - t[:, 2]) * ms,
    }


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of process ``pid`` so far (``/proc/<pid>/stat``)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def start_listeners(count: int, domain: int) -> list:
    env = child_env(domain)
    cmd = [sys.executable, os.path.abspath(__file__), "--role", "listener", "--listener-id"]
    procs = [subprocess.Popen(cmd + [str(3 + k)], env=env) for k in range(count)]
    # started and discovered (their CPU use settled) before the server starts
    last, t_end = -1.0, time.monotonic() + 120.0
    while procs and time.monotonic() < t_end:
        time.sleep(2.0)
        now = sum(cpu_seconds(p.pid) for p in procs)
        if now - last < 0.02 * len(procs):
            break
        last = now
    return procs


def stop(procs) -> None:
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID for the pair")
    ap.add_argument("--calls", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--maps", type=int, default=3)
    ap.add_argument("--entries", type=int, default=40)
    ap.add_argument("--configs", default=",".join(CONFIGS))
    ap.add_argument(
        "--listeners",
        default="0",
        help="comma-separated counts of idle robots (SlamRobotNode, each with a get_map "
        "client of every other robot, the server's too) to run meanwhile, each in turn",
    )
    ap.add_argument("--repeat", type=int, default=1, help="alternate the settings this often")
    ap.add_argument("--load", type=int, default=0, help="busy processes to run meanwhile")
    ap.add_argument("--role", choices=("bench", "server", "caller", "listener"), default="bench")
    ap.add_argument("--server", choices=tuple(SERVERS), default="minimal")
    ap.add_argument("--listener-id", type=int, default=3)
    ap.add_argument("--caller", choices=tuple(CALLERS), default="minimal")
    args = ap.parse_args(argv)
    if args.role == "server":
        SERVERS[args.server](make_reply(args.maps, args.entries), args)
        return 0
    if args.role == "listener":
        listen(args)
        return 0
    if args.role == "caller":
        for row in CALLERS[args.caller](args):  # START and END printed by the caller
            print("T " + " ".join(f"{v:.9f}" for v in row))
        return 0
    if args.domain is None:
        ap.error("--domain is required (a ROS_DOMAIN_ID no other graph uses)")
    configs = [c.strip() for c in args.configs.split(",") if c.strip()]
    for c in configs:
        if c not in CONFIGS:
            ap.error(f"unknown configuration {c!r} (known: {', '.join(CONFIGS)})")
    listeners = [int(v) for v in args.listeners.split(",") if v.strip()]
    reply = make_reply(args.maps, args.entries)
    burners = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)
    ]
    try:
        return bench(args, configs, listeners, reply)
    finally:
        stop(burners)


def bench(args, configs, listeners, reply) -> int:
    print(
        f"reply: {args.maps} maps of {args.entries} entries, {reply.payload_bytes() / 1e3:.1f}"
        f" kB; {args.calls} calls per setting; {args.load} busy processes; load average"
        f" {os.getloadavg()[0]:.2f}"
    )
    print(
        f"{'config':14s} {'listeners':>9s} {'leg':11s} {'median':>8s} {'mean':>8s} {'p90':>8s}"
        f" {'p99':>8s}  ratio  listeners' CPU/call"
    )
    base = None
    for rep in range(args.repeat):
        for c in configs:
            for n in listeners:
                procs = start_listeners(n, args.domain)
                try:
                    times, cpu = measure(c, args, procs)
                    legs = describe(times)
                finally:
                    stop(procs)
                if base is None:
                    base = float(np.median(legs["round trip"]))
                for name, v in legs.items():
                    med = float(np.median(v))
                    extra = ""
                    if name == "round trip":
                        extra = f"{med / base:6.2f}  {1e3 * cpu / len(v):6.2f} ms"
                    print(
                        f"{c:14s} {n:9d} {name:11s} {med:8.2f} {float(np.mean(v)):8.2f}"
                        f" {float(np.percentile(v, 90)):8.2f}"
                        f" {float(np.percentile(v, 99)):8.2f}  {extra}"
                    )
    print(
        f"(ms; ratio: the round trip's median over the first setting's; load average now "
        f"{os.getloadavg()[0]:.2f})"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
