"""slam_robot: the ROS 2 adapter around :class:`maslam_robot.core.RobotCore`.

One process per robot, namespace ``/robot<id>``, all names relative:

- service ``take_turn`` (maslam_msgs_py/srv/TakeTurn): the testbed's "your turn".
- service ``get_map`` (maslam_msgs_py/srv/GetMap): other robots' hard/conditional requests.
- service ``get_report`` (maslam_msgs_py/srv/GetReport): end-of-run report.
- service ``post_task`` (maslam_msgs_py/srv/PostTask): a gathering task, way-point in
  this robot's frame; accepted, or refused with the reason
  (:meth:`maslam_robot.gather_robot.GatherAgent.post`).
- clients ``/robot<j>/get_map`` for the robots in radio range.
- topics out after each turn, transient local (:mod:`.qos`: a subscriber that joins
  between turns gets the latest at once; those drawn from the fused map only when
  subscribed, some every ``outputs_interval`` rounds: ``publish_outputs``):
  ``map_markers`` (visualization_msgs/MarkerArray, frame ``robot<id>/map``),
  ``covariance`` (std_msgs/Float64MultiArray, labelled rows/cols), ``pose``
  (geometry_msgs/PoseWithCovarianceStamped), ``state`` and ``fused_state``
  (maslam_msgs_py/MapState: own-sensor EKF and fused map), ``coverage``
  (nav_msgs/OccupancyGrid of what it believes it has seen, :mod:`maslam_robot.grid`);
  and ``/tf`` (tf2_msgs/TFMessage: its pose, its estimates of the frames of the robots it
  has located, its own frame's parent; :mod:`maslam_robot.frames`).
- parameters (:mod:`maslam_robot.params`) declared with descriptors (meaning, range,
  read-only); a change to a live one is applied to the core or refused with the reason.

Every request and reply of the three services carries the run id and an HMAC
(:mod:`maslam_robot.auth`, key from the ``key_file`` parameter): the node checks them
before anything else and refuses (logs ``refused (<reason>): ...``, counts in the report's
``refused``, changes nothing) any message of another run, without a valid mac, or
replayed; it signs every request and reply it sends.

The node only translates messages and calls the core; all math is in pure modules.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # before numpy: same bits in every process

import json
import math
import signal
import sys
import threading
import time
from contextlib import ExitStack
from typing import Optional

import numpy as np
import rclpy
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import qos_profile_services_default
from rclpy.utilities import timeout_sec_to_nsec

from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import OccupancyGrid
from rcl_interfaces.msg import SetParametersResult
from tf2_msgs.msg import TFMessage
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from visualization_msgs.msg import Marker, MarkerArray
from maslam_msgs_py.msg import MapState
from maslam_msgs_py.srv import GetMap, GetReport, PostTask, TakeTurn

from .. import entries, frames, grid
from ..auth import KeyFileError, MessageGuard, read_key_file
from ..core import RobotCore
from ..coverage_grid import GridCoverage
from ..exchange import MapReply, MapRequest
from ..params import ROBOT_PARAMETERS, config_from_params, config_with
from ..validate import InputError
from . import qos
from .parameters import declare_all
from .tools_msgs import occupancy_grid_msg, tf_message
from .executors import make_executor
from .conversions import (
    map_to_msg,
    reply_from_msg,
    reply_to_msg,
    request_from_msg,
    request_to_msg,
    to_float64_array,
)

CHI2_2DOF_95 = 5.991464547107979
# The start-up handshake (README "Robots on separate hosts"): a TakeTurn of round
# HANDSHAKE_ROUND from the testbed, a GetMap of sighting round PING_ROUND from a peer; the
# node answers both without its core (any other value goes to the core, which refuses it).
HANDSHAKE_ROUND = -1
PING_ROUND = -2
COVERAGE_RESOLUTION = 0.2  # m: the courtyard's 40 x 30 m in 200 x 150 cells, 30 kB
# Outputs drawn from the fused map (forming it, and under lean sharing its full
# covariance, and the coverage grid): built only for a subscriber (README "The graph").
FUSED_OUTPUTS = frozenset({"fused_state", "pose", "map_markers", "coverage"})
# published every outputs_interval rounds (the rest every turn)
THROTTLED_OUTPUTS = frozenset({"fused_state", "map_markers", "coverage"})


def parse_peers(text: str, own_id: int) -> list:
    """``"2,3"`` -> ``[2, 3]`` (the robot's own id left out); ValueError for anything
    but ids."""
    ids = []
    for part in text.replace(";", ",").split(","):
        part = part.strip()
        if not part:
            continue
        if not part.isdigit() or int(part) < 1:
            raise ValueError(f"peers: expected robot ids separated by commas, got {text!r}")
        if int(part) != own_id:
            ids.append(int(part))
    return sorted(set(ids))


def wait_for_replies(calls, deadline: float, context) -> None:
    """Take the replies of ``calls`` ``[(client, future), ...]`` (futures of
    ``call_async``) in this thread until each future is done or ``deadline``
    (monotonic s) has passed; the clients' other replies (to other robots' requests, or
    late ones) are taken and dropped. For clients no executor waits on
    (:class:`PeerClients`): the wait set is rclpy's own, as ``rclpy.wait_for_message``
    builds it."""
    clients = list({id(c): c for c, _ in calls}.values())
    futures = [f for _, f in calls]
    while not all(f.done() for f in futures) and context.ok():
        left = deadline - time.monotonic()
        if left <= 0.0:
            return
        with ExitStack() as stack:
            for c in clients:
                stack.enter_context(c.handle)
            stack.enter_context(context.handle)
            wait_set = _rclpy.WaitSet(0, 0, 0, len(clients), 0, 0, context.handle)
            wait_set.clear_entities()
            for c in clients:
                wait_set.add_client(c.handle)
            wait_set.wait(timeout_sec_to_nsec(left))
            ready = wait_set.get_ready_entities("client")
        for c in clients:
            if c.handle.pointer in ready:
                take_replies(c)


def take_replies(client) -> None:
    """The replies ``client`` holds: each answering one of its pending requests settles
    that request's future (here: its done callbacks run in this thread), others are
    dropped. A take that meets another client's reply drops it and returns nothing, as
    one of an empty reader does: so take as often as the reader can hold replies (the
    services' history depth) and one more, rather than wait again for each."""
    for _ in range(qos_profile_services_default.depth + 1):
        with client.handle:
            header, response = client.handle.take_response(client.srv_type.Response)
        if header is None:
            continue
        try:
            future = client.get_pending_request(header.request_id.sequence_number)
        except KeyError:  # withdrawn (late)
            continue
        if not future.done():
            future.set_result(response)


class PeerClients(ReentrantCallbackGroup):
    """The callback group of the robots' ``get_map`` clients: never waited on by the
    node's executor; :meth:`RosPeers.request_all` waits for their replies itself.

    Every client of a service receives every reply of that service (rmw_fastrtps drops
    the replies to other clients only when they are taken), and each robot holds a
    client of every peer's ``get_map``: in the executor's wait set, each reply woke the
    executor of every other robot (19 of them with 20 robots), which took and dropped
    it. Out of it, a client's foreign replies wait in its reader (at most the services'
    history depth, 10) and are dropped by its next take. And the asker's own reply no
    longer crosses four threads (the executor's thread wakes, a worker takes it, the
    done callback is queued as a task, the executor's thread wakes again, a worker runs
    it, the turn's thread wakes): the turn's thread waits on its clients and takes it."""

    def can_execute(self, entity) -> bool:
        return False


class MessagingTimes:
    """Where a robot's turns go over DDS, summed over the run and logged when the node
    ends (README, "Over DDS with the horizon"): the turn (wall time and this thread's
    CPU time of :meth:`RobotCore.take_turn`, the exchange's requests included), the
    waits for the neighbours' replies inside it, and the requests this robot answered
    (their handling's CPU time, message conversion included). Times in s."""

    def __init__(self):
        self.lock = threading.Lock()  # (turns and answers run in different threads)
        self.turns = self.waits = self.answers = 0
        self.turn_wall = self.turn_cpu = self.wait_wall = self.answer_cpu = 0.0

    def add_turn(self, wall: float, cpu: float) -> None:
        with self.lock:
            self.turns += 1
            self.turn_wall += wall
            self.turn_cpu += cpu

    def add_wait(self, wall: float) -> None:
        with self.lock:
            self.waits += 1
            self.wait_wall += wall

    def add_answer(self, cpu: float) -> None:
        with self.lock:
            self.answers += 1
            self.answer_cpu += cpu

    def line(self) -> str:
        """One log line, per turn: its mean wall and CPU time, the waits for replies,
        and the requests answered."""
        with self.lock:
            n = max(self.turns, 1)
            per = 1e3 / n
            return (
                f"messaging: {self.turns} turns, {per * self.turn_wall:.1f} ms a turn "
                f"({per * self.turn_cpu:.1f} ms CPU), of it {per * self.wait_wall:.1f} ms "
                f"waiting for replies ({self.waits / n:.2f} waits a turn); answered "
                f"{self.answers} requests, {1e3 * self.answer_cpu / max(self.answers, 1):.2f} "
                "ms CPU each"
            )


class RosPeers:
    """Reach other robots' ``get_map`` services; a silent peer costs at most ``timeout``.

    Implements :class:`maslam_robot.exchange.Peers`: signs each request, checks each
    reply (a refused reply counts as one not answered)."""

    def __init__(self, node: "SlamRobotNode", timeout: float):
        self.node = node
        self.timeout = timeout
        self.clients: dict = {}
        self.lock = threading.Lock()

    def _client(self, robot_id: int):
        if robot_id not in self.clients:
            self.clients[robot_id] = self.node.create_client(
                GetMap, f"/robot{robot_id}/get_map", callback_group=self.node.client_group
            )
        return self.clients[robot_id]

    def pending(self) -> int:
        """Requests still in rclpy's tables of this robot's clients: neither answered nor
        withdrawn, so 0 unless one leaked."""
        return sum(len(c._pending_requests) for c in list(self.clients.values()))

    def request(self, target: int, request: MapRequest) -> MapReply | None:
        return self.request_all([(target, request)])[0]

    def ping_all(self, targets, timeout: float) -> list:
        """The start-up handshake with ``targets``: a signed GetMap of sighting round
        :data:`PING_ROUND` to each at once, which a robot answers without its core; the
        targets that did not answer within ``timeout``. An answer proves the reply path
        matched too: a service that is only visible may still drop its first replies.
        An answer refused (another run's, or signed with another key: logged, counted)
        proves it as well, and asking again would only be refused again, as the
        testbed's handshake has it: such a peer is not silent (before, a start peer with
        a wrong key was asked again every attempt until ``startup_timeout``, thousands
        of refusals)."""
        saved, self.timeout = self.timeout, timeout
        try:
            asked = [
                (t, MapRequest(self.node.robot_id, sighting_round=PING_ROUND)) for t in targets
            ]
            replies = self.request_all(asked)
        finally:
            self.timeout = saved
        return [t for t, r in zip(targets, replies) if r is None]

    def request_all(self, asked) -> list:
        """The replies to ``asked`` ``[(target, request), ...]``, in that order, None for
        each not answered within ``timeout``: every request is sent before any reply is
        waited for, so an exchange with k neighbours costs one round trip, not k."""
        with self.lock:  # one waiter takes from the clients (else it could miss a reply)
            deadline = time.monotonic() + self.timeout
            sent = []
            for target, request in asked:
                client = self._client(target)
                if not client.service_is_ready() and not client.wait_for_service(
                    timeout_sec=max(0.0, deadline - time.monotonic())
                ):
                    sent.append(None)
                    continue
                msg = request_to_msg(request, GetMap)
                self.node.guard.sign_request("GetMap", msg)
                sent.append((target, client, msg, client.call_async(msg)))
            calls = [call for call in sent if call is not None]
            waited = time.perf_counter()
            wait_for_replies([(c, f) for _, c, _, f in calls], deadline, self.node.context)
            self.node.messaging.add_wait(time.perf_counter() - waited)
            replies = []
            for call in sent:
                if call is None:
                    replies.append(None)
                    continue
                target, client, msg, future = call
                client.remove_pending_request(future)  # withdrawn when late
                answered = future.done()
                replies.append(self._reply(target, msg, future.result()) if answered else None)
            return replies

    def _reply(self, target: int, msg, response) -> MapReply:
        refusal = self.node.guard.check_reply("GetMap", f"robot{target}", response, msg.mac)
        if refusal is not None:
            self.node.log_refusal(refusal)
            return MapReply(False, str(refusal))
        try:
            return reply_from_msg(response)
        except ValueError as exc:
            self.node.core.reject(f"malformed reply from robot {target}: {exc}")
            return MapReply(False, str(exc))


class SlamRobotNode(Node):
    def __init__(self, **kwargs):
        super().__init__("slam_robot", **kwargs)
        params = declare_all(self, ROBOT_PARAMETERS)
        self.core = RobotCore(config_from_params(params))
        self.messaging = MessagingTimes()
        self.core.on_reject = lambda reason: self.get_logger().warning(f"rejected: {reason}")
        self.robot_id = self.core.id
        self.frame_id = f"robot{self.robot_id}/map"
        key_file = str(params["key_file"])
        self.guard = MessageGuard(
            str(params["run_id"]), read_key_file(key_file) if key_file else None
        )
        if not self.guard.authenticated:
            self.get_logger().warning(
                "no key_file: messages are neither signed nor checked (start robots from "
                "the parameter files ./maslam writes)"
            )
        self.lock = threading.Lock()
        self.turn_group = MutuallyExclusiveCallbackGroup()
        self.serve_group = MutuallyExclusiveCallbackGroup()
        self.client_group = PeerClients()
        self.peers = RosPeers(self, float(params["exchange_timeout"]))
        self.turn_delay = float(params["turn_delay"])
        self.outputs_interval = int(params["outputs_interval"])
        self.peer_ids = parse_peers(str(params["peers"]), self.robot_id)
        self.handshake_timeout = float(params["handshake_timeout"])
        self.exit_after_report = float(params["exit_after_report"])
        self.executor_kind = str(params["executor"])  # main() spins the node in it
        self.reported_at: Optional[float] = None  # monotonic s of the last report answered
        for rid in self.peer_ids:  # discovered while the run starts, not at first contact
            self.peers._client(rid)

        topic_qos = qos.ROBOT_TOPIC_QOS
        # Held while outputs are published; a fused output skipped for want of a
        # subscriber is "behind" until the next turn's, or until a subscriber matches.
        self.outputs_lock = threading.Lock()
        self.behind: set = set()
        self.output_stamp = None  # the stamp of the last turn's outputs

        def fused_output(msg_type, name):
            events = PublisherEventCallbacks(matched=lambda info: self.on_matched(info))
            return self.create_publisher(msg_type, name, topic_qos[name], event_callbacks=events)

        self.pub_markers = fused_output(MarkerArray, "map_markers")
        self.pub_cov = self.create_publisher(
            Float64MultiArray, "covariance", topic_qos["covariance"]
        )
        self.pub_pose = fused_output(PoseWithCovarianceStamped, "pose")
        self.pub_state = self.create_publisher(MapState, "state", topic_qos["state"])
        self.pub_fused = fused_output(MapState, "fused_state")
        self.pub_coverage = fused_output(OccupancyGrid, "coverage")
        self.pub_tf = self.create_publisher(TFMessage, "/tf", qos.GLOBAL_TOPIC_QOS["/tf"])
        self.fused_publishers = {
            "fused_state": self.pub_fused,
            "pose": self.pub_pose,
            "map_markers": self.pub_markers,
            "coverage": self.pub_coverage,
        }
        self.create_service(
            TakeTurn, "take_turn", self.on_take_turn, callback_group=self.turn_group
        )
        self.create_service(GetMap, "get_map", self.on_get_map, callback_group=self.serve_group)
        self.create_service(
            GetReport, "get_report", self.on_get_report, callback_group=self.serve_group
        )
        self.create_service(
            PostTask, "post_task", self.on_post_task, callback_group=self.serve_group
        )
        # after declaring: rclpy calls it for every later change, never for the declared values
        self.add_on_set_parameters_callback(self.on_set_parameters)
        self.get_logger().info(f"robot {self.robot_id} ready, fusion={self.core.config.fusion}")

    # -------------------------------------------------------------- parameters
    def on_set_parameters(self, parameters) -> SetParametersResult:
        """Apply a change of live parameters to the core and this node, all or none;
        refuse it with the reason otherwise. rclpy has already refused read-only ones,
        values out of range and wrong types (the descriptors)."""
        changes = {p.name: p.value for p in parameters}
        with self.lock:  # never in the middle of a turn
            try:
                config = config_with(self.core.config, changes, turn_taken=self.core.round >= 0)
            except ValueError as exc:
                self.get_logger().warning(f"parameter change refused: {exc}")
                return SetParametersResult(successful=False, reason=str(exc))
            self.core.config = config
            if "exchange_timeout" in changes:
                self.peers.timeout = float(changes["exchange_timeout"])
            if "turn_delay" in changes:
                self.turn_delay = float(changes["turn_delay"])
            if "outputs_interval" in changes:
                self.outputs_interval = int(changes["outputs_interval"])
        self.get_logger().info(f"parameters changed: {changes}")
        return SetParametersResult(successful=True)

    # -------------------------------------------------------------- services
    def log_refusal(self, refusal) -> None:
        self.get_logger().warning(str(refusal))

    def _guarded(self, service, sender, request, response, handle, refuse):
        """Check ``request`` (:mod:`maslam_robot.auth`) before any side effect: a refusal
        is logged and answered by ``refuse(response, reason)``, nothing changes; anything
        else goes to ``handle``. The reply is signed either way."""
        refusal = self.guard.check_request(service, sender, request)
        if refusal is None:
            response = handle(request, response)
        else:
            self.log_refusal(refusal)
            refuse(response, str(refusal))
        self.guard.sign_reply(service, response, request.mac)
        return response

    def on_take_turn(self, request, response):
        def refuse(r, reason):
            r.ok, r.message = False, reason

        return self._guarded("TakeTurn", "testbed", request, response, self._take_turn, refuse)

    def _take_turn(self, request, response):
        if request.round == HANDSHAKE_ROUND:  # the testbed's start-up handshake
            silent = self.peers.ping_all(self.peer_ids, self.handshake_timeout)
            response.ok = not silent
            response.message = "ready" if not silent else f"peers {silent} not answering"
            return response
        wall, cpu = time.perf_counter(), time.thread_time()
        with self.lock:
            try:
                kind, amount = self.core.take_turn(
                    request.round,
                    request.detections.detections,
                    request.neighbours.robot_ids,
                    self.peers,
                    previous_applied=not bool(request.previous_missed),
                    previous_bumped=bool(request.detections.bumped),
                )
            except InputError as exc:  # counted and logged by the core; nothing changed
                response.ok = False
                response.message = f"rejected: {exc}"
                return response
            except Exception as exc:  # a turn must never kill the node
                self.get_logger().error(f"turn {request.round} failed: {exc!r}")
                response.ok = False
                response.message = repr(exc)
                return response
        self.messaging.add_turn(time.perf_counter() - wall, time.thread_time() - cpu)
        response.ok = True
        response.command.kind = int(kind)
        response.command.amount = float(amount)
        self.publish_outputs(request.round)
        if self.turn_delay > 0.0:  # fault injection: a slow robot (outside the lock)
            time.sleep(self.turn_delay)
        return response

    def on_get_map(self, request, response):
        def refuse(r, reason):
            r.answered, r.reason = False, reason

        sender = f"robot{request.requester_id}"
        cpu = time.thread_time()
        try:
            return self._guarded("GetMap", sender, request, response, self._get_map, refuse)
        finally:
            if request.sighting_round != PING_ROUND:  # (the start's handshake: not counted)
                self.messaging.add_answer(time.thread_time() - cpu)

    def _get_map(self, request, response):
        if request.sighting_round == PING_ROUND:  # a peer's start-up handshake
            response.answered, response.reason = False, "ready"
            return response
        try:
            req = request_from_msg(request)
        except ValueError as exc:
            with self.lock:
                self.core.reject(f"malformed request: {exc}")
            response.answered = False
            response.reason = f"malformed request: {exc}"
            return response
        # Turns are sequential, but a late peer must not wait on us forever.
        if not self.lock.acquire(timeout=self.peers.timeout):
            response.answered = False
            response.reason = "busy"
            return response
        try:
            reply = self.core.handle_request(req)
        finally:
            self.lock.release()
        return reply_to_msg(reply, GetMap, MapState, self.get_clock().now().to_msg())

    def on_post_task(self, request, response):
        def refuse(r, reason):
            r.accepted, r.reason = False, reason

        # the testbed (world-file tasks) or a user (./maslam post-task): the replay rule
        # counts each sender's requests apart
        poster = "user" if request.poster == "user" else "testbed"
        return self._guarded("PostTask", poster, request, response, self._post_task, refuse)

    def _post_task(self, request, response):
        with self.lock:  # between turns: the task is learned for the next one
            reason = self.core.gather.post(
                request.task_id,
                request.waypoint_x,
                request.waypoint_y,
                request.robots_needed,
                request.radius,
            )
        response.accepted = not reason
        response.reason = reason
        if reason:
            self.get_logger().warning(f"task {request.task_id} refused: {reason}")
        return response

    def on_get_report(self, request, response):
        def refuse(r, reason):  # before end_of_run settles the last command
            r.stats_json = json.dumps({"refused": reason})

        return self._guarded("GetReport", "testbed", request, response, self._get_report, refuse)

    def _get_report(self, request, response):
        with self.lock:
            self.core.end_of_run(
                previous_applied=not bool(request.previous_missed),
                previous_bumped=bool(request.previous_bumped),
            )
            stamp = self.get_clock().now().to_msg()
            response.own = map_to_msg(self.core.own_map(), MapState, stamp, self.frame_id)
            response.fused = map_to_msg(self.core.fused_map(), MapState, stamp, self.frame_id)
            report = self.core.report()
            report["path_in_own"] = [list(map(float, p)) for p in self.core.path_in_own]
            # requests to peers neither answered nor withdrawn: 0 unless one leaked
            report["pending_requests"] = self.peers.pending()
            # messages this node refused up to this report, by reason (auth.REASONS)
            report["refused"] = self.guard.refused_counts()
            response.stats_json = json.dumps(report)
            self.reported_at = time.monotonic()
        return response

    # -------------------------------------------------------------- outputs
    def run_is_over(self) -> bool:
        """With ``exit_after_report`` > 0: whether that long has passed since the
        testbed's end-of-run report was answered (a multi-host robot then exits)."""
        at = self.reported_at
        return (
            self.exit_after_report > 0
            and at is not None
            and (time.monotonic() - at >= self.exit_after_report)
        )

    def publish_outputs(self, round_: Optional[int] = None):
        """The outputs of turn ``round_`` (README "The graph"). ``state`` and
        ``covariance`` (the own map: small) always; ``/tf`` (volatile) and the outputs
        drawn from the fused map (:data:`FUSED_OUTPUTS`) only when a subscription is
        matched, so nothing fuses, forms a covariance or draws a grid for nobody, and
        :data:`THROTTLED_OUTPUTS` only on rounds that are multiples of
        ``outputs_interval``. A latched output skipped for want of a subscriber is
        "behind": ``round_`` None (:meth:`on_matched`) sends those that have a
        subscriber now, stamped as the last turn's, so a late subscriber still gets the
        latest at once."""
        with self.outputs_lock:
            if round_ is None:
                stamp = self.output_stamp
                if stamp is None:
                    return
                names = {
                    n for n in self.behind if self.fused_publishers[n].get_subscription_count()
                }
                self.behind -= names
                send_tf = False
            else:
                stamp = self.output_stamp = self.get_clock().now().to_msg()
                due = FUSED_OUTPUTS
                if round_ % self.outputs_interval:
                    due = FUSED_OUTPUTS - THROTTLED_OUTPUTS
                names = {n for n in due if self.fused_publishers[n].get_subscription_count()}
                # a throttled output not due keeps its state; a due one skipped is behind
                self.behind = (self.behind - due) | (due - names)
                send_tf = self.pub_tf.get_subscription_count() > 0
            with self.lock:
                own = None if round_ is None else self.core.own_map()
                fused = self.core.fused_map() if names or send_tf else None
                headings = frames.estimated_headings(self.core) if send_tf else None
                seen = self._seen_for_grid() if "coverage" in names else None
            if own is not None:
                self.pub_state.publish(map_to_msg(own, MapState, stamp, self.frame_id))
                self.pub_cov.publish(covariance_msg(own))
            if fused is None:
                return
            if "fused_state" in names:
                self.pub_fused.publish(map_to_msg(fused, MapState, stamp, self.frame_id))
            if "pose" in names:
                self.pub_pose.publish(pose_msg(fused, stamp, self.frame_id))
            if "map_markers" in names:
                self.pub_markers.publish(markers_msg(fused, stamp, self.frame_id))
            if send_tf:
                self.pub_tf.publish(tf_message(frames.robot_transforms(fused, headings), stamp))
            if "coverage" in names:
                try:
                    self.pub_coverage.publish(coverage_msg(fused, seen, stamp, self.frame_id))
                except Exception as exc:  # a view for tools must never fail a turn
                    self.get_logger().error(f"coverage grid not published: {exc!r}")

    def _seen_for_grid(self):
        """What :func:`coverage_msg` draws (under the core's lock): the seen cells of a
        grid coverage (lean sharing), else the union of the coverage's polygons."""
        cov = self.core.coverage
        if isinstance(cov, GridCoverage):
            return SeenCells(cov.seen_cells(), cov.cell, cov.union)
        return cov.union()

    def on_matched(self, info) -> None:
        """A subscription matched one of the fused outputs: send those skipped at the
        last turn (a late subscriber of a latched output gets the latest at once)."""
        if info.current_count_change > 0 and self.behind:
            self.publish_outputs()


class SeenCells:
    """A grid coverage's seen cells (``cells``, ``cell`` m) for :func:`coverage_msg`;
    ``union``: their union, called only for a grid too large for that resolution."""

    def __init__(self, cells, cell: float, union):
        self.cells, self.cell, self.union = cells, float(cell), union


def coverage_msg(M, seen, stamp, frame_id) -> OccupancyGrid:
    """What the robot believes it has seen and the landmarks of its fused map ``M``, on
    the lattice of its own frame: ``seen`` its coverage layers' union, on
    :data:`COVERAGE_RESOLUTION` cells; or (lean sharing) :class:`SeenCells`, the grid
    coverage's own cells (:func:`maslam_robot.grid.belief_grid_of_cells`)."""
    if isinstance(seen, SeenCells):
        spec, cells = grid.belief_grid_of_cells(M, seen.cells, seen.cell, seen.union)
    else:
        spec, cells = grid.belief_grid(M, seen, COVERAGE_RESOLUTION)
    return occupancy_grid_msg(spec, cells, stamp, frame_id)


def state_labels(M) -> list:
    labels = ["x", "y", "heading"]
    for e, k in zip(M.ids.tolist(), M.kinds.tolist()):
        name = {entries.ORIGIN: f"origin{-e}", entries.SIGHTING: f"sighting{e}"}.get(
            k, f"landmark{e}"
        )
        labels += [f"{name}.x", f"{name}.y"]
    return labels


def covariance_msg(M) -> Float64MultiArray:
    msg = Float64MultiArray()
    n = M.n
    labels = ",".join(state_labels(M))
    msg.layout.dim = [
        MultiArrayDimension(label=f"rows:{labels}", size=n, stride=n * n),
        MultiArrayDimension(label=f"cols:{labels}", size=n, stride=n),
    ]
    msg.data = to_float64_array(M.P.reshape(-1))
    return msg


def _yaw_quaternion(yaw: float):
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def pose_msg(M, stamp, frame_id) -> PoseWithCovarianceStamped:
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose.pose.position.x = float(M.x[0])
    msg.pose.pose.position.y = float(M.x[1])
    q = _yaw_quaternion(float(M.x[2]))
    o = msg.pose.pose.orientation
    o.x, o.y, o.z, o.w = q
    cov = np.zeros((6, 6))
    idx = [0, 1, 5]  # x, y, yaw in the 6x6 (x y z roll pitch yaw) layout
    for a in range(3):
        for b in range(3):
            cov[idx[a], idx[b]] = M.P[a, b]
    msg.pose.covariance = cov.reshape(-1).tolist()
    return msg


def ellipse_95(P2):
    """Axes (full lengths) and angle of the 95% ellipse of a 2x2 covariance."""
    w, v = np.linalg.eigh(0.5 * (P2 + P2.T))
    w = np.clip(w, 0.0, None)
    axes = 2.0 * np.sqrt(CHI2_2DOF_95 * w)
    angle = math.atan2(v[1, 1], v[0, 1])
    return axes[1], axes[0], angle


def markers_msg(M, stamp, frame_id) -> MarkerArray:
    out = MarkerArray()
    clear = Marker()
    clear.action = Marker.DELETEALL
    out.markers.append(clear)
    robot = Marker()
    robot.header.stamp = stamp
    robot.header.frame_id = frame_id
    robot.ns, robot.id, robot.type, robot.action = "robot", 0, Marker.ARROW, Marker.ADD
    robot.pose.position.x, robot.pose.position.y = float(M.x[0]), float(M.x[1])
    q = _yaw_quaternion(float(M.x[2]))
    (
        robot.pose.orientation.x,
        robot.pose.orientation.y,
        robot.pose.orientation.z,
        robot.pose.orientation.w,
    ) = q
    robot.scale.x, robot.scale.y, robot.scale.z = 0.5, 0.1, 0.1
    robot.color.r, robot.color.g, robot.color.b, robot.color.a = 0.1, 0.3, 0.9, 1.0
    out.markers.append(robot)
    for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
        if k == entries.SIGHTING:
            continue
        s = entries.entry_slice(i)
        major, minor, angle = ellipse_95(M.P[s, s])
        mk = Marker()
        mk.header.stamp = stamp
        mk.header.frame_id = frame_id
        mk.ns = "origins" if k == entries.ORIGIN else "landmarks"
        mk.id = int(abs(e))
        mk.type, mk.action = Marker.CYLINDER, Marker.ADD
        mk.pose.position.x, mk.pose.position.y = float(M.x[s][0]), float(M.x[s][1])
        q = _yaw_quaternion(angle)
        (
            mk.pose.orientation.x,
            mk.pose.orientation.y,
            mk.pose.orientation.z,
            mk.pose.orientation.w,
        ) = q
        mk.scale.x, mk.scale.y, mk.scale.z = max(major, 0.01), max(minor, 0.01), 0.05
        if k == entries.ORIGIN:
            mk.color.r, mk.color.g, mk.color.b, mk.color.a = 0.9, 0.2, 0.2, 0.6
        else:
            mk.color.r, mk.color.g, mk.color.b, mk.color.a = 0.2, 0.8, 0.2, 0.6
        out.markers.append(mk)
    return out


def _terminate(signum, frame):
    raise KeyboardInterrupt  # SIGTERM ends the node the way Ctrl-C does


def main(args=None):
    # rclpy's own SIGTERM handler shuts the context down but can leave the executor
    # waiting for ever (a race, seen ~1 in 8); with a Python handler installed first it
    # is chained to, and spinning in 1 s slices lets the main thread run it in any case.
    signal.signal(signal.SIGTERM, _terminate)
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = SlamRobotNode()
        executor = make_executor(
            node.executor_kind,
            lambda: MultiThreadedExecutor(num_threads=4),
            warn=node.get_logger().warning,
        )
        node.get_logger().info(f"spinning in rclpy's {type(executor).__name__}")
        executor.add_node(node)
        while rclpy.ok() and not node.run_is_over():
            executor.spin_once(timeout_sec=1.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except KeyFileError as exc:  # no key, no robot: it would refuse every turn anyway
        print(f"slam_robot: {exc}", file=sys.stderr)
        code = 2
    finally:
        if node is not None:
            if node.messaging.turns:
                node.get_logger().info(node.messaging.line())
            node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(code)


if __name__ == "__main__":
    main()
