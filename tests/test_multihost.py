"""Robots on separate hosts: the parameter files of a host, the discovery options, the test
hosts (network namespaces, user-space delay and loss) and a small multi-host run over
lossy links, compared with the in-process run of the same world and seed."""

import json
import math
import os
import pathlib
import signal
import subprocess
import sys

import pytest
import yaml

from conftest import TOP, WORLDS, assert_clean_run

from maslam_testbed import cli
from maslam_testbed.ros import hosts
from maslam_testbed.ros.launcher import LaunchError
from maslam_testbed.world import load_world


def _lab_or_skip():
    from maslam_testbed.netlab import unavailable

    why = unavailable()
    if why:
        pytest.skip(f"no test hosts here: {why}")


def _yaml_strings(node):
    if isinstance(node, dict):
        for v in node.values():
            yield from _yaml_strings(v)
    elif isinstance(node, list):
        for v in node:
            yield from _yaml_strings(v)
    elif isinstance(node, str):
        yield node


def test_params_only_writes_portable_private_files_and_every_host_reuses_the_run(tmp_path, capsys):
    out = tmp_path / "mh"
    args = ["run", "--world", str(WORLDS / "relay.yaml"), "--out", str(out), "--params-only"]
    assert cli.main(args + ["--rounds", "30"]) == 0
    pdir = out / "params"
    names = {p.name for p in pdir.iterdir()}
    assert names == {"run.key", "run.yaml", "relay.yaml", "testbed.yaml"} | {
        f"robot{i}.yaml" for i in (1, 2, 3)
    }
    assert pdir.stat().st_mode & 0o777 == 0o700
    for p in pdir.iterdir():
        assert p.stat().st_mode & 0o777 == 0o600, p
    world = load_world(WORLDS / "relay.yaml")
    expected = hosts.derived_timeouts(world, 30)
    tb = yaml.safe_load((pdir / "testbed.yaml").read_text())["/testbed"]["ros__parameters"]
    assert tb["world_file"] == "params/relay.yaml" and tb["out_dir"] == "."
    assert tb["key_file"] == "params/run.key"
    assert tb["report_timeout"] == expected.report and tb["turn_timeout"] == expected.turn
    run_id = tb["run_id"]
    key = (pdir / "run.key").read_bytes()
    for i in (1, 2, 3):
        doc = yaml.safe_load((pdir / f"robot{i}.yaml").read_text())
        (section,) = doc.values()
        p = section["ros__parameters"]
        assert list(doc) == [f"/robot{i}/slam_robot"] and p["robot_id"] == i
        assert p["run_id"] == run_id and p["key_file"] == "params/run.key"
        assert p["concurrent_exchange"] is True
        assert p["exchange_timeout"] == expected.exchange
    # no path of the machine that wrote them
    for p in pdir.glob("*.yaml"):
        text = p.read_text()
        assert str(tmp_path) not in text and str(TOP) not in text, p
        for s in _yaml_strings(yaml.safe_load(text)):
            assert not s.startswith("/") or s.startswith("/robot") or s == "/testbed", (p, s)
    printed = capsys.readouterr().out
    assert "--role robot:3" in printed and "--role testbed" in printed
    # a second host (the folder copied there) keeps the run's id and key
    assert cli.main(args + ["--rounds", "30"]) == 0
    tb2 = yaml.safe_load((pdir / "testbed.yaml").read_text())["/testbed"]["ros__parameters"]
    assert tb2["run_id"] == run_id and (pdir / "run.key").read_bytes() == key
    assert "reused" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra,msg",
    [
        (["--role", "robot:9", "--domain", "7"], "robot 9 is not in"),
        (["--role", "testbed"], "needs --domain"),
        (["--role", "robots", "--domain", "7"], "expected testbed or robot:<id>"),
        (["--discovery", "static", "--peers", "", "--role", "robot:1", "--domain", "7"], "peers"),
    ],
)
def test_bad_roles_end_with_a_clear_error_and_status_2(tmp_path, capsys, monkeypatch, extra, msg):
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    args = ["run", "--world", str(WORLDS / "tiny.yaml"), "--out", str(tmp_path / "o"), *extra]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    assert msg in err, err


