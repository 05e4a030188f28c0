"""The architecture, checked: the pure core imports without ROS, and the numbers that
messages carry (kinds, commands) are defined once on the Python side and agree with the
interface definitions in src/maslam_msgs_py."""

import pathlib
import pkgutil
import re
import subprocess
import sys

import pytest

from maslam_robot import entries, models

TOP = pathlib.Path(__file__).resolve().parent.parent
SRC = TOP / "src"
MSG = SRC / "maslam_msgs_py" / "msg"


def pure_modules() -> list:
    """Every module of maslam_robot and maslam_testbed outside their ros/ subpackages."""
    names = []
    for pkg in ("maslam_robot", "maslam_testbed"):
        path = SRC / pkg / pkg
        names.append(pkg)
        for m in pkgutil.walk_packages([str(path)], pkg + "."):
            if m.name != pkg + ".ros" and not m.name.startswith(pkg + ".ros."):
                names.append(m.name)
    return names


def test_the_pure_core_is_what_the_tree_says():
    names = set(pure_modules())
    for expected in (
        "maslam_robot.ekf",
        "maslam_robot.fusion",
        "maslam_robot.exchange",
        "maslam_robot.coverage",
        "maslam_robot.safety",
        "maslam_robot.exploration",
        "maslam_robot.geometry",
        "maslam_robot.visibility",
        "maslam_robot.validate",
        "maslam_testbed.world",
        "maslam_testbed.sim",
        "maslam_testbed.runner",
        "maslam_testbed.metrics",
    ):
        assert expected in names
    # the adapters are apart, under ros/
    for adapter in (
        "maslam_robot/maslam_robot/ros/node.py",
        "maslam_robot/maslam_robot/ros/conversions.py",
        "maslam_testbed/maslam_testbed/ros/node.py",
        "maslam_testbed/maslam_testbed/ros/recorder.py",
        "maslam_testbed/maslam_testbed/ros/launcher.py",
    ):
        assert (SRC / adapter).is_file()
    assert not (SRC / "maslam_testbed" / "maslam_testbed" / "geometry.py").exists()


def test_pure_modules_import_without_rclpy():
    """A fresh interpreter imports every pure module; rclpy (and the generated message
    packages) must not be among the modules it loaded."""
    names = pure_modules()
    code = (
        "import importlib, sys\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        "bad = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith(('rclpy.', "
        "'maslam_msgs_py')))\n"
        "print(len(sys.modules), bad)\n"
        "assert not bad, bad\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-3000:]


def test_the_ros_adapters_do_import_rclpy():
    """The control: the same check sees rclpy when an adapter is imported."""
    code = "import sys, maslam_robot.ros.node\nassert 'rclpy' in sys.modules\n"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    if "No module named 'maslam_msgs_py'" in out.stderr:
        pytest.skip("the interface package is not built")
    assert out.returncode == 0, out.stderr[-3000:]


def msg_constants(name: str) -> dict:
    """``NAME=value`` constants of a .msg file (integer ones)."""
    out = {}
    for line in (MSG / f"{name}.msg").read_text().splitlines():
        m = re.match(r"^\s*u?int\d+\s+([A-Z_][A-Z0-9_]*)\s*=\s*(-?\d+)", line)
        if m:
            out[m.group(1)] = int(m.group(2))
    return out


def test_entry_kinds_match_mapstate_msg():
    c = msg_constants("MapState")
    assert c == {
        "KIND_LANDMARK": entries.LANDMARK,
        "KIND_UNIQUE_LANDMARK": entries.UNIQUE_LANDMARK,
        "KIND_ORIGIN": entries.ORIGIN,
        "KIND_SIGHTING": entries.SIGHTING,
    }
    assert set(entries.KIND_NAMES) == set(c.values())


def test_detection_kinds_match_detection_msg():
    assert msg_constants("Detection") == {
        "KIND_LANDMARK": entries.DETECTED_LANDMARK,
        "KIND_ROBOT": entries.DETECTED_ROBOT,
    }


def test_command_kinds_match_motioncommand_msg():
    assert msg_constants("MotionCommand") == {
        "NONE": models.NONE,
        "MOVE": models.MOVE,
        "TURN": models.TURN,
    }


def test_no_module_redefines_the_kind_numbers():
    """The numbers live in entries.py and models.py only: no other module of the tree
    assigns a KIND_* or MOVE/TURN constant of its own."""
    pattern = re.compile(r"^(KIND_\w+|MOVE|TURN|NONE|LANDMARK|ROBOT)\s*=\s*\d", re.M)
    offenders = []
    for path in SRC.rglob("*.py"):
        if path.name in ("entries.py", "models.py") or "build" in path.parts:
            continue
        if pattern.search(path.read_text()):
            offenders.append(str(path.relative_to(SRC)))
    assert offenders == []


def test_state_layout_is_named_once():
    """No module writes the layout ``3 + 2 * i`` out by hand any more."""
    pattern = re.compile(r"\b3 \+ 2 \* \w|\b5 \+ 2 \* \w|\b4 \+ 2 \* \w")
    offenders = [
        str(p.relative_to(SRC)) for p in SRC.rglob("*.py") if pattern.search(p.read_text())
    ]
    assert offenders == []
    assert [entries.entry_slice(i) for i in (0, 2)] == [slice(3, 5), slice(7, 9)]
    assert entries.state_dim(4) == 11 and entries.entry_columns(1) == [5, 6]
