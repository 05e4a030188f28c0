"""config/foxglove_layout.json: what tools/foxglove_layout.py builds with foxglove-sdk's
layout types, naming only topics both live sources serve: the README's graph table
(what the recorder forwards over DDS) and the in-process view's channels (made here by
:class:`maslam_testbed.live.InProcessLive` for the three robots of the courtyard)."""

import json
import re
import subprocess
import sys

from conftest import TOP, WORLDS
from test_rviz_config import readme_topics

from maslam_testbed.live import InProcessLive, LiveServer
from maslam_testbed.world import load_world


def layout_topics(node) -> set:
    """Every topic a layout names: keys of 3D panels' ``topics``, raw messages' paths."""
    out = set()
    if isinstance(node, dict):
        for key, value in node.items():
            if key == "topics" and isinstance(value, dict):
                out |= set(value)
            elif key == "topicPath":
                out.add(value.split(".")[0])
            else:
                out |= layout_topics(value)
    elif isinstance(node, list):
        for value in node:
            out |= layout_topics(value)
    return out


def test_layout_file_is_what_the_tool_builds():
    tool = TOP / "tools" / "foxglove_layout.py"
    r = subprocess.run([sys.executable, str(tool), "--check"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_layout_names_topics_both_live_sources_serve():
    layout = json.loads((TOP / "config" / "foxglove_layout.json").read_text())
    named = layout_topics(layout)
    assert {"/robot1/map_markers", "/robot1/pose", "/testbed/ground_truth"} <= named
    documented = {re.sub(r"^/robot\d+/", "/robot1/", t) for t in readme_topics()}
    for topic in named:
        assert re.sub(r"^/robot\d+/", "/robot1/", topic) in documented, topic
    server = LiveServer(port=0)
    try:
        view = InProcessLive(load_world(WORLDS / "courtyard.yaml"), server)
        served = {c.topic() for c in view.channels()}
    finally:
        server.stop()
    assert named <= served, sorted(named - served)
    panels = json.dumps(layout)
    assert '"fixedFrame": "robot1/map"' in panels and '"fixedFrame": "world"' in panels
