"""testbed: the ROS 2 node that holds the true world and moderates the turns.

Names (the testbed node is ``/testbed``; robots live under ``/robot<id>``):

- clients ``/robot<id>/take_turn`` (maslam_msgs_py/srv/TakeTurn),
  ``/robot<id>/get_report`` (maslam_msgs_py/srv/GetReport) and, for a world file's
  gathering tasks, ``/robot<id>/post_task`` (maslam_msgs_py/srv/PostTask);
- topics out ``/robot<id>/detections`` (maslam_msgs_py/Detections),
  ``/robot<id>/neighbours`` (maslam_msgs_py/Neighbours): what it hands each robot in its
  turn, for ROS tools; after every round, transient local (a late subscriber gets the
  latest at once; built only while a subscription is matched, else sent when one
  matches, :meth:`TestbedNode.publish_truth`): ``/testbed/ground_truth``
  (visualization_msgs/MarkerArray, frame ``world``) and ``/testbed/coverage``
  (nav_msgs/OccupancyGrid, frame ``world``: the cells of the true coverage, all robots
  together, :mod:`maslam_testbed.true_coverage`);
  ``/tf`` with the true poses (``world -> true/robot<id>/base_link``) and, once at start,
  ``/tf_static`` with the true starts (``world -> true/robot<id>/map``), a tree of its
  own beside the robots' estimated one (:mod:`maslam_robot.frames`).
- parameters declared with descriptors (meaning, range, read-only); ``turn_timeout``
  may change during a run (the next call uses it), the others are read-only.

The turn loop itself is :class:`maslam_testbed.runner.TurnLoop`, the same code as the
in-process mode. The node calls services from its main loop, never from a callback, on
an executor of its own.

It signs every request with the run's key and checks every reply
(:mod:`maslam_robot.auth`): a reply of another run or without a valid mac is refused
(logged, counted in summary.json's ``health.refused_testbed``) and counts as none, a
missed turn or a lost robot.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import json
import math
import sys
import time
from typing import Optional

import numpy as np
import rclpy
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from maslam_msgs_py.msg import Detection as DetectionMsg
from maslam_msgs_py.msg import Detections, Neighbours
from maslam_msgs_py.srv import GetReport, PostTask, TakeTurn
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import SetParametersResult
from tf2_msgs.msg import TFMessage
from visualization_msgs.msg import Marker, MarkerArray

from maslam_robot import frames, grid
from maslam_robot.auth import KeyFileError, MessageGuard, read_key_file
from maslam_robot.models import MOVE, NONE, TURN
from maslam_robot.params import LIVE, READ_ONLY, ParameterSpec
from maslam_robot.ros import qos
from maslam_robot.ros.node import HANDSHAKE_ROUND
from maslam_robot.ros.conversions import map_from_msg
from maslam_robot.ros.executors import make_executor
from maslam_robot.ros.parameters import declare_all
from maslam_robot.ros.tools_msgs import occupancy_grid_msg, tf_message

from ..outputs import Progress, add_health, write_outputs
from ..runner import TurnLoop, build_summary
from ..world import WorldError, load_world

_AT_START = "read-only: read once, when the run starts"
TESTBED_PARAMETERS = {
    "world_file": ParameterSpec("", "path of the world YAML", rule=_AT_START),
    "seed": ParameterSpec(0, "seed of all testbed noise", 0, 2**63 - 1, READ_ONLY, _AT_START),
    "rounds": ParameterSpec(
        100,
        "rounds to run (a round is one turn of every robot)",
        0,
        2**63 - 1,
        READ_ONLY,
        _AT_START,
    ),
    "out_dir": ParameterSpec(
        "runs/latest", "where summary.json, map.png and coverage.png go", rule=_AT_START
    ),
    "turn_timeout": ParameterSpec(
        10.0,
        "s, a robot that has not answered its turn by then is skipped",
        0.0,
        math.inf,
        LIVE,
        "live: the next call uses the new value",
    ),
    "report_timeout": ParameterSpec(
        10.0,
        "s, a robot that has not answered GetReport (the largest message) by then is lost",
        0.0,
        math.inf,
        READ_ONLY,
        _AT_START,
    ),
    "startup_timeout": ParameterSpec(
        60.0,
        "s, wait this long for every robot to answer the start-up handshake",
        0.0,
        math.inf,
        rule=_AT_START,
    ),
    "handshake_timeout": ParameterSpec(
        2.0,
        "s, one attempt of the start-up handshake (a TakeTurn of round -1) waits this long "
        "before it is sent again",
        0.0,
        math.inf,
        rule=_AT_START,
    ),
    "progress": ParameterSpec(True, "draw a progress bar on stderr", rule=_AT_START),
    "await_subscriber": ParameterSpec(
        "",
        "node name (a recorder's); the first round waits, up to startup_timeout s, until it "
        "is subscribed to every topic the testbed publishes and each is matched",
        rule=_AT_START,
    ),
    "coverage_stop": ParameterSpec(
        1.0,
        "stop once the true free area is covered to this fraction (1: never)",
        0.0,
        1.0,
        READ_ONLY,
        _AT_START,
    ),
    "executor": ParameterSpec(
        "default",
        "default (rclpy's SingleThreadedExecutor) or events (rclpy's EventsExecutor, where "
        "rclpy has it: fewer milliseconds per call; the same run)",
        rule=_AT_START,
    ),
    "run_id": ParameterSpec(
        "", "the run: replies of other runs are refused", rule="read-only: it names the run"
    ),
    "key_file": ParameterSpec(
        "",
        "file holding the run's HMAC key (mode 0600); empty: nothing signed or checked but "
        "the run id",
        rule="read-only: the key was read at start",
    ),
}


class TestbedNode(Node):
    def __init__(self, **kwargs):
        super().__init__("testbed", **kwargs)
        p = declare_all(self, TESTBED_PARAMETERS)
        self.params = p
        self.world = load_world(p["world_file"])
        self.loop = TurnLoop(self.world, int(p["seed"]), coverage_stop=float(p["coverage_stop"]))
        self.turn_clients = {}
        self.applied = {}  # robot id -> its last answered command was carried out
        self.report_clients = {}
        self.post_clients = {}
        self.pub_detections = {}
        self.pub_neighbours = {}
        for spec in self.world.robots:
            ns = f"/robot{spec.id}"
            self.turn_clients[spec.id] = self.create_client(TakeTurn, f"{ns}/take_turn")
            self.report_clients[spec.id] = self.create_client(GetReport, f"{ns}/get_report")
            if self.world.tasks:
                self.post_clients[spec.id] = self.create_client(PostTask, f"{ns}/post_task")
            self.pub_detections[spec.id] = self.create_publisher(
                Detections, f"{ns}/detections", qos.ROBOT_TOPIC_QOS["detections"]
            )
            self.pub_neighbours[spec.id] = self.create_publisher(
                Neighbours, f"{ns}/neighbours", qos.ROBOT_TOPIC_QOS["neighbours"]
            )
        topic_qos = qos.GLOBAL_TOPIC_QOS
        self.truth_behind: set = set()  # latched truth outputs skipped for want of a reader

        def latched_truth(msg_type, name, topic):
            return self.create_publisher(
                msg_type,
                name,
                topic_qos[topic],
                event_callbacks=PublisherEventCallbacks(matched=self.on_truth_matched),
            )

        self.pub_truth = latched_truth(MarkerArray, "~/ground_truth", "/testbed/ground_truth")
        self.pub_coverage = latched_truth(OccupancyGrid, "~/coverage", "/testbed/coverage")
        self.pub_tf = self.create_publisher(TFMessage, "/tf", topic_qos["/tf"])
        self.pub_tf_static = self.create_publisher(
            TFMessage, "/tf_static", topic_qos["/tf_static"]
        )
        starts = {spec.id: spec.start for spec in self.world.robots}
        headings = None if self.world.compass else {r.id: r.heading for r in self.world.robots}
        self.pub_tf_static.publish(
            tf_message(
                frames.true_start_transforms(starts, headings), self.get_clock().now().to_msg()
            )
        )
        key_file = str(p["key_file"])
        self.guard = MessageGuard(str(p["run_id"]), read_key_file(key_file) if key_file else None)
        if not self.guard.authenticated:
            self.get_logger().warning("no key_file: messages are neither signed nor checked")
        # (not ``self.executor``: rclpy's Node property of that name keeps a weak reference)
        self._landmark_markers: Optional[list] = None  # landmark_markers()
        self.calls = make_executor(
            str(p["executor"]),
            lambda: SingleThreadedExecutor(context=self.context),
            self.context,
            self.get_logger().warning,
        )
        self.get_logger().info(f"spinning in rclpy's {type(self.calls).__name__}")
        self.calls.add_node(self)
        assert self.loop.gather is not None
        self.loop.gather.post_fn = self.post_task
        self.add_on_set_parameters_callback(self.on_set_parameters)

    def on_set_parameters(self, parameters) -> SetParametersResult:
        """``turn_timeout`` is read at every call: a change is used from the next one. The
        others are read-only (rclpy refuses them before this is called)."""
        for p in parameters:
            if TESTBED_PARAMETERS[p.name].change != LIVE:  # not reached: read-only
                return SetParametersResult(successful=False, reason=f"{p.name} is read-only")
        for p in parameters:
            self.params[p.name] = p.value
        self.get_logger().info(f"parameters changed: { {p.name: p.value for p in parameters} }")
        return SetParametersResult(successful=True)

    def pending_requests(self) -> int:
        """Requests still in rclpy's tables of our clients: neither answered nor withdrawn
        (``_call`` drops each answered one itself), so 0 unless one leaked. rclpy 7 has
        no public count."""
        clients = list(self.turn_clients.values()) + list(self.report_clients.values())
        return sum(len(c._pending_requests) for c in clients)

    def wait_for_robots(self) -> list:
        """The start-up handshake: a signed TakeTurn of round -1 to every robot whose
        service is visible, sent again every ``handshake_timeout`` s until each has
        answered it (a robot answers it without doing anything) or its answer was
        refused (logged, counted), or ``startup_timeout`` s have passed; the robots that
        never answered. A visible service is not enough:
        under loss its reply path may not be matched yet, and a first turn lost that way
        is a missed turn, after which the run is another run."""
        deadline = time.monotonic() + float(self.params["startup_timeout"])
        missing = list(self.turn_clients)
        while missing and time.monotonic() < deadline:
            for rid in list(missing):
                posts = self.post_clients.get(rid)  # world-file tasks are posted through it
                if not self.turn_clients[rid].service_is_ready() or (
                    posts is not None and not posts.service_is_ready()
                ):
                    continue
                req = TakeTurn.Request()
                req.round = HANDSHAKE_ROUND
                self.guard.sign_request("TakeTurn", req)
                left = max(0.0, deadline - time.monotonic())
                wait = min(float(self.params["handshake_timeout"]), left)
                resp = self._call(self.turn_clients[rid], req, wait)
                checked = self._checked_reply("TakeTurn", rid, req, resp)
                if checked is not None and checked.ok:
                    missing.remove(rid)
                    self.get_logger().info(f"robot {rid} answered the handshake")
                elif resp is not None and checked is None:
                    # answered, but refused (another run's, or a wrong key): asking again
                    # would only be refused again; its turns will be, each counted
                    missing.remove(rid)
                else:
                    why = "no answer" if resp is None else resp.message
                    self.get_logger().info(f"robot {rid} handshake: {why}; again")
            self.calls.spin_once(timeout_sec=0.1)
        return missing

    def testbed_publishers(self) -> list:
        """Every publisher of a per-round topic (``/tf_static`` is latched: not among them)."""
        return [
            *self.pub_detections.values(),
            *self.pub_neighbours.values(),
            self.pub_truth,
            self.pub_coverage,
            self.pub_tf,
        ]

    def wait_for_subscriber(self, node_name: str, timeout: float) -> list:
        """Wait until node ``node_name`` is subscribed to each of our per-round topics and
        every subscription the graph lists there is matched by our publisher (a message
        published before the match is lost to that subscriber: a recorder started before
        us missed round 0 of the testbed's topics in one run of ten); the topics still
        unmatched when ``timeout`` s have passed."""
        deadline = time.monotonic() + timeout
        waiting = self.testbed_publishers()
        while True:
            waiting = [pub for pub in waiting if not self._matched_by(pub, node_name)]
            if not waiting or time.monotonic() >= deadline:
                return [pub.topic_name for pub in waiting]
            self.calls.spin_once(timeout_sec=0.05)

    def _matched_by(self, publisher, node_name: str) -> bool:
        infos = self.get_subscriptions_info_by_topic(publisher.topic_name)
        return any(i.node_name == node_name for i in infos) and (
            publisher.get_subscription_count() >= len(infos)
        )

    def _call(self, client, request, timeout, meanwhile=None):
        """The reply to ``request`` within ``timeout`` s, else None (withdrawn).
        ``meanwhile`` (no arguments) runs once the request is sent, before the wait.

        rclpy drops an answered request from the client's table only in a done callback
        that it queues on the executor, and ``spin_until_future_complete`` returns before
        running it: the last answered request stayed in the table (``pending_requests``
        read 1 after every run) and one task per call piled up in the executor. So we
        spin ourselves and drop each request from the table as soon as it is settled."""
        future = client.call_async(request) if client.service_is_ready() else None
        deadline = time.monotonic() + timeout
        if meanwhile is not None:
            meanwhile()
        if future is None:
            return None
        while not future.done():
            left = deadline - time.monotonic()
            if left <= 0.0 or not rclpy.ok(context=self.context):
                break
            self.calls.spin_once(timeout_sec=left)
        client.remove_pending_request(future)  # answered or withdrawn: settled either way
        return future.result() if future.done() else None

    def _checked_reply(self, service, rid, request, response):
        """``response`` when it is robot ``rid``'s authentic reply to ``request``, else
        None (refused, logged and counted)."""
        if response is None:
            return None
        refusal = self.guard.check_reply(service, f"robot{rid}", response, request.mac)
        if refusal is not None:
            self.get_logger().warning(f"robot {rid}: {refusal}")
            return None
        return response

    def post_task(self, rid, task_id, x, y, robots_needed, radius, round_) -> str:
        """Post a world file's task to robot ``rid`` (way-point in its frame): "" when
        accepted, else its reason (or why it did not answer)."""
        req = PostTask.Request()
        req.task_id, req.robots_needed = int(task_id), int(robots_needed)
        req.waypoint_x, req.waypoint_y, req.radius = float(x), float(y), float(radius)
        self.guard.sign_request("PostTask", req)
        resp = self._call(self.post_clients[rid], req, float(self.params["turn_timeout"]))
        resp = self._checked_reply("PostTask", rid, req, resp)
        if resp is None:
            return f"robot {rid} did not answer post_task"
        return "" if resp.accepted else str(resp.reason)

    def turn_fn(self, rid, round_, detections, neighbours, bumped, meanwhile=None):
        """The TakeTurn call (``play_round(..., overlap=True)``): the detections and
        neighbours topics (for tools; the robot reads the request) and the loop's
        ``meanwhile`` go out while the robot computes, not before the call."""
        stamp = self.get_clock().now().to_msg()
        req = TakeTurn.Request()
        req.round = int(round_)
        req.previous_missed = not self.applied.get(rid, True)
        d = req.detections
        d.header.stamp = stamp
        d.header.frame_id = f"robot{rid}/base_link"
        d.robot_id, d.round = int(rid), int(round_)
        d.sigma = float(self.world.robot_by_id(rid).sensor.sigma)
        d.bumped = bool(bumped)
        for det in detections:
            m = DetectionMsg()
            m.kind, m.id, m.unique = int(det.kind), int(det.id), bool(det.unique)
            m.dx, m.dy = float(det.dx), float(det.dy)
            m.radius = float(det.radius)
            m.half_extent_x, m.half_extent_y = float(det.half_extent_x), float(det.half_extent_y)
            d.detections.append(m)
        nb = req.neighbours
        nb.header.stamp = stamp
        nb.robot_id, nb.round = int(rid), int(round_)
        nb.robot_ids = [int(r) for r in neighbours]
        self.guard.sign_request("TakeTurn", req)

        def while_robot_computes():
            self.pub_detections[rid].publish(d)
            self.pub_neighbours[rid].publish(nb)
            if meanwhile is not None:
                meanwhile()

        resp = self._call(
            self.turn_clients[rid], req, float(self.params["turn_timeout"]), while_robot_computes
        )
        resp = self._checked_reply("TakeTurn", rid, req, resp)
        # Not applied: it answered too late (it may have predicted a move it never made).
        # A turn it refused itself (ok false) predicted nothing.
        self.applied[rid] = resp is not None
        if resp is None or not resp.ok:
            if resp is not None:
                self.get_logger().warning(f"robot {rid} turn {round_}: {resp.message}")
            return None
        kind, amount = int(resp.command.kind), float(resp.command.amount)
        if (
            kind not in (NONE, MOVE, TURN)
            or not math.isfinite(amount)
            or (kind == MOVE and amount < 0)
        ):
            self.get_logger().warning(
                f"robot {rid} turn {round_}: rejected command kind {kind} amount {amount}"
            )
            self.applied[rid] = False
            return None  # as a missed turn: the truth never takes a bad command
        return kind, amount

    def landmark_markers(self) -> list:
        """The true landmarks' markers, built once (they never move): 574 markers cost
        about 90 ms to build, every round, against 1 ms to restamp."""
        if self._landmark_markers is None:
            self._landmark_markers = []
            for lm in self.world.landmarks:
                mk = Marker()
                mk.header.frame_id = "world"
                mk.ns, mk.id, mk.action = "landmarks", int(lm.id), Marker.ADD
                mk.pose.position.x, mk.pose.position.y = float(lm.point[0]), float(lm.point[1])
                mk.pose.orientation.w = 1.0
                mk.type = Marker.CYLINDER
                size = 2 * float(lm.radius) if lm.radius > 0 else 0.1
                mk.scale.x = mk.scale.y = size
                mk.scale.z = 0.3
                mk.color.r = mk.color.g = mk.color.b = 0.4
                mk.color.a = 1.0
                self._landmark_markers.append(mk)
        return self._landmark_markers

    def publish_truth(self, names=None):
        """The truth after a round: the markers (``truth``), ``/tf`` and the true coverage
        (``coverage``), each only while a subscription is matched: building the coverage
        grid and the markers of 574 landmarks took about 90 ms a round of a 20-robot
        world for nobody. A latched one skipped is *behind*, sent when a subscription
        matches (:meth:`on_truth_matched`: the truth of that moment, stamped then).
        ``names``: only those (the behind ones)."""
        stamp = self.get_clock().now().to_msg()
        due = {"truth", "tf", "coverage"} if names is None else set(names)
        if self.loop.coverage is None:
            due.discard("coverage")
        wanted = {
            n
            for n, pub in (
                ("truth", self.pub_truth),
                ("tf", self.pub_tf),
                ("coverage", self.pub_coverage),
            )
            if n in due and pub.get_subscription_count() > 0
        }
        self.truth_behind = (self.truth_behind - due) | (due - wanted - {"tf"})
        if "truth" in wanted:
            self.pub_truth.publish(self.truth_markers(stamp))
        if "tf" in wanted:
            poses = {spec.id: self.loop.sim.pose(spec.id) for spec in self.world.robots}
            self.pub_tf.publish(tf_message(frames.true_pose_transforms(poses), stamp))
        if "coverage" in wanted:
            self.pub_coverage.publish(self.coverage_msg(stamp))

    def on_truth_matched(self, info) -> None:
        """A subscription matched a latched truth output: send those skipped at once."""
        if info.current_count_change > 0 and self.truth_behind:
            self.publish_truth(sorted(self.truth_behind))

    def truth_markers(self, stamp) -> MarkerArray:
        """The true landmarks (built once, restamped) and the robots' true poses."""
        out = MarkerArray()
        for mk in self.landmark_markers():
            mk.header.stamp = stamp
            out.markers.append(mk)
        for spec in self.world.robots:
            x, y, phi = self.loop.sim.pose(spec.id)
            mk = Marker()
            mk.header.stamp, mk.header.frame_id = stamp, "world"
            mk.ns, mk.id, mk.type, mk.action = "robots", int(spec.id), Marker.ARROW, Marker.ADD
            mk.pose.position.x, mk.pose.position.y = float(x), float(y)
            mk.pose.orientation.z, mk.pose.orientation.w = math.sin(phi / 2), math.cos(phi / 2)
            mk.scale.x, mk.scale.y, mk.scale.z = 0.5, 0.1, 0.1
            mk.color.r, mk.color.a = 1.0, 1.0
            out.markers.append(mk)
        return out

    def coverage_msg(self, stamp) -> OccupancyGrid:
        """The true coverage of all robots on the cells the testbed measures it on, with
        the true obstacles, in the world frame."""
        tc = self.loop.coverage
        spec = grid.grid_of_bounds(self.world.bounds, tc.resolution)
        seen = np.logical_or.reduce([tc.seen[r] for r in sorted(tc.seen)])
        cells = grid.rasterise_cells(spec, tc.points, seen, self.world.obstacles)
        return occupancy_grid_msg(spec, cells, stamp, frames.WORLD)

    def collect(self) -> dict:
        results = {}
        for rid, client in self.report_clients.items():
            request = GetReport.Request()
            request.previous_missed = not self.applied.get(rid, True)
            request.previous_bumped = bool(self.loop.bumped.get(rid, False))
            self.guard.sign_request("GetReport", request)
            resp = self._call(client, request, float(self.params["report_timeout"]))
            resp = self._checked_reply("GetReport", rid, request, resp)
            if resp is None:
                continue
            try:
                result = {
                    "own": map_from_msg(resp.own),
                    "fused": map_from_msg(resp.fused),
                    "stats": json.loads(resp.stats_json),
                }
                for M in (result["own"], result["fused"]):
                    if not (np.all(np.isfinite(M.x)) and np.all(np.isfinite(M.P))):
                        raise ValueError(f"map of robot {M.robot_id} has non-finite values")
                if not isinstance(result["stats"], dict):
                    raise ValueError("stats_json is not an object")
            except ValueError as exc:  # a bad report counts as none: lost
                self.get_logger().error(f"robot {rid}: rejected report: {exc}")
                continue
            results[rid] = result
        return results

    def run(self) -> int:
        missing = self.wait_for_robots()
        if missing:
            self.get_logger().error(f"robots {missing} never came up; running without them")
        subscriber = str(self.params["await_subscriber"])
        if subscriber:
            unmatched = self.wait_for_subscriber(subscriber, float(self.params["startup_timeout"]))
            if unmatched:
                self.get_logger().error(
                    f"{subscriber} is not matched on {unmatched}; it may miss their first messages"
                )
        rounds = int(self.params["rounds"])
        progress = Progress(rounds, enabled=bool(self.params["progress"]))
        t0 = time.monotonic()
        for r in range(rounds):
            self.loop.play_round(r, self.turn_fn, overlap=True)
            self.publish_truth()
            progress(r + 1, rounds)
            if self.loop.done():
                break
        progress.close()
        wall = time.monotonic() - t0
        results = self.collect()
        summary = build_summary(
            self.world, int(self.params["seed"]), rounds, "dds", wall, self.loop, results
        )
        summary["run_id"] = self.guard.run_id
        summary["domain"] = int(self.context.get_domain_id())
        summary["pending_requests"] = {  # neither answered nor withdrawn: 0 unless one leaked
            "testbed": self.pending_requests(),
            "robots": {
                str(rid): res["stats"].get("pending_requests") for rid, res in results.items()
            },
        }
        add_health(
            summary,
            self.guard.refused_counts(),
            {rid: res["stats"].get("refused") for rid, res in results.items()},
        )
        write_outputs(self.params["out_dir"], summary, self.world, self.loop, results)
        return 0


def main(args=None):
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = TestbedNode()
        code = node.run()
    except (WorldError, KeyFileError) as exc:
        print(f"testbed: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 130
    finally:
        if node is not None:
            node.calls.shutdown(timeout_sec=0.0)
            node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(code)


if __name__ == "__main__":
    main()
