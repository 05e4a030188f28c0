"""recorder: the ROS 2 node that records a run's topics into an MCAP file.

Topic lists and schemas come from :mod:`maslam_testbed.recording`.

It subscribes to every topic of a run: the robots' and the testbed's topics (names under
``/robot<id>/`` and ``/testbed/``, and ``/tf``, ``/tf_static``, whose type is one of
:data:`RECORDED_TYPES`, the types of the README's graph table), each with the durability
it is published with (:func:`maslam_robot.ros.qos.recorder_qos`), reliable, 100 deep.
The known names of the ``expected_robots`` and the testbed are subscribed at start,
before anything else runs; the graph is scanned again every 0.5 s and topics that appear
later are added. Subscriptions are raw (the CDR bytes as published) and every message is
written as it arrives, with ``log_time = publish_time =`` the receive time (ns since the
epoch), into ``output``: an MCAP file with profile ``ros2``, ``ros2msg`` schemas
(concatenated message definitions) and ``cdr`` messages, readable by ``mcap`` +
``mcap_ros2.decoder`` and by Foxglove.

Once subscribed to the expected topics it prints ``ready`` on stdout, then ``matched
<topic>`` when an expected topic first has a matched publisher (``run_dds`` waits for
these lines: a message published before the match is lost). So that processes started
after it find it quickly, its DDS participant announces itself every 0.1 s
(:data:`ANNOUNCE_PROFILE`, unless a Fast DDS profile file is already set).

SIGINT or SIGTERM stop it: it handles what is already queued, then finalises the file
(summary, index) and exits 0.

Parameters: ``output`` (path, default ``run.mcap``; empty: no file), ``expected_robots``
(int array), ``live_port`` (-1: no live view) and ``live_host``.

The live view of a DDS run (``./maslam run --live``): with ``live_port`` >= 0 the
recorder also serves every message it records over the Foxglove WebSocket protocol
(:class:`maslam_testbed.live.LiveServer`), on a channel per topic with the same ``ros2msg``
schema and the CDR bytes as published, so Foxglove decodes them as it decodes run.mcap.
It prints ``live <url>`` before ``ready``, and ``live subscribed`` once a client has
subscribed to the channel of every expected topic (``--live-wait``).
"""

from __future__ import annotations

import collections
import functools
import pathlib
import os
import signal
import sys
import time
from typing import Any

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from maslam_robot.ros.qos import recorder_qos

from ..recording import (
    RECORDED_TYPES,
    RECORDER_NODE,
    RUN_TOPIC,
    concatenated_definition,
    expected_topics,
    message_class,
)

SCAN_PERIOD = 0.5  # s
MATCH_PERIOD = 0.05  # s
QOS_DEPTH = 100
RECENT = 256  # messages per topic remembered to drop a second delivery (all publishers')


# ---------------------------------------------------------------- the node


class _NoFile:
    """The writer of a recorder that serves the live view without recording."""

    def __init__(self):
        self.ids = 0

    def _next(self, **_):
        self.ids += 1
        return self.ids

    register_schema = register_channel = _next

    def add_message(self, **_):
        pass


