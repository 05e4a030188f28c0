"""recorder: the ROS 2 node that records a run's topics into an MCAP file.

It subscribes to every topic of a run: the robots' and the testbed's topics (names under
``/robot<id>/`` and ``/testbed/`` whose type is one of :data:`RECORDED_TYPES`, the types
of the README's graph table). The known names of the ``expected_robots`` and the testbed
are subscribed at start, before anything else runs; the graph is scanned again every
0.5 s and topics that appear later are added. Subscriptions are raw (the CDR bytes as
published) and every message is written as it arrives, with ``log_time = publish_time =``
the receive time (ns since the epoch), into ``output``: an MCAP file with profile
``ros2``, ``ros2msg`` schemas (concatenated message definitions) and ``cdr`` messages,
readable by ``mcap`` + ``mcap_ros2.decoder`` and by Foxglove.

Once subscribed to the expected topics it prints ``ready`` on stdout, then ``matched
<topic>`` when an expected topic first has a matched publisher (``run_dds`` waits for
these lines: a message published before the match is lost). So that processes started
after it find it quickly, its DDS participant announces itself every 0.1 s
(:data:`ANNOUNCE_PROFILE`, unless a Fast DDS profile file is already set).

SIGINT or SIGTERM stop it: it handles what is already queued, then finalises the file
(summary, index) and exits 0.

Parameters: ``output`` (path, default ``run.mcap``), ``expected_robots`` (int array).
"""
from __future__ import annotations

import functools
import os
import pathlib
import re
import signal
import sys
import time

RECORDED_TYPES = (
    "maslam_msgs_py/msg/Detections",
    "maslam_msgs_py/msg/Neighbours",
    "maslam_msgs_py/msg/MapState",
    "visualization_msgs/msg/MarkerArray",
    "std_msgs/msg/Float64MultiArray",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
)

# What each robot and the testbed publish (names of the README's graph table).
ROBOT_TOPICS = {
    "detections": "maslam_msgs_py/msg/Detections",
    "neighbours": "maslam_msgs_py/msg/Neighbours",
    "map_markers": "visualization_msgs/msg/MarkerArray",
    "covariance": "std_msgs/msg/Float64MultiArray",
    "pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "state": "maslam_msgs_py/msg/MapState",
    "fused_state": "maslam_msgs_py/msg/MapState",
}
TESTBED_TOPICS = {"/testbed/ground_truth": "visualization_msgs/msg/MarkerArray"}

_RUN_TOPIC = re.compile(r"^/(robot\d+|testbed)/")
SCAN_PERIOD = 0.5  # s
MATCH_PERIOD = 0.05  # s
QOS_DEPTH = 100

# ---------------------------------------------------------------- message definitions

_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
               "uint16", "int32", "uint32", "int64", "uint64", "string", "wstring"}
_SEPARATOR = "=" * 80


def expected_topics(robot_ids) -> dict:
    """topic -> type of what a run with these robots publishes."""
    out = {f"/robot{int(r)}/{name}": t for r in robot_ids for name, t in ROBOT_TOPICS.items()}
    out.update(TESTBED_TOPICS)
    return out


def _split_type(type_name: str):
    """'pkg/msg/Name' or 'pkg/Name' -> (pkg, Name)."""
    parts = type_name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise ValueError(f"not a message type: {type_name!r}")


