"""What a run records, and how: topic lists and ROS 2 message schemas for MCAP (no rclpy).

- :data:`ROBOT_TOPICS`, :data:`TESTBED_TOPICS`: the names and types of the README's
  graph table (:func:`expected_topics` for a run's robots); :data:`RECORDED_TYPES`.
- :func:`concatenated_definition`: the ``ros2msg`` schema of a type as MCAP and Foxglove
  read it (its .msg text, then each dependency after a line of 80 ``=``), from the
  installed .msg files.
- :func:`summarize_mcap`: topic -> type and message count of a recorded file.

The recorder node itself is :mod:`maslam_testbed.ros.recorder`; starting it is
:mod:`maslam_testbed.ros.launcher`'s.
"""

from __future__ import annotations

import functools
import os
import pathlib
import re
import sys
from typing import Any

RECORDED_TYPES = (
    "maslam_msgs_py/msg/Detections",
    "maslam_msgs_py/msg/Neighbours",
    "maslam_msgs_py/msg/MapState",
    "visualization_msgs/msg/MarkerArray",
    "std_msgs/msg/Float64MultiArray",
    "geometry_msgs/msg/PoseWithCovarianceStamped",
    "nav_msgs/msg/OccupancyGrid",
    "tf2_msgs/msg/TFMessage",
)

RECORDER_NODE = "recorder"  # the recorder's node name: the testbed waits for its matches

# What each robot and the testbed publish (names of the README's graph table).
ROBOT_TOPICS = {
    "detections": "maslam_msgs_py/msg/Detections",
    "neighbours": "maslam_msgs_py/msg/Neighbours",
    "map_markers": "visualization_msgs/msg/MarkerArray",
    "covariance": "std_msgs/msg/Float64MultiArray",
    "pose": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "state": "maslam_msgs_py/msg/MapState",
    "fused_state": "maslam_msgs_py/msg/MapState",
    "coverage": "nav_msgs/msg/OccupancyGrid",
}
# The testbed's, and the transforms (all robots and the testbed publish on /tf).
TESTBED_TOPICS = {
    "/testbed/ground_truth": "visualization_msgs/msg/MarkerArray",
    "/testbed/coverage": "nav_msgs/msg/OccupancyGrid",
    "/tf": "tf2_msgs/msg/TFMessage",
    "/tf_static": "tf2_msgs/msg/TFMessage",
}

RUN_TOPIC = re.compile(r"^/(robot\d+|testbed)/|^/tf(_static)?$")  # names a recorder scans for

# ---------------------------------------------------------------- message definitions

_PRIMITIVES = {
    "bool",
    "byte",
    "char",
    "float32",
    "float64",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "string",
    "wstring",
}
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
            out: dict[str, dict[str, Any]] = {}
            for cid, ch in summary.channels.items():
                schema = summary.schemas.get(ch.schema_id)
                out[ch.topic] = {
                    "type": schema.name if schema else "",
                    "count": int(counts.get(cid, 0)),
                }
            return out
        out = {}  # no summary section (a file not finalised): count by reading it all
        for schema, channel, _ in reader.iter_messages():
            e = out.setdefault(channel.topic, {"type": schema.name if schema else "", "count": 0})
            e["count"] += 1
        return out


def robot_published_topics(robot_ids) -> list:
    """The topics the robots themselves publish (the others are the testbed's)."""
    return [
        f"/robot{int(r)}/{name}"
        for r in robot_ids
        for name in ROBOT_TOPICS
        if name not in ("detections", "neighbours")
    ]
