"""Runs that cannot cross (issue 13), with real processes over real DDS.

- Two ``./maslam run`` of the same world and seed started together each take a ROS
  domain of their own and give the summary.json of one run alone, but for ``wall_s``
  and what is per run by design (``run_id``, ``domain``).
- Forced onto one domain (``--domain``), they hear each other but take nothing from
  each other: every message of the other run is refused (no robot's core sees one;
  their own run's messages may arrive out of step and be rejected by the core), and
  neither summary nor exit status looks like a normal run's.
- A process without the key, talking to a run's robots before its first turn, changes
  nothing: the summary equals the lone run's but for the counts of its refused requests.
- A robot started with the wrong key can neither take a turn nor feed or answer anyone:
  it is lost, every exchange with it is refused, and the exit status says so.
"""

import json
import os
import subprocess

import pytest
import rclpy
import yaml
from rclpy.executors import SingleThreadedExecutor

from conftest import TOP, WORLDS, assert_clean_run

from maslam_msgs_py.srv import GetMap, GetReport, TakeTurn

from maslam_robot import auth
from maslam_robot.auth import MessageGuard
from maslam_testbed.outputs import EXIT_NOT_CLEAN, EXIT_OK, EXIT_ROBOT_LOST, exit_status
from maslam_testbed.ros.launcher import domain_has_participants, reserved_domain, start_dds
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario

ROUNDS = 20
SEED = 1
PER_RUN = ("wall_s", "run_id", "domain")
NO_REFUSALS = {"foreign_run": 0, "unauthenticated": 0, "replayed": 0}


def maslam_run(out, *extra):
    cmd = [str(TOP / "maslam"), "run", "--world", str(WORLDS / "tiny.yaml"), "--seed", str(SEED)]
    cmd += ["--rounds", str(ROUNDS), "--no-record", "--out", str(out), *extra]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    return subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )


def finish(proc):
    stdout, _ = proc.communicate(timeout=300)  # only against a hang
    return proc.returncode, stdout


def summary_of(out):
    return json.loads((out / "summary.json").read_text())


def same_run(summary, drop_refusals=False):
    """What two runs of the same world and seed must share."""
    out = {k: v for k, v in summary.items() if k not in PER_RUN}
    if drop_refusals:
        out.pop("health")
        out["robots"] = [{k: v for k, v in r.items() if k != "refused"} for r in out["robots"]]
    return out


@pytest.fixture(scope="module")
def alone(tmp_path_factory):
    """The summary.json of one run alone, through ./maslam."""
    out = tmp_path_factory.mktemp("alone")
    code, text = finish(maslam_run(out))
    assert code == EXIT_OK, text
    summary = summary_of(out)
    assert_clean_run(summary)
    return summary


def test_two_runs_at_once_give_the_summary_of_one_alone(alone, tmp_path):
    procs = [maslam_run(tmp_path / name) for name in ("a", "b")]
    results = [finish(p) for p in procs]
    for code, text in results:
        assert code == EXIT_OK, text
    a, b = summary_of(tmp_path / "a"), summary_of(tmp_path / "b")
    assert a["domain"] != b["domain"] and a["run_id"] != b["run_id"]
    for s in (a, b):
        assert s["mode"] == "dds" and s["health"]["status"] == "clean"
        assert_clean_run(s)
        assert same_run(s) == same_run(alone)
    print(f"\ndomains {alone['domain']} alone, {a['domain']} and {b['domain']} together")
    # the key is in a file of the owner's, never among the parameters
    params = tmp_path / "a" / "params"
    assert oct((params / "run.key").stat().st_mode & 0o777) == "0o600"
    for f in params.iterdir():
        assert f.stat().st_mode & 0o077 == 0, f
    key_hex = (params / "run.key").read_text().strip()
    robots = yaml.safe_load((params / "robots.yaml").read_text())
    assert key_hex not in (params / "robots.yaml").read_text()
    assert robots["/robot1/slam_robot"]["ros__parameters"]["run_id"] == a["run_id"]