def test_discovery_options():
    base = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTDDS_BUILTIN_TRANSPORTS": "SHM"}
    local = hosts.discovery_env(base, "localhost")
    assert local["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert "FASTRTPS_DEFAULT_PROFILES_FILE" not in local
    subnet = hosts.discovery_env(base, "subnet")
    assert subnet["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "SUBNET"
    assert pathlib.Path(subnet["FASTRTPS_DEFAULT_PROFILES_FILE"]) == hosts.PROFILE
    assert "FASTDDS_BUILTIN_TRANSPORTS" not in subnet
    static = hosts.discovery_env(base, "static", "10.0.0.2,10.0.0.3")
    assert static["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    assert static["ROS_STATIC_PEERS"] == "10.0.0.2;10.0.0.3"
    with pytest.raises(LaunchError, match="peers"):
        hosts.discovery_env(base, "static")
    with pytest.raises(LaunchError, match="discovery"):
        hosts.discovery_env(base, "everywhere")


# ------------------------------------------------------------------ test hosts
ECHO = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("0.0.0.0", 9000))
print("up", flush=True)
while True:
    data, peer = s.recvfrom(2048)
    s.sendto(data, peer)
"""
PROBE = """
import json, socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.settimeout(0.2)
while True:  # until one echo is back: both hosts have resolved the other's address (ARP)
    s.sendto(b"warm", (sys.argv[1], 9000))
    try:
        if s.recvfrom(2048)[0] == b"warm":
            break
    except socket.timeout:
        pass
sent, rtts = {}, {}


def take(timeout):
    s.settimeout(timeout)
    try:
        while True:
            data, _ = s.recvfrom(2048)
            i = int.from_bytes(data[:4], "big")
            if data != b"warm":
                rtts.setdefault(i, time.monotonic() - sent[i])
    except (socket.timeout, BlockingIOError):
        pass


for i in range(int(sys.argv[2])):  # paced, taking in the echoes as they come back
    sent[i] = time.monotonic()
    s.sendto(i.to_bytes(4, "big") * 100, (sys.argv[1], 9000))
    take(0.002)
take(1.0)
print(json.dumps({"got": len(rtts), "min_rtt": min(rtts.values()) if rtts else None}))
"""


def test_lossy_link_drops_and_delays_as_set_and_leaves_nothing_behind():
    _lab_or_skip()
    from maslam_testbed.netlab import IP, LinkSpec, NetLab, leftovers

    before = set(leftovers())
    n, loss, delay = 400, 0.2, 0.01
    with NetLab(seed=3) as lab:
        lab.add_host("testbed")
        robot = lab.add_host("robot1", LinkSpec(delay, loss))
        lab.start_links()
        namespaces = [lab.switch] + [lab.namespace(h) for h in lab.hosts]
        echo = lab.popen("robot1", [sys.executable, "-c", ECHO], stdout=subprocess.PIPE)
        assert echo.stdout.readline().strip() == b"up"
        r = lab.run("testbed", [sys.executable, "-c", PROBE, robot, str(n)], capture_output=True)
        result = json.loads(r.stdout)
        # no route off the lab: the testbed's namespace knows its subnet and multicast only
        routes = lab.run("testbed", [IP, "route"], capture_output=True, text=True).stdout
        assert "default" not in routes
    # a probe and its echo each cross the lossy link once: both get through (1 - p)^2
    p = (1 - loss) ** 2
    sigma = math.sqrt(n * p * (1 - p))
    assert abs(result["got"] - n * p) < 4.5 * sigma, (result, lab.stats)
    assert result["min_rtt"] >= 2 * delay  # every frame waits the delay, each way
    assert lab.stats["dropped"] > 0 and lab.stats["largest"] <= 1500 + 14
    left = set(leftovers()) - before
    assert not left & set(namespaces), left


def test_a_lab_is_removed_when_its_process_is_terminated(tmp_path):
    _lab_or_skip()
    from maslam_testbed.netlab import leftovers

    code = (
        "import sys, time\n"
        "from maslam_testbed.netlab import NetLab, LinkSpec\n"
        "lab = NetLab()\n"
        "lab.add_host('a'); lab.add_host('b', LinkSpec(0.0, 0.1)); lab.start_links()\n"
        "print(' '.join([lab.switch] + [lab.namespace(h) for h in lab.hosts]), flush=True)\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    made = proc.stdout.readline().split()
    assert len(made) == 3 and set(made) <= set(leftovers())
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)
    assert not set(made) & set(leftovers())


# ------------------------------------------------------------------ a multi-host run
@pytest.mark.scenario
def test_multihost_run_over_lossy_links_equals_the_in_process_run(tmp_path):
    """relay (3 robots), 4 rounds, 20 ms and 20 % loss each way on every robot's link:
    the run completes clean (no robot lost, no missed turn, no exchange timed out) with
    the final estimates of the in-process run with the same parameters, and every
    robot's process then ends by itself."""
    _lab_or_skip()
    from maslam_testbed import multihost_bench as mb
    from maslam_testbed.netlab import LinkSpec

    world_path = WORLDS / "relay.yaml"
    world = load_world(world_path)
    rounds = 4
    env_top = os.environ.get("MASLAM_TOP")
    assert env_top is None or pathlib.Path(env_top).resolve() == TOP
    run = mb.multihost_run(world_path, 0, rounds, LinkSpec(0.02, 0.2), tmp_path / "mh")
    summary = run["summary"]
    assert run["status"] == 0 and summary is not None, run["output"]
    assert summary["mode"] == "dds" and summary["rounds"] == rounds
    assert_clean_run(summary)
    assert run["link"]["dropped"] > 0  # the links did lose frames
    reference = mb.reference_summary(world, 0, rounds, tmp_path / "local")
    assert_clean_run(reference)
    diffs = mb.estimate_differences(summary, reference)
    assert diffs and max(diffs.values()) <= 1e-9, diffs
    assert sum(r["exchanges"]["answered"] for r in summary["robots"]) > 0
    # every robot's host ended by itself after the run (exit_after_report), status 0
    assert run["robot_status"] == {rid: 0 for rid in world.robot_ids}, run["robot_status"]


def test_static_discovery_finds_every_host_without_multicast_between_them(tmp_path):
    """--discovery static: multicast stays inside each host (range LOCALHOST), the
    hosts find each other only through --peers; tiny, 3 rounds, clean links: the run
    completes clean with the in-process run's final estimates."""
    _lab_or_skip()
    from maslam_testbed import multihost_bench as mb
    from maslam_testbed.netlab import LinkSpec

    world_path = WORLDS / "tiny.yaml"
    world = load_world(world_path)
    run = mb.multihost_run(
        world_path, 0, 3, LinkSpec(0.0, 0.0), tmp_path / "mh", discovery="static"
    )
    summary = run["summary"]
    assert run["status"] == 0 and summary is not None, run["output"]
    assert_clean_run(summary)
    reference = mb.reference_summary(world, 0, 3, tmp_path / "local")
    diffs = mb.estimate_differences(summary, reference)
    assert diffs and max(diffs.values()) <= 1e-9, diffs
    assert run["robot_status"] == {rid: 0 for rid in world.robot_ids}, run["robot_status"]


# ------------------------------------------------------------------ concurrent exchanges
def test_a_robot_asks_its_neighbours_at_once(graph):
    """Two peers that answer only once both have been asked (each waits for the other's
    request before it replies): the node's concurrent exchange gets both answers; asked
    one after another, the first peer waits in vain."""
    import threading

    import rclpy
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.parameter import Parameter

    from maslam_msgs_py.srv import GetMap
    from maslam_robot.exchange import MapRequest
    from maslam_robot.ros.node import SlamRobotNode

    context, add, thread = graph
    robot = add(
        SlamRobotNode(
            context=context,
            namespace="/robot1",
            parameter_overrides=[
                Parameter("robot_id", value=1),
                Parameter("exchange_timeout", value=30.0),
            ],
        )
    )
    arrived = {2: threading.Event(), 3: threading.Event()}
    patience = {"s": 20.0}

    def serve(rid):
        def handle(request, response):
            arrived[rid].set()
            both = arrived[5 - rid].wait(patience["s"])
            response.answered, response.reason = False, "both asked" if both else "alone"
            return response

        node = add(rclpy.create_node("slam_robot", namespace=f"/robot{rid}", context=context))
        node.create_service(GetMap, "get_map", handle, callback_group=ReentrantCallbackGroup())

    serve(2)
    serve(3)
    thread.start()
    asked = [(2, MapRequest(1)), (3, MapRequest(1))]
    replies = robot.peers.request_all(asked)
    assert [r.reason for r in replies] == ["both asked", "both asked"]
    assert robot.peers.pending() == 0
    for e in arrived.values():
        e.clear()
    patience["s"] = 1.0
    one_by_one = [robot.peers.request(t, r) for t, r in asked]
    assert one_by_one[0].reason == "alone"


def test_concurrent_exchange_requests_are_made_before_any_reply_is_taken_in():
    """In-process, with concurrent_exchange every request of a turn says what the robot
    held before the exchange (the sequential default: after the replies before it), and
    the replies are taken in in the neighbours' order."""
    import copy

    from maslam_robot.core import RobotCore
    from maslam_robot.params import config_from_params
    from maslam_testbed.runner import TurnLoop, make_cores

    world = load_world(WORLDS / "courtyard_scripted.yaml")

    class Recording:
        def __init__(self, cores):
            self.cores, self.log = cores, []

        def request(self, target, request):
            self.log.append((target, copy.deepcopy(request)))
            return copy.deepcopy(self.cores[target].handle_request(copy.deepcopy(request)))

    seen_two = {True: 0, False: 0}
    for concurrent in (True, False):
        cores = make_cores(world, {"concurrent_exchange": concurrent})
        assert isinstance(cores[1], RobotCore)
        assert config_from_params({"concurrent_exchange": concurrent}).concurrent_exchange is (
            concurrent
        )
        loop = TurnLoop(world, 0)
        peers = Recording(cores)

        def turn(rid, round_, detections, neighbours, bumped):
            core = cores[rid]
            peers.log.clear()
            before = core.exchange.have()
            cmd = core.take_turn(round_, detections, neighbours, peers, previous_bumped=bumped)
            if len(peers.log) >= 2:
                seen_two[concurrent] += 1
                assert [t for t, _ in peers.log] == sorted(t for t, _ in peers.log)
                if concurrent:
                    assert all(r.have == before for _, r in peers.log)
            return cmd

        for r in range(30):
            loop.play_round(r, turn)
    assert seen_two[True] > 0 and seen_two[False] > 0  # robots with two neighbours at once


def test_handshakes_are_answered_without_the_core(graph):
    """A TakeTurn of round -1 and a GetMap of sighting round -2 (the start-up handshakes)
    are answered "ready" and change nothing in the core; round -3 is the core's to refuse."""
    import copy
    import pickle
    import threading

    import rclpy
    from rclpy.parameter import Parameter

    from maslam_msgs_py.srv import GetMap, TakeTurn
    from maslam_robot.ros.node import HANDSHAKE_ROUND, PING_ROUND, SlamRobotNode

    context, add, thread = graph
    robot = add(
        SlamRobotNode(
            context=context,
            namespace="/robot1",
            parameter_overrides=[Parameter("robot_id", value=1)],
        )
    )
    probe = add(rclpy.create_node("probe", context=context))
    thread.start()

    def call(cls, name, req):
        client = probe.create_client(cls, name)
        assert client.wait_for_service(timeout_sec=20.0)
        future = client.call_async(req)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        assert done.wait(20.0)
        return future.result()

    with robot.lock:
        before = (
            pickle.dumps(copy.deepcopy(robot.core.ekf.x)),
            copy.deepcopy(vars(robot.core.stats)),
        )
    turn = TakeTurn.Request()
    turn.round = HANDSHAKE_ROUND
    resp = call(TakeTurn, "/robot1/take_turn", turn)
    assert resp.ok and resp.message == "ready"
    ask = GetMap.Request()
    ask.requester_id, ask.sighting_round = 2, PING_ROUND
    reply = call(GetMap, "/robot1/get_map", ask)
    assert not reply.answered and reply.reason == "ready"
    with robot.lock:
        after = pickle.dumps(robot.core.ekf.x), vars(robot.core.stats)
        assert robot.core.round < 0
    assert after == before
    turn.round = -3
    resp = call(TakeTurn, "/robot1/take_turn", turn)
    assert not resp.ok and resp.message.startswith("rejected")
