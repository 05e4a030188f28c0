"""Latched outputs: a subscriber that joins between turns, in another context (its own
DDS participant, as another process would be), gets the latest map, state, covariance,
markers, pose and coverage grid of a robot, and the latest ground truth, true coverage
and true starts of the testbed, at once; one that asks for volatile delivery gets
nothing until the next turn. The messages are checked against the node's own core, the
transforms against maslam_robot.frames, and every publisher's QoS against the table
(maslam_robot.ros.qos) and the README's graph table."""

import threading
import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import MultiThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from shapely.geometry import Point

from geometry_msgs.msg import PoseWithCovarianceStamped
from maslam_msgs_py.msg import Detection, MapState
from maslam_msgs_py.srv import TakeTurn
from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import Float64MultiArray
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import MarkerArray

from conftest import TOP, WORLDS, stop_executor

from maslam_robot import frames, grid
from maslam_robot.ros import qos
from maslam_robot.ros.conversions import map_from_msg
from maslam_robot.ros.node import SlamRobotNode

ROBOT_OUTPUTS = {
    "state": MapState,
    "fused_state": MapState,
    "covariance": Float64MultiArray,
    "pose": PoseWithCovarianceStamped,
    "map_markers": MarkerArray,
    "coverage": OccupancyGrid,
}
LATE = QoSProfile(
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
VOLATILE = QoSProfile(
    depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE
)
WAIT = 20.0  # s, bound on waits (never asserted on)


class Context:
    """One rclpy context with one node spun by a thread: a separate DDS participant."""

    def __init__(self, domain, name):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.executor = MultiThreadedExecutor(num_threads=3, context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.nodes = [self.node]
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def close(self):
        """Destroy every node (its DDS endpoints) before the context: a node left alive
        keeps its latched messages in the domain for the next test that gets it."""
        # (forgets its nodes, destroys none; its spin returns once woken; then the
        # callbacks still running are waited for)
        stop_executor(self.executor, self.thread, timeout=WAIT)
        for n in self.nodes:
            n.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def contexts(ros_domain):
    made = []

    def make(name):
        c = Context(ros_domain, name)
        made.append(c)
        return c

    yield make
    for c in reversed(made):
        c.close()


def wait_until(predicate, timeout=WAIT):
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.05)
    return predicate()


def take_turn(node, client, round_):
    req = TakeTurn.Request()
    req.round = round_
    for lid, (dx, dy) in {3: (1.0, 2.0), 7: (-2.0, 0.5)}.items():
        d = Detection()
        d.kind, d.id, d.dx, d.dy, d.radius = Detection.KIND_LANDMARK, lid, dx, dy, 0.3
        req.detections.detections.append(d)
    assert client.wait_for_service(timeout_sec=WAIT)
    future = client.call_async(req)
    assert wait_until(future.done)
    assert future.result().ok


def subscribe(node, topics, qos_profile):
    got = {name: [] for name in topics}
    for name, (topic, msg_type) in topics.items():
        node.create_subscription(msg_type, topic, got[name].append, qos_profile)
    return got


def readme_qos():
    """topic -> the QoS column of the README's graph table."""
    text = (TOP / "README.md").read_text()
    body = text.split("<!-- graph-table-begin -->")[1].split("<!-- graph-table-end -->")[0]
    out = {}
    for line in body.strip().splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if cells[0] == "topic":
            out[cells[1]] = cells[4]
    return out


def assert_published_as_documented(node, topic, owner):
    """Every publisher of ``topic`` offers the table's QoS as another participant sees it
    (reliability, durability: DDS does not tell a remote reader the history depth, so
    the depth is read from the ``owner`` node's own publishers); the README says the same."""
    expected = qos.topic_qos(topic)
    infos = node.get_publishers_info_by_topic(topic)
    assert infos, topic
    for info in infos:
        assert info.qos_profile.reliability == expected.reliability, topic
        assert info.qos_profile.durability == expected.durability, topic
    own = [p for p in owner.publishers if p.topic_name == topic]
    assert own and all(p.qos_profile.depth == expected.depth for p in own), topic
    readme_name = topic.replace("/robot2/", "/robot1/")
    assert readme_qos()[readme_name] == qos.describe(expected), topic


def scripted_robot2(run, *extra):
    """Robot 2 in ``run``'s context, scripted (move 0.5, turn 0.3, repeated), with the
    ``extra`` parameters."""
    return run.add(
        SlamRobotNode(
            context=run.context,
            namespace="/robot2",
            parameter_overrides=[
                Parameter("robot_id", value=2),
                Parameter("command_kinds", value=["move", "turn"]),
                Parameter("command_amounts", value=[0.5, 0.3]),
                Parameter("repeat", value=True),
                *extra,
            ],
        )
    )


def test_a_late_subscriber_gets_a_robots_latest_outputs_at_once(contexts):
    run = contexts("run")
    robot = scripted_robot2(run)
    run.thread.start()
    turn = run.node.create_client(TakeTurn, "/robot2/take_turn")
    take_turn(robot, turn, 0)
    take_turn(robot, turn, 1)

    late = contexts("late")  # joins between turns 1 and 2
    topics = {name: (f"/robot2/{name}", t) for name, t in ROBOT_OUTPUTS.items()}
    latched = subscribe(late.node, topics, LATE)
    volatile = subscribe(late.node, {"state": topics["state"]}, VOLATILE)
    tf = subscribe(late.node, {"tf": ("/tf", TFMessage)}, qos.TF)
    late.thread.start()
    assert wait_until(lambda: all(latched.values())), {k: len(v) for k, v in latched.items()}
    assert wait_until(lambda: late.node.count_publishers("/tf") >= 1)
    for name in ROBOT_OUTPUTS:
        assert_published_as_documented(late.node, f"/robot2/{name}", robot)
    time.sleep(1.0)  # nothing else is published between turns
    assert {k: len(v) for k, v in latched.items()} == {k: 1 for k in ROBOT_OUTPUTS}
    assert volatile["state"] == [] and tf["tf"] == []  # only the latched ones came

    # the latest, not any: what the core holds after turn 1
    with robot.lock:
        own, fused, seen = (
            robot.core.own_map(),
            robot.core.fused_map(),
            robot.core.coverage.union(),
        )
    state, fused_state = map_from_msg(latched["state"][0]), map_from_msg(latched["fused_state"][0])
    assert state.version == fused_state.version == 1
    np.testing.assert_array_equal(state.x, own.x)
    np.testing.assert_array_equal(state.P, own.P)
    np.testing.assert_array_equal(fused_state.x, fused.x)
    np.testing.assert_array_equal(np.asarray(latched["covariance"][0].data), own.P.reshape(-1))
    pose = latched["pose"][0]
    assert (pose.pose.pose.position.x, pose.pose.pose.position.y) == (fused.x[0], fused.x[1])
    stamps = {
        (m.header.stamp.sec, m.header.stamp.nanosec)
        for name in ("state", "fused_state", "pose", "coverage")
        for m in latched[name]
    }
    assert len(stamps) == 1  # all of one turn
    markers = latched["map_markers"][0].markers
    assert {mk.header.frame_id for mk in markers[1:]} == {frames.map_frame(2)}
    grid_msg = latched["coverage"][0]
    assert grid_msg.header.frame_id == frames.map_frame(2)
    spec, cells = grid.belief_grid(fused, seen, grid_msg.info.resolution)
    assert (grid_msg.info.width, grid_msg.info.height) == (spec.width, spec.height)
    assert grid_msg.info.origin.position.x == pytest.approx(spec.origin_x)
    np.testing.assert_array_equal(np.asarray(grid_msg.data, dtype=np.int8), cells.reshape(-1))
    assert (cells == grid.OBSTACLE).any()  # the two landmarks it saw

    # the next turn reaches everyone, the latched subscriber gets exactly it
    take_turn(robot, turn, 2)
    assert wait_until(lambda: volatile["state"] and tf["tf"] and len(latched["state"]) == 2)
    assert map_from_msg(latched["state"][1]).version == 2
    with robot.lock:
        expected = frames.robot_transforms(robot.core.fused_map())
    got = [
        (t.header.frame_id, t.child_frame_id, t.transform.translation.x)
        for t in tf["tf"][0].transforms
    ]
    assert got == [(t.parent, t.child, t.x) for t in expected]
    assert got[0][:2] == ("robot2/map", "robot2/base_link")
    assert_published_as_documented(late.node, "/tf", robot)


def test_nothing_is_drawn_from_the_fused_map_for_nobody(contexts, monkeypatch):
    """With nobody subscribed a turn publishes only the own state and covariance: the
    node asks for no fused map (no fusion, no full covariance, no grid for nobody). A
    subscriber that matches later gets the skipped outputs of the last turn at once
    (its stamp); once subscribed, every turn's. Lean sharing: the coverage grid is the
    grid coverage's own 0.25 m cells."""
    run = contexts("run")
    robot = scripted_robot2(run, Parameter("sharing", value="lean"))
    asked = []  # the round of every fused map asked for
    original = robot.core.fused_map
    monkeypatch.setattr(
        robot.core, "fused_map", lambda: asked.append(robot.core.round) or original()
    )
    # a scripted robot adds no views of its own: one seen area, for a grid to draw
    robot.core.coverage.add_view(2, Point(0.3, -0.2).buffer(2.0))
    run.thread.start()
    turn = run.node.create_client(TakeTurn, "/robot2/take_turn")
    take_turn(robot, turn, 0)
    take_turn(robot, turn, 1)
    assert asked == []  # a single robot's core fuses nothing itself

    late = contexts("late")
    topics = {n: (f"/robot2/{n}", ROBOT_OUTPUTS[n]) for n in ("state", "fused_state", "coverage")}
    latched = subscribe(late.node, topics, LATE)
    late.thread.start()
    assert wait_until(lambda: all(latched.values())), {k: len(v) for k, v in latched.items()}
    time.sleep(1.0)
    assert {k: len(v) for k, v in latched.items()} == {k: 1 for k in topics}
    assert set(asked) == {1} and len(asked) <= 2  # per matched publisher at most
    stamps = {(m.header.stamp.sec, m.header.stamp.nanosec) for v in latched.values() for m in v}
    assert len(stamps) == 1  # all of turn 1
    with robot.lock:
        fused, cells = original(), robot.core.coverage.seen_cells()
    assert map_from_msg(latched["fused_state"][0]).version == 1
    grid_msg = latched["coverage"][0]
    assert grid_msg.info.resolution == 0.25
    spec, expected = grid.belief_grid_of_cells(fused, cells, 0.25)
    assert (grid_msg.info.width, grid_msg.info.height) == (spec.width, spec.height)
    assert grid_msg.info.origin.position.x == spec.origin_x
    np.testing.assert_array_equal(np.asarray(grid_msg.data, dtype=np.int8), expected.reshape(-1))
    assert (expected == grid.FREE).any()

    take_turn(robot, turn, 2)  # subscribed now: built and sent every turn
    assert wait_until(lambda: all(len(v) == 2 for v in latched.values()))
    assert asked[-1] == 2
    assert map_from_msg(latched["fused_state"][1]).version == 2


def test_outputs_interval_throttles_the_heavy_outputs(contexts):
    """outputs_interval 3: fused_state, map_markers and coverage on rounds 0 and 3 of
    0-4, the own state, pose and /tf every turn; a subscriber joining at round 4 gets the
    latest published, round 3's."""
    run = contexts("run")
    robot = scripted_robot2(run, Parameter("outputs_interval", value=3))
    watch = contexts("watch")
    topics = {name: (f"/robot2/{name}", t) for name, t in ROBOT_OUTPUTS.items()}
    got = subscribe(watch.node, topics, LATE)
    tf = subscribe(watch.node, {"tf": ("/tf", TFMessage)}, qos.TF)
    watch.thread.start()
    run.thread.start()
    turn = run.node.create_client(TakeTurn, "/robot2/take_turn")
    assert wait_until(lambda: robot.pub_fused.get_subscription_count() == 1)
    assert wait_until(lambda: robot.pub_tf.get_subscription_count() >= 1)
    for r in range(5):
        take_turn(robot, turn, r)
        assert wait_until(lambda: len(got["state"]) == r + 1 and len(tf["tf"]) == r + 1)
    time.sleep(1.0)
    versions = {n: [map_from_msg(m).version for m in got[n]] for n in ("state", "fused_state")}
    assert versions == {"state": [0, 1, 2, 3, 4], "fused_state": [0, 3]}
    counts = {n: len(v) for n, v in got.items()}
    assert counts == {
        "state": 5, "covariance": 5, "pose": 5, "fused_state": 2, "map_markers": 2, "coverage": 2
    }  # fmt: skip
    late = contexts("late")
    latest = subscribe(late.node, {"fused_state": topics["fused_state"]}, LATE)
    late.thread.start()
    assert wait_until(lambda: latest["fused_state"])
    time.sleep(0.5)
    assert [map_from_msg(m).version for m in latest["fused_state"]] == [3]
    assert len(got["fused_state"]) == 2  # nothing sent again


def test_a_late_subscriber_gets_the_testbeds_truth_at_once(contexts, tmp_path):
    from maslam_testbed.ros.node import TestbedNode

    run = contexts("run")
    testbed = TestbedNode(
        context=run.context,
        parameter_overrides=[
            Parameter("world_file", value=str(WORLDS / "tiny.yaml")),
            Parameter("out_dir", value=str(tmp_path)),
        ],
    )
    try:
        # what robot 1's sensor truly sees from its start, then the truth is published as
        # after a round; the testbed's own executor (run.executor) serves the discovery
        testbed.loop.coverage.add_view(1, testbed.loop.sim.true_visibility(1))
        testbed.publish_truth()  # (DDS delivers and discovers without an executor)
        # nobody subscribed: nothing built, the latched two behind (sent on a match)
        assert testbed.truth_behind == {"truth", "coverage"}

        late = contexts("late")
        topics = {
            "truth": ("/testbed/ground_truth", MarkerArray),
            "coverage": ("/testbed/coverage", OccupancyGrid),
        }
        latched = subscribe(late.node, topics, LATE)
        static = subscribe(late.node, {"tf_static": ("/tf_static", TFMessage)}, qos.TF_STATIC)
        late.thread.start()

        def spun_and_delivered():
            # the testbed's run loop spins its executor in every call it makes: the
            # match event runs there and sends what is behind
            testbed.calls.spin_once(timeout_sec=0.05)
            return all(latched.values()) and static["tf_static"]

        assert wait_until(spun_and_delivered)
        assert not testbed.truth_behind
        for topic in ("/testbed/ground_truth", "/testbed/coverage", "/tf_static", "/tf"):
            assert_published_as_documented(late.node, topic, testbed)
        for topic in ("/robot1/detections", "/robot1/neighbours"):
            assert_published_as_documented(late.node, topic, testbed)

        world = testbed.world
        truth = latched["truth"][0]
        robots = {mk.id: mk for mk in truth.markers if mk.ns == "robots"}
        for spec in world.robots:
            x, y, _ = testbed.loop.sim.pose(spec.id)
            assert (robots[spec.id].pose.position.x, robots[spec.id].pose.position.y) == (x, y)
        starts = {
            t.child_frame_id: (
                t.header.frame_id,
                t.transform.translation.x,
                t.transform.translation.y,
            )
            for t in static["tf_static"][0].transforms
        }
        assert starts == {
            f"true/robot{s.id}/map": ("world", float(s.start[0]), float(s.start[1]))
            for s in world.robots
        }
        cov = latched["coverage"][0]
        assert cov.header.frame_id == "world"
        assert cov.info.resolution == pytest.approx(testbed.loop.coverage.resolution)
        assert (cov.info.origin.position.x, cov.info.origin.position.y) == world.bounds[:2]
        cells = np.asarray(cov.data, dtype=np.int8)
        assert len(cells) == cov.info.width * cov.info.height
        # every truly seen cell is free unless an obstacle meets its square
        free = np.count_nonzero(cells == grid.FREE)
        seen = np.count_nonzero(testbed.loop.coverage.seen[1])
        assert 0 < free <= seen and free >= 0.95 * seen
        assert np.count_nonzero(cells == grid.OBSTACLE) > 0

        # the next round's truth: the landmarks' markers (built once, restamped) carry
        # its stamp, as the robots' do, and still the world's landmarks
        time.sleep(0.01)
        testbed.publish_truth()
        assert wait_until(lambda: len(latched["truth"]) == 2)
        again = latched["truth"][1]
        stamps = {(mk.header.stamp.sec, mk.header.stamp.nanosec) for mk in again.markers}
        first = truth.markers[0].header.stamp
        assert len(stamps) == 1 and stamps != {(first.sec, first.nanosec)}
        marks = {mk.id: mk for mk in again.markers if mk.ns == "landmarks"}
        assert sorted(marks) == sorted(int(lm.id) for lm in world.landmarks)
        for lm in world.landmarks:
            mk = marks[int(lm.id)]
            assert (mk.pose.position.x, mk.pose.position.y) == tuple(map(float, lm.point))
            assert mk.scale.x == (2 * float(lm.radius) if lm.radius > 0 else 0.1)
    finally:
        testbed.calls.shutdown(timeout_sec=0.0)
        testbed.destroy_node()


def test_the_recorder_writes_a_message_delivered_twice_once(ros_domain, tmp_path):
    """A transient-local publisher that matches the recorder again hands it its last
    message again: same source stamp, same sequence number. Written once; a message of
    another publisher with the same stamp but its own sequence number is kept."""
    from rclpy.serialization import serialize_message

    from maslam_testbed.recording import summarize_mcap
    from maslam_testbed.ros.recorder import RecorderNode

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    try:
        recorder = RecorderNode(
            context=context,
            parameter_overrides=[
                Parameter("output", value=str(tmp_path / "run.mcap")),
                Parameter("expected_robots", value=[1]),
            ],
        )
        cid, _ = recorder.channels["/robot1/state"]
        data = serialize_message(MapState(robot_id=1))
        for info in (
            {"source_timestamp": 10, "publication_sequence_number": 1},
            {"source_timestamp": 20, "publication_sequence_number": 2},
            {"source_timestamp": 20, "publication_sequence_number": 2},  # again
            {"source_timestamp": 20, "publication_sequence_number": 7},
        ):
            recorder.on_message(cid, data, dict(info, reception_sequence_number=None))
        recorder.finish()
        recorder.destroy_node()
        assert recorder.duplicates == 1
        assert summarize_mcap(tmp_path / "run.mcap")["/robot1/state"]["count"] == 3
    finally:
        rclpy.shutdown(context=context)