def _share_dirs(pkg: str):
    """Where a package's share directory may be: the ament index first, then the
    environment's prefixes (the ROS wheels install theirs under the venv, sys.prefix)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
        try:
            yield pathlib.Path(get_package_share_directory(pkg))
        except PackageNotFoundError:
            pass
    except ImportError:
        pass
    prefixes = [sys.prefix]
    for var in ("AMENT_PREFIX_PATH", "CMAKE_PREFIX_PATH"):
        prefixes += [p for p in os.environ.get(var, "").split(os.pathsep) if p]
    for prefix in prefixes:
        yield pathlib.Path(prefix) / "share" / pkg


@functools.cache
def msg_text(pkg: str, name: str) -> str:
    """The .msg text of ``pkg/msg/name``, as installed."""
    tried = []
    for share in _share_dirs(pkg):
        path = share / "msg" / f"{name}.msg"
        if path.is_file():
            return path.read_text()
        tried.append(str(path))
    raise FileNotFoundError(f"no definition of {pkg}/msg/{name}; looked in {', '.join(tried)}")


def msg_dependencies(pkg: str, text: str) -> list:
    """(pkg, Name) of every non-primitive field type of a .msg text, in order, once."""
    deps = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if len(tokens) < 2 or "=" in tokens[1] or (len(tokens) > 2 and tokens[2].startswith("=")):
            continue  # a constant (always primitive) or not a field
        base = re.sub(r"\[.*\]$", "", tokens[0])
        base = base.split("<=", 1)[0]  # bounded strings
        if base in _PRIMITIVES:
            continue
        if base == "Header":
            dep = ("std_msgs", "Header")
        elif "/" in base:
            dep = _split_type(base)
        else:
            dep = (pkg, base)
        if dep not in deps:
            deps.append(dep)
    return deps


def concatenated_definition(type_name: str) -> str:
    """The ros2msg schema of a type: its .msg text, then every dependency (depth first,
    once each) after a line of 80 '=' and ``MSG: pkg/Name``."""
    pkg, name = _split_type(type_name)
    top = msg_text(pkg, name)
    parts = [top.rstrip("\n")]
    seen = {(pkg, name)}
    stack = list(reversed(msg_dependencies(pkg, top)))
    while stack:
        dep = stack.pop()
        if dep in seen:
            continue
        seen.add(dep)
        text = msg_text(*dep)
        parts.append(f"{_SEPARATOR}\nMSG: {dep[0]}/{dep[1]}\n{text.rstrip(chr(10))}")
        stack.extend(reversed([d for d in msg_dependencies(dep[0], text) if d not in seen]))
    return "\n".join(parts) + "\n"


def message_class(type_name: str):
    """The Python class of 'pkg/msg/Name' (what rosidl_runtime_py's get_message does)."""
    import importlib
    pkg, name = _split_type(type_name)
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


# ---------------------------------------------------------------- reading back

def summarize_mcap(path) -> dict:
    """topic -> {"type": schema name, "count": messages} of an MCAP file."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is not None and summary.statistics is not None:
            counts = summary.statistics.channel_message_counts
            out = {}
            for cid, ch in summary.channels.items():
                schema = summary.schemas.get(ch.schema_id)
                out[ch.topic] = {"type": schema.name if schema else "",
                                 "count": int(counts.get(cid, 0))}
            return out
        out = {}  # no summary section (a file not finalised): count by reading it all
        for schema, channel, _ in reader.iter_messages():
            e = out.setdefault(channel.topic, {"type": schema.name if schema else "", "count": 0})
            e["count"] += 1
        return out


# ---------------------------------------------------------------- for run_dds

def robot_published_topics(robot_ids) -> list:
    """The topics the robots themselves publish (the others are the testbed's)."""
    return [f"/robot{int(r)}/{name}" for r in robot_ids for name in ROBOT_TOPICS
            if name not in ("detections", "neighbours")]


class RecorderProcess:
    """The recorder as a child process, for ``run_dds``: it prints ``ready`` once
    subscribed and ``matched <topic>`` once a publisher of an expected topic is matched."""

    def __init__(self, exe: str, output, robot_ids, params_dir, log_path):
        import subprocess

        import yaml
        self.log_path = log_path
        params = {"output": str(pathlib.Path(output).resolve())}
        if robot_ids:
            params["expected_robots"] = [int(r) for r in robot_ids]
        pfile = pathlib.Path(params_dir) / "recorder.yaml"
        pfile.write_text(yaml.safe_dump({"/recorder": {"ros__parameters": params}},
                                        sort_keys=True))
        with open(log_path, "w") as log:
            self.proc = subprocess.Popen([exe, "--ros-args", "--params-file", str(pfile)],
                                         stdout=subprocess.PIPE, stderr=log)
        self.lines = set()
        self._buf = b""

    def wait_for(self, lines, timeout: float) -> bool:
        """Read its stdout until every one of ``lines`` was printed (True) or the timeout
        or its exit (False)."""
        import selectors
        want = set(lines)
        deadline = time.monotonic() + timeout
        with selectors.DefaultSelector() as sel:
            sel.register(self.proc.stdout, selectors.EVENT_READ)
            while not want <= self.lines:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(min(left, 0.2)):
                    if left <= 0 or self.proc.poll() is not None:
                        return False
                    continue
                chunk = os.read(self.proc.stdout.fileno(), 4096)
                if not chunk:
                    return False  # stdout closed: it has exited
                self._buf += chunk
                *done, self._buf = self._buf.split(b"\n")
                self.lines.update(x.decode(errors="replace").strip() for x in done)
        return True

    def wait_matched(self, topics, timeout: float) -> bool:
        return self.wait_for([f"matched {t}" for t in topics], timeout)

    def stop(self, timeout: float = 15.0) -> int:
        """SIGINT it and wait until it has finalised its file; its exit status."""
        import subprocess
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        self.proc.stdout.close()
        return code


def start_recorder(exe: str, output, robot_ids, params_dir, log_path,
                   timeout: float = 30.0) -> RecorderProcess:
    """Start the recorder and wait until it is subscribed (``ready``); RuntimeError if it
    does not get there in time."""
    rec = RecorderProcess(exe, output, robot_ids, params_dir, log_path)
    if rec.wait_for(["ready"], timeout):
        return rec
    code = rec.stop(timeout=2.0)
    raise RuntimeError(f"the recorder did not start (status {code}); see {log_path}")


# ---------------------------------------------------------------- the node

def _make_node_class():
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    class RecorderNode(Node):
        def __init__(self, **kwargs):
            super().__init__("recorder", **kwargs)
            self.declare_parameter("output", "run.mcap")
            self.declare_parameter("expected_robots", Parameter.Type.INTEGER_ARRAY)
            self.output = pathlib.Path(self.get_parameter("output").value)
            robots = self.get_parameter("expected_robots").value or []
            self.output.parent.mkdir(parents=True, exist_ok=True)

            from mcap.well_known import Profile
            from mcap.writer import Writer
            self._file = open(self.output, "wb")
            self.writer = Writer(self._file)
            self.writer.start(profile=Profile.ROS2, library="maslam recorder (mcap-python)")
            self.schemas = {}    # type -> schema id
            self.channels = {}   # topic -> (channel id, type)
            self.counts = {}     # channel id -> messages written
            self.total = 0
            self.closed = False
            self.subs = {}       # topic -> Subscription
            self._qos_cls = (QoSProfile, HistoryPolicy, ReliabilityPolicy, DurabilityPolicy)
            expected = expected_topics(robots)
            for topic, type_name in expected.items():
                self.subscribe(topic, type_name)
            self.unmatched = [t for t in expected if t in self.subs]
            self.scan()
            self.create_timer(SCAN_PERIOD, self.scan)
            self.match_timer = self.create_timer(MATCH_PERIOD, self.report_matches)

        def _qos(self, topic, known: bool):
            QoSProfile, HistoryPolicy, ReliabilityPolicy, DurabilityPolicy = self._qos_cls
            reliability, durability = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE
            if not known:  # a topic found by discovery: match what its publishers offer
                infos = self.get_publishers_info_by_topic(topic)
                if infos and any(i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                                 for i in infos):
                    reliability = ReliabilityPolicy.BEST_EFFORT
                if infos and all(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                 for i in infos):
                    durability = DurabilityPolicy.TRANSIENT_LOCAL
            return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=QOS_DEPTH,
                              reliability=reliability, durability=durability)

        def subscribe(self, topic: str, type_name: str, known: bool = True) -> bool:
            if topic in self.channels:
                return False
            try:
                msg_type = message_class(type_name)
                schema_id = self.schemas.get(type_name)
                if schema_id is None:
                    schema_id = self.writer.register_schema(
                        name=type_name, encoding="ros2msg",
                        data=concatenated_definition(type_name).encode())
                    self.schemas[type_name] = schema_id
            except (FileNotFoundError, ValueError, AttributeError, ModuleNotFoundError) as exc:
                self.get_logger().error(f"not recording {topic} ({type_name}): {exc}")
                self.channels[topic] = (None, type_name)  # do not try again every scan
                return False
            cid = self.writer.register_channel(topic=topic, message_encoding="cdr",
                                               schema_id=schema_id)
            self.channels[topic] = (cid, type_name)
            self.counts[cid] = 0
            self.subs[topic] = self.create_subscription(
                msg_type, topic, functools.partial(self.on_message, cid),
                self._qos(topic, known), raw=True)
            self.get_logger().debug(f"recording {topic} ({type_name})")
            return True

        def scan(self):
            for topic, types in self.get_topic_names_and_types():
                if topic in self.channels or not _RUN_TOPIC.match(topic):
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
            if not self.unmatched:
                self.match_timer.cancel()

        def on_message(self, cid: int, data: bytes):
            if self.closed:
                return
            now = time.time_ns()
            self.writer.add_message(channel_id=cid, log_time=now, data=bytes(data),
                                    publish_time=now, sequence=self.counts[cid])
            self.counts[cid] += 1
            self.total += 1

        def finish(self):
            if self.closed:
                return
            self.closed = True
            self.writer.finish()
            self._file.close()
            recorded = sum(1 for cid, _ in self.channels.values() if cid is not None)
            print(f"recorder: wrote {self.total} messages on {recorded} topics to {self.output}",
                  file=sys.stderr, flush=True)

    return RecorderNode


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
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    # Our own handlers: rclpy's would shut the context down before the queue is drained.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    code = 0
    profile = _use_announce_profile()
    try:
        node = _make_node_class()()  # the DDS participant is made with the first node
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
