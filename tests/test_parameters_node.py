"""Honest parameters, through the parameter services from another context (its own DDS
participant, as `ros2 param` would be): every parameter of slam_robot and the testbed is
described with its meaning (the README's text), range and read-only flag; a change to a
live parameter takes effect in the node's core (read back from the core, not from the
parameter), every other change is refused with a reason and changes nothing."""

import dataclasses
import math
import threading
import time

import pytest
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter

from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import (
    DescribeParameters,
    GetParameters,
    SetParameters,
    SetParametersAtomically,
)
from maslam_msgs_py.srv import TakeTurn

from conftest import TOP, WORLDS

from maslam_robot.params import LIVE, READ_ONLY, ROBOT_PARAMETERS
from maslam_robot.ros.node import SlamRobotNode

WAIT = 20.0
ROBOT = "/robot1/slam_robot"

# A valid value other than the default for every parameter (a new parameter must be added
# here, so that it is tested too).
NEW_VALUES = {
    "robot_id": 7,
    "heading": 1.0,
    "motion_forward": 0.1,
    "motion_turn": 0.05,
    "sensor_sigma": 0.08,
    "sensor_range": 4.0,
    "robot_radius": 0.3,
    "command_kinds": ["move"],
    "command_amounts": [1.0],
    "repeat": True,
    "route": [1.0, 2.0, 3.0, 4.0],
    "route_step": 2.0,
    "safe_scripts": True,
    "fusion": "naive",
    "sighting_interval": 3,
    "resend_interval": 4,
    "gate_probability": 0.99,
    "exchange_timeout": 1.5,
    "arena": [-5.0, -5.0, 5.0, 5.0],
    "arena_turn": 0.3,
    "explore_step": 0.5,
    "drop_reply_probability": 0.25,
    "drop_seed": 9,
    "turn_delay": 0.01,
    "outputs_interval": 5,
    "safety_sigmas": 2.0,
    "concurrent_exchange": True,
    "sharing": "lean",
    "peers": "2,3",
    "executor": "events",
    "handshake_timeout": 0.5,
    "exit_after_report": 30.0,
    "landmark_ids": "hidden",
    "size_sigma": 0.1,
    "clutter_rate": 2.0,
    "detection_probability": 0.8,
    "tie_anchors": 3,
    "bias_test": True,
    "compass": False,
    "sensor_model": "range_bearing",
    "sensor_sigma_bearing": 0.02,
    "first_estimates": True,
    "move_prediction": "mode",
    "tentative_update": "own",
    "start_misses": 2,
    "relay_interval": 30,
    "relay_hops": 2,
    "relay_memory": 40,
    "gather_strategy": "managed",
    "gather_release": True,
    "meet_for_frames": True,
    "meet_patience": 10,
    "team": [1, 2, 3],
    "run_id": "another run",
    "key_file": "/nonexistent/run.key",
}
# Where each parameter that may change takes effect, read from the node's core and
# adapter (what the robot acts on), never from its parameter table.
APPLIED = {
    "sensor_sigma": lambda n: n.core.config.sensor_sigma,
    "fusion": lambda n: n.core.config.fusion,
    "sighting_interval": lambda n: n.core.config.sighting_interval,
    "resend_interval": lambda n: n.core.config.resend_interval,
    "relay_interval": lambda n: n.core.config.relay_interval,
    "relay_hops": lambda n: n.core.config.relay_hops,
    "relay_memory": lambda n: n.core.config.relay_memory,
    "drop_reply_probability": lambda n: n.core.config.drop_reply_probability,
    "exchange_timeout": lambda n: n.peers.timeout,
    "turn_delay": lambda n: n.turn_delay,
    "outputs_interval": lambda n: n.outputs_interval,
}