class RecorderNode(Node):
    def __init__(self, **kwargs):
        super().__init__(RECORDER_NODE, **kwargs)
        self.declare_parameter("output", "run.mcap")
        self.declare_parameter("expected_robots", Parameter.Type.INTEGER_ARRAY)
        self.declare_parameter("live_port", -1)
        self.declare_parameter("live_host", "127.0.0.1")
        output = self.get_parameter("output").value
        robots = self.get_parameter("expected_robots").value or []
        self.output = pathlib.Path(output) if output else None
        self.live, self.live_channels, self.live_told = None, {}, False
        if self.get_parameter("live_port").value >= 0:
            from ..live import LiveServer

            self.live = LiveServer(
                self.get_parameter("live_port").value, self.get_parameter("live_host").value
            )
            print(f"live {self.live.url}", flush=True)
        self._file = None
        self.writer: Any = _NoFile()
        if self.output is not None:
            from mcap.well_known import Profile
            from mcap.writer import Writer

            self.output.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.output, "wb")
            self.writer = Writer(self._file)
            self.writer.start(profile=Profile.ROS2, library="maslam recorder (mcap-python)")
        self.schemas = {}  # type -> schema id
        self.channels = {}  # topic -> (channel id, type)
        self.counts = {}  # channel id -> messages written
        self.recent = {}  # channel id -> (source stamp, sequence number) of the last ones
        self.total = 0
        self.duplicates = 0  # messages delivered twice, written once
        self.closed = False
        self.subs = {}  # topic -> Subscription
        expected = expected_topics(robots)
        for topic, type_name in expected.items():
            self.subscribe(topic, type_name)
        self.unmatched = [t for t in expected if t in self.subs]
        self.scan()
        self.create_timer(SCAN_PERIOD, self.scan)
        self.match_timer = self.create_timer(MATCH_PERIOD, self.report_matches)

    def _qos(self, topic, known: bool):
        """A known topic: the durability it is published with (maslam_robot.ros.qos; a
        transient-local subscription also takes the last message of a publisher matched
        late, a volatile one of a transient-local publisher would not). A topic found by
        discovery: what its publishers offer."""
        if known:
            return recorder_qos(topic, QOS_DEPTH)
        reliability, durability = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE
        infos = self.get_publishers_info_by_topic(topic)
        if infos and any(
            i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in infos
        ):
            reliability = ReliabilityPolicy.BEST_EFFORT
        if infos and all(
            i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos
        ):
            durability = DurabilityPolicy.TRANSIENT_LOCAL
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=QOS_DEPTH,
            reliability=reliability,
            durability=durability,
        )

    def subscribe(self, topic: str, type_name: str, known: bool = True) -> bool:
        if topic in self.channels:
            return False
        try:
            msg_type = message_class(type_name)
            schema_id = self.schemas.get(type_name)
            if schema_id is None:
                schema_id = self.writer.register_schema(
                    name=type_name,
                    encoding="ros2msg",
                    data=concatenated_definition(type_name).encode(),
                )
                self.schemas[type_name] = schema_id
        except (FileNotFoundError, ValueError, AttributeError, ModuleNotFoundError) as exc:
            self.get_logger().error(f"not recording {topic} ({type_name}): {exc}")
            self.channels[topic] = (None, type_name)  # do not try again every scan
            return False
        cid = self.writer.register_channel(
            topic=topic, message_encoding="cdr", schema_id=schema_id
        )
        if self.live is not None:
            import foxglove

            self.live_channels[cid] = foxglove.Channel(
                topic,
                schema=foxglove.Schema(
                    name=type_name,
                    encoding="ros2msg",
                    data=concatenated_definition(type_name).encode(),
                ),
                message_encoding="cdr",
                context=self.live.context,
            )
        self.channels[topic] = (cid, type_name)
        self.counts[cid] = 0
        self.recent[cid] = collections.deque(maxlen=RECENT)
        self.subs[topic] = self.create_subscription(
            msg_type,
            topic,
            functools.partial(self.on_message, cid),
            self._qos(topic, known),
            raw=True,
        )
        self.get_logger().debug(f"recording {topic} ({type_name})")
        return True

    def scan(self):
        for topic, types in self.get_topic_names_and_types():
            if topic in self.channels or not RUN_TOPIC.match(topic):
                continue
            for t in types:
                if t in RECORDED_TYPES:
                    self.subscribe(topic, t, known=False)
                    break

    def report_matches(self):
        """``matched <topic>`` on stdout once an expected topic has a publisher."""
        for topic in [t for t in self.unmatched if self.subs[t].get_publisher_count() > 0]:
            self.unmatched.remove(topic)
            print(f"matched {topic}", flush=True)
            self.get_logger().info(f"matched {topic}")
        if self.live is not None and not self.live_told:
            wanted = [self.live_channels[self.channels[t][0]].id() for t in self.subs]
            if self.live.wait_subscribed(wanted, 0.0):
                self.live_told = True
                print("live subscribed", flush=True)
        if not self.unmatched and (self.live is None or self.live_told):
            self.match_timer.cancel()

    def on_message(self, cid: int, data: bytes, info: dict):
        """Write one message. A transient-local publisher hands its last message to a
        subscription it matches again (seen once in a few runs: one extra copy of each of
        a robot's latched topics), so a message already written, by its source time
        stamp and its publisher's sequence number, is dropped (different publishers of
        one topic never share both)."""
        if self.closed:
            return
        key = (info.get("source_timestamp"), info.get("publication_sequence_number"))
        if key in self.recent[cid]:
            self.duplicates += 1
            return
        self.recent[cid].append(key)
        now = time.time_ns()
        if self.live is not None:
            self.live_channels[cid].log(bytes(data), log_time=now)
        self.writer.add_message(
            channel_id=cid,
            log_time=now,
            data=bytes(data),
            publish_time=now,
            sequence=self.counts[cid],
        )
        self.counts[cid] += 1
        self.total += 1

    def finish(self):
        if self.closed:
            return
        self.closed = True
        if self.live is not None:
            self.live.stop()  # the live view ends with the run
        if self._file is None:
            return
        self.writer.finish()
        self._file.close()
        recorded = sum(1 for cid, _ in self.channels.values() if cid is not None)
        print(
            f"recorder: wrote {self.total} messages on {recorded} topics to {self.output} "
            f"({self.duplicates} delivered twice, written once)",
            file=sys.stderr,
            flush=True,
        )