def test_two_runs_forced_onto_one_domain_take_nothing_from_each_other(tmp_path, ros_domain):
    procs = [maslam_run(tmp_path / n, "--domain", str(ros_domain)) for n in ("a", "b")]
    results = [finish(p) for p in procs]
    disturbed = 0
    for name, (code, text) in zip("ab", results):
        s = summary_of(tmp_path / name)
        assert s["domain"] == ros_domain
        h = s["health"]
        print(f"\nrun {name}: exit {code}, {h}")
        # each run's turns reach both runs' robots, and the other run's robot often
        # answers first: its refusal is refused in turn, the turn counts as failed. Not
        # always both ways: under load one run's robots can lose every race (seen once,
        # a fresh clone's .ci/run: run a failed all 40 turns, run b none), so the other
        # run is clean, and then it has refused nothing foreign at its testbed.
        assert h["refused"]["unauthenticated"] == 0
        if h["status"] == "clean":
            assert code == EXIT_OK and h["refused_testbed"]["foreign_run"] == 0, text
        else:
            disturbed += 1
            assert code in (EXIT_ROBOT_LOST, EXIT_NOT_CLEAN), text
            assert h["refused"]["foreign_run"] + h["refused_testbed"]["foreign_run"] > 0
            assert "NOT A CLEAN RUN" in text
        for r in s["robots"]:
            # no robot's core saw the other run's turns (a turn the core refuses is named
            # "turn <round>: ..."); its own run's maps may arrive out of step (the other
            # run's refusal answered first, its testbed moved on) and be rejected
            turns = [why for why in r.get("rejected_reasons", []) if why.startswith("turn ")]
            assert turns == [], r
            assert len(r.get("rejected_reasons", [])) == r.get("rejected", 0), r
    assert disturbed >= 1  # the two runs met: at least one saw the other's messages


def run_id_of(out):
    params = yaml.safe_load((out / "params" / "testbed.yaml").read_text())
    return params["/testbed"]["ros__parameters"]["run_id"]


class Intruder:
    """A process of its own domain's graph without the run's key: it asks each robot to
    take a turn (with a wrong key, and as another run), for a map and for its report."""

    def __init__(self, domain, run_id):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("intruder", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.wrong = MessageGuard(run_id, auth.new_key())  # claims the run, has no key
        self.foreign = MessageGuard("another-run", auth.new_key())
        self.sent = {}

    def call(self, cls, name, request, guard, service):
        guard.sign_request(service, request)
        client = self.node.create_client(cls, name)
        assert client.wait_for_service(timeout_sec=60.0), name
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=30.0)
        assert future.done(), name
        return future.result()

    def attack(self, robot_ids):
        for rid in robot_ids:
            turn = TakeTurn.Request()
            turn.round = 0
            turn.neighbours.robot_ids = [r for r in robot_ids if r != rid]
            for guard, reason in ((self.wrong, "unauthenticated"), (self.foreign, "foreign_run")):
                reply = self.call(TakeTurn, f"/robot{rid}/take_turn", turn, guard, "TakeTurn")
                assert not reply.ok and f"refused ({reason})" in reply.message
            ask = GetMap.Request()
            ask.requester_id = [r for r in robot_ids if r != rid][0]
            ask.hard, ask.sighting_round, ask.coverage_since = True, 0, -1
            reply = self.call(GetMap, f"/robot{rid}/get_map", ask, self.wrong, "GetMap")
            assert not reply.answered and "refused (unauthenticated)" in reply.reason
            reply = self.call(
                GetReport, f"/robot{rid}/get_report", GetReport.Request(), self.wrong, "GetReport"
            )
            assert "refused (unauthenticated)" in reply.stats_json
            self.sent[rid] = {"foreign_run": 1, "unauthenticated": 3, "replayed": 0}

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def run_to_end(world, out, **kwargs):
    run = start_dds(world, SEED, ROUNDS, out, {}, **kwargs)
    try:
        code = run.testbed.wait(timeout=300)  # only against a hang
    finally:
        run.stop()
    assert code == 0, (out / "logs" / "testbed.log").read_text()[-2000:]
    return summary_of(out)