class Client:
    """Parameter service clients of one node, in a context of their own."""

    def __init__(self, domain, node_name):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("param_client", context=self.context)
        self.executor = MultiThreadedExecutor(num_threads=2, context=self.context)
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()
        self.clients = {
            srv: self.node.create_client(cls, f"{node_name}/{srv}")
            for srv, cls in (
                ("set_parameters", SetParameters),
                ("set_parameters_atomically", SetParametersAtomically),
                ("get_parameters", GetParameters),
                ("describe_parameters", DescribeParameters),
            )
        }

    def call(self, srv, request):
        client = self.clients[srv]
        assert client.wait_for_service(timeout_sec=WAIT)
        future = client.call_async(request)
        deadline = time.monotonic() + WAIT
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert future.done(), srv
        return future.result()

    def set(self, name, value):
        req = SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
        (result,) = self.call("set_parameters", req).results
        return result

    def set_atomically(self, values: dict):
        req = SetParametersAtomically.Request(
            parameters=[Parameter(k, value=v).to_parameter_msg() for k, v in values.items()]
        )
        return self.call("set_parameters_atomically", req).result

    def get(self, name):
        (value,) = self.call("get_parameters", GetParameters.Request(names=[name])).values
        return _value(value)

    def describe(self, names):
        return self.call(
            "describe_parameters", DescribeParameters.Request(names=names)
        ).descriptors

    def close(self):
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _value(v):
    """The Python value of an rcl_interfaces/ParameterValue."""
    return {
        ParameterType.PARAMETER_BOOL: lambda: v.bool_value,
        ParameterType.PARAMETER_INTEGER: lambda: v.integer_value,
        ParameterType.PARAMETER_DOUBLE: lambda: v.double_value,
        ParameterType.PARAMETER_STRING: lambda: v.string_value,
        ParameterType.PARAMETER_STRING_ARRAY: lambda: list(v.string_array_value),
        ParameterType.PARAMETER_DOUBLE_ARRAY: lambda: list(v.double_array_value),
        ParameterType.PARAMETER_INTEGER_ARRAY: lambda: list(v.integer_array_value),
    }[v.type]()


@pytest.fixture
def robot_and_client(ros_domain):
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    robot = SlamRobotNode(context=context, namespace="/robot1")
    executor.add_node(robot)
    threading.Thread(target=executor.spin, daemon=True).start()
    client = Client(ros_domain, ROBOT)
    try:
        yield robot, client
    finally:
        client.close()
        executor.shutdown()
        robot.destroy_node()
        rclpy.shutdown(context=context)


def readme_parameters(section_start):
    """``{parameter: meaning}`` of the README table that follows ``section_start``."""
    text = (TOP / "README.md").read_text()
    body = text.split(section_start, 1)[1].split("\n\n", 2)[1]
    rows = {}
    for line in body.strip().splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        rows[cells[0]] = cells[-1].replace("`", "")  # code formatting is not text
    return rows


def check_descriptors(client, table):
    names = list(table)
    for name, d in zip(names, client.describe(names)):
        spec = table[name]
        assert d.name == name
        assert d.description == spec.meaning and d.description, name
        assert d.additional_constraints == spec.rule and d.additional_constraints, name
        assert d.read_only == (spec.change == READ_ONLY), name
        if spec.low is None:
            assert not d.floating_point_range and not d.integer_range, name
        elif isinstance(spec.default, int):
            (r,) = d.integer_range
            assert (r.from_value, r.to_value) == (spec.low, spec.high), name
        else:
            (r,) = d.floating_point_range
            assert (r.from_value, r.to_value, r.step) == (spec.low, spec.high, 0.0), name


def test_every_robot_parameter_is_described_as_the_readme_says(robot_and_client):
    _, client = robot_and_client
    check_descriptors(client, ROBOT_PARAMETERS)
    assert readme_parameters("slam_robot (defaults in") == {
        name: spec.meaning for name, spec in ROBOT_PARAMETERS.items()
    }
    (fusion,) = client.describe(["fusion"])
    assert "first turn" in fusion.additional_constraints
    (p,) = client.describe(["drop_reply_probability"])
    assert (p.floating_point_range[0].from_value, p.floating_point_range[0].to_value) == (0, 1)
    (p,) = client.describe(["exchange_timeout"])
    assert p.floating_point_range[0].to_value == math.inf