# Fast DDS participant profile of the recorder alone: announce itself every 0.1 s instead
# of every 3 s. A process that starts after the recorder sometimes misses its first answer
# and would learn of it only at its next announcement, seconds later, losing what it
# published meanwhile; now it learns of the recorder within ~0.1 s, long before it learns
# of the others (which announce every 3 s). Discovery stays as the environment sets it
# (ROS_AUTOMATIC_DISCOVERY_RANGE: rmw configures transports and peers after this profile).
ANNOUNCE_PROFILE = """<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="maslam_recorder" is_default_profile="true">
      <rtps>
        <builtin>
          <discovery_config>
            <leaseAnnouncement><sec>0</sec><nanosec>100000000</nanosec></leaseAnnouncement>
          </discovery_config>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""
_PROFILE_VARS = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def _use_announce_profile():
    """Point Fast DDS at :data:`ANNOUNCE_PROFILE` unless the user has a profile of their
    own; returns the temporary file (remove it once the node exists) or None."""
    if any(os.environ.get(v) for v in _PROFILE_VARS):
        return None
    import tempfile

    fd, path = tempfile.mkstemp(prefix="maslam-recorder-", suffix=".xml")
    with os.fdopen(fd, "w") as f:
        f.write(ANNOUNCE_PROFILE)
    for v in _PROFILE_VARS:
        os.environ[v] = path
    return path


def _drop_announce_profile(path):
    if path is None:
        return
    for v in _PROFILE_VARS:
        if os.environ.get(v) == path:
            del os.environ[v]
    try:
        os.unlink(path)
    except OSError:
        pass


def main(args=None):
    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    # Our own handlers: rclpy's would shut the context down before the queue is drained.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    code = 0
    profile = _use_announce_profile()
    try:
        node = RecorderNode()  # the DDS participant is made with the first node
        _drop_announce_profile(profile)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        print("ready", flush=True)
        while not stop:
            executor.spin_once(timeout_sec=0.1)
        # Handle what is already delivered: until three waits in a row bring no message
        # (one may be the scan timer), at most 2 s.
        deadline, idle = time.monotonic() + 2.0, 0
        while idle < 3 and time.monotonic() < deadline:
            before = node.total
            executor.spin_once(timeout_sec=0.05)
            idle = idle + 1 if node.total == before else 0
    except Exception as exc:  # noqa: BLE001 - report one line, still finalise the file
        print(f"recorder: {exc!r}", file=sys.stderr, flush=True)
        code = 1
    finally:
        _drop_announce_profile(profile)
        if node is not None:
            node.finish()
            node.destroy_node()
        rclpy.try_shutdown()
    sys.exit(code)


if __name__ == "__main__":
    main()