def test_a_process_without_the_key_changes_nothing(alone, tmp_path, ros_domain):
    world = load_world(WORLDS / "tiny.yaml")
    intruders = []

    def intrude():  # the robots are up, the testbed not yet: every request lands first
        intruder = Intruder(ros_domain, run_id_of(tmp_path / "attacked"))
        intruders.append(intruder)
        intruder.attack(world.robot_ids)

    try:
        attacked = run_to_end(world, tmp_path / "attacked", before_testbed=intrude)
    finally:
        for i in intruders:
            i.close()
    sent = intruders[0].sent
    for r in attacked["robots"]:
        assert r["refused"] == sent[r["id"]], r
        assert not r["lost"] and r["turn_failures"] == 0 and r["rejected"] == 0
    assert attacked["health"]["refused_testbed"] == NO_REFUSALS
    assert attacked["health"]["status"] == "not clean"
    assert exit_status(attacked) == EXIT_NOT_CLEAN and exit_status(alone) == EXIT_OK
    # had the turn of round 0 been taken, the testbed's own round 0 would have been
    # refused as "not after the last round" (a failed turn, a rejected input); had the
    # map request, it would have been counted (refused_out_of_range: no neighbours yet)
    assert same_run(attacked, drop_refusals=True) == same_run(alone, drop_refusals=True)


def test_a_robot_with_the_wrong_key_is_lost_and_nobody_takes_its_word(tmp_path, ros_domain):
    world = load_world(WORLDS / "tiny.yaml")
    wrong_key = tmp_path / "wrong.key"
    auth.write_key_file(wrong_key, auth.new_key())
    s = run_to_end(world, tmp_path / "run", per_robot={2: {"key_file": str(wrong_key)}})
    robots = {r["id"]: r for r in s["robots"]}
    h = s["health"]
    print(f"\n{h}")
    assert h["status"] == "robots lost" and h["lost_robots"] == [2]
    assert exit_status(s) == EXIT_ROBOT_LOST
    # robot 2 refused every turn; its refusals, signed with its key, were refused too
    assert robots[2]["turn_failures"] == ROUNDS and "pose_error" not in robots[2]
    # every turn, the start-up handshake and the report
    assert h["refused_testbed"] == {**NO_REFUSALS, "unauthenticated": ROUNDS + 2}
    # robot 1 asked robot 2 for maps; every reply was refused, nothing received
    r1 = robots[1]
    asked = r1["exchanges"]["hard"] + r1["exchanges"]["conditional"]
    assert asked > 0 and r1["exchanges"]["answered"] == 0 and r1["landmarks_received"] == 0
    # every reply that came back was refused (one that timed out on a loaded machine
    # never came back to be refused)
    replied = asked - r1["exchanges"]["timeouts"]
    # and robot 2, robot 1's start peer, answered its start-up handshake once, refused
    # once: a refused answer is not asked again (it would only be refused again)
    assert world.start_neighbours(1) == [2]
    pinged = 1
    assert replied > 0 and r1["refused"] == {**NO_REFUSALS, "unauthenticated": replied + pinged}
    assert not r1["lost"] and r1["turn_failures"] == 0 and r1["rejected"] == 0
    assert r1["origins"] == []  # robot 2's origin never learned: nothing of it was taken


def test_a_run_takes_a_domain_nobody_uses(ros_domain):
    with reserved_domain() as first, reserved_domain() as second:
        assert len({ros_domain, first.id, second.id}) == 3  # a test's and two runs'
        assert first.how == second.how == "reserved"
    with reserved_domain() as probe:
        unreserved = probe.id
    # a graph on a domain nobody reserved (as a hand-started one would be) is seen
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=unreserved)
    node = rclpy.create_node("squatter", context=context)
    try:
        assert domain_has_participants(unreserved)
        with reserved_domain() as d:
            assert d.id not in (unreserved, ros_domain)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    with reserved_domain(ros_domain) as chosen:
        assert chosen.id == ros_domain and chosen.how == "chosen"
        assert "reserved by another run or test" in chosen.warning