def test_a_change_takes_effect_in_the_core_or_is_refused_with_a_reason(robot_and_client):
    robot, client = robot_and_client
    assert set(NEW_VALUES) == set(ROBOT_PARAMETERS)
    assert set(APPLIED) == {n for n, s in ROBOT_PARAMETERS.items() if s.change != READ_ONLY}
    for name, value in NEW_VALUES.items():
        before_config, before_value = dataclasses.replace(robot.core.config), client.get(name)
        result = client.set(name, value)
        if ROBOT_PARAMETERS[name].change == READ_ONLY:
            assert not result.successful and "read-only" in result.reason, name
            assert robot.core.config == before_config, name  # nothing changed
            assert client.get(name) == before_value, name
        else:
            assert result.successful, (name, result.reason)
            assert APPLIED[name](robot) == value, name
            assert client.get(name) == value, name
    assert robot.core.config.fusion == "naive"  # before any turn: taken
    assert robot.core.id == 1 and robot.core.config.robot_id == 1

    # after a turn the fusion policy is fixed: refused, and the core keeps naive
    turn = robot.create_client(TakeTurn, "/robot1/take_turn")
    assert turn.wait_for_service(timeout_sec=WAIT)
    future = turn.call_async(TakeTurn.Request(round=0))
    deadline = time.monotonic() + WAIT
    while not future.done() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert future.result().ok
    result = client.set("fusion", "exact")
    assert not result.successful and "first turn" in result.reason
    assert robot.core.config.fusion == "naive" and client.get("fusion") == "naive"
    # live ones still change after the first turn
    assert client.set("sighting_interval", 5).successful
    assert robot.core.config.sighting_interval == 5

    # refused: out of range, a value the core refuses, a wrong type; nothing changes
    for name, value, why in (
        ("drop_reply_probability", 1.5, "out of range"),
        ("sighting_interval", -1, "out of range"),
        ("sensor_sigma", 0.0, "sensor_sigma must be > 0"),
        ("fusion", 3, "Wrong parameter type"),
        ("exchange_timeout", -0.5, "out of range"),
    ):
        before = dataclasses.replace(robot.core.config), robot.peers.timeout
        result = client.set(name, value)
        assert not result.successful and why in result.reason, (name, result.reason)
        assert (robot.core.config, robot.peers.timeout) == before, name
    assert client.get("sensor_sigma") == 0.08

    # all or nothing: one read-only parameter refuses the whole change
    result = client.set_atomically({"sighting_interval": 8, "robot_id": 3})
    assert not result.successful and "read-only" in result.reason
    assert robot.core.config.sighting_interval == 5 and client.get("sighting_interval") == 5
    result = client.set_atomically({"sighting_interval": 8, "drop_reply_probability": 0.5})
    assert result.successful
    assert robot.core.config.sighting_interval == 8
    assert robot.core.config.drop_reply_probability == 0.5


def test_the_testbeds_parameters(ros_domain, tmp_path):
    from maslam_testbed.ros.node import TESTBED_PARAMETERS, TestbedNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    testbed = TestbedNode(
        context=context,
        parameter_overrides=[
            Parameter("world_file", value=str(WORLDS / "tiny.yaml")),
            Parameter("out_dir", value=str(tmp_path)),
        ],
    )
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            testbed.calls.spin_once(timeout_sec=0.05)

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    client = Client(ros_domain, "/testbed")
    try:
        check_descriptors(client, TESTBED_PARAMETERS)
        assert readme_parameters("testbed (defaults in") == {
            name: spec.meaning for name, spec in TESTBED_PARAMETERS.items()
        }
        assert [n for n, s in TESTBED_PARAMETERS.items() if s.change == LIVE] == ["turn_timeout"]
        assert client.set("turn_timeout", 3.0).successful
        assert testbed.params["turn_timeout"] == 3.0  # what every call reads
        for name, value in (("rounds", 5), ("seed", 4), ("coverage_stop", 0.5)):
            result = client.set(name, value)
            assert not result.successful and "read-only" in result.reason, name
        assert testbed.params["rounds"] == 100 and testbed.params["seed"] == 0
        assert not client.set("turn_timeout", -1.0).successful
        assert testbed.params["turn_timeout"] == 3.0
    finally:
        stop.set()
        thread.join(timeout=5)
        client.close()
        testbed.calls.shutdown(timeout_sec=0.0)
        testbed.destroy_node()
        rclpy.shutdown(context=context)
