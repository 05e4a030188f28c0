"""The live view (``./maslam run --live``) as a Foxglove client sees it.

A plain websocket client (``websockets``, no Foxglove code) connects to a real run's
server, subscribes to every channel the server advertises with the protocol's
``subscribe`` op, and counts the binary message-data frames (opcode 1, subscription id,
timestamp, payload) per channel until the server closes the connection. Every advertised
channel must have delivered messages, the channels must be the README's topics, and once
the run is over nothing listens on the port. The payloads are decoded as a client would
(in-process: protobuf from the advertised schemas; DDS: CDR with rclpy) and checked
against the frames they must name. The run waits for the subscriptions
(``--live-wait``) so that no round is played before the client listens. The DDS run's
report.html (with run.gif) is then opened in headless Chromium."""

import json
import os
import pathlib
import socket
import struct
import subprocess
import threading
import time

import pytest

from conftest import TOP, WORLDS
from foxglove_decode import decode_advertised

from maslam_testbed.cli import run_in_process_cmd
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario  # end-to-end runs of a whole world

# The protocol was foxglove.websocket.v1; foxglove-sdk 0.30 serves it as foxglove.sdk.v1
# (same ops and binary frames) and refuses a client that offers the old name only. A
# client offers both, as Foxglove does; the server picks the new one.
OFFERED = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01  # binary opcode of the Foxglove WebSocket protocol


def robot_topics(rid):
    return {f"/robot{rid}/map_markers", f"/robot{rid}/pose", f"/robot{rid}/coverage"}


IN_PROCESS_TOPICS = {"/testbed/ground_truth", "/testbed/coverage", "/tf", "/tf_static"}
IN_PROCESS_TOPICS |= robot_topics(1) | robot_topics(2)


class Run:
    """``./maslam run ... --live 0`` as a child; its stdout read by a thread."""

    def __init__(self, args, env=None):
        self.proc = subprocess.Popen(
            [str(TOP / "maslam"), "run", *args, "--live", "0"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        self.lines: list = []
        self.url_ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            if line.startswith("live view: ws://"):
                self.url = line.split()[2]
                self.url_ready.set()

    def live_url(self, timeout=60.0) -> str:
        if not self.url_ready.wait(timeout):
            self.proc.kill()
            raise AssertionError("no live view address printed:\n" + "".join(self.lines))
        return self.url

    def wait(self, timeout=120.0) -> int:
        code = self.proc.wait(timeout=timeout)
        time.sleep(0.1)  # the reader thread takes the last lines
        return code


def watch(url: str, proc, quiet_after_exit: float = 2.0) -> dict:
    """Connect, subscribe to every advertised channel, and collect until the server
    closes (or the run has exited and nothing came for ``quiet_after_exit`` s):
    ``{"channels": {id: advertised channel}, "messages": {id: [payload, ...]}}``."""
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    channels, messages, subscription_of = {}, {}, {}
    # proxy=None: a proxy of the environment must not stand between us and 127.0.0.1
    with connect(url, subprotocols=OFFERED, max_size=None, proxy=None) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        last = time.monotonic()
        while True:
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                if proc.poll() is not None and time.monotonic() - last > quiet_after_exit:
                    break
                continue
            except ConnectionClosed:
                break
            last = time.monotonic()
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg.get("op") == "advertise":
                    subs = []
                    for ch in msg["channels"]:
                        channels[ch["id"]] = ch
                        sub = len(subscription_of) + 1
                        subscription_of[sub] = ch["id"]
                        subs.append({"id": sub, "channelId": ch["id"]})
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                continue
            assert frame[0] == MESSAGE_DATA, frame[:1]
            sub, _stamp = struct.unpack_from("<IQ", frame, 1)
            messages.setdefault(subscription_of[sub], []).append(bytes(frame[13:]))
    return {"channels": channels, "messages": messages}


def assert_gone(url: str):
    host, port = url.removeprefix("ws://").rsplit(":", 1)
    with pytest.raises(OSError):
        socket.create_connection((host, int(port)), timeout=2.0).close()


def by_topic(seen: dict) -> dict:
    return {ch["topic"]: seen["messages"].get(cid, []) for cid, ch in seen["channels"].items()}


def test_in_process_live_view(tmp_path):
    run = Run(
        [
            "--world",
            str(WORLDS / "tiny.yaml"),
            "--in-process",
            "--rounds",
            "12",
            "--live-wait",
            "60",
            "--live-rate",
            "0",
            "--out",
            str(tmp_path),
        ]
    )
    url = run.live_url()
    assert url.startswith("ws://127.0.0.1:")  # localhost unless --live-host
    seen = watch(url, run.proc)
    assert run.wait() == 0, "".join(run.lines)
    topics = by_topic(seen)
    assert set(topics) == IN_PROCESS_TOPICS
    for topic, payloads in topics.items():
        assert len(payloads) == 12, (topic, len(payloads))  # one per round, all rounds
    for cid, ch in seen["channels"].items():
        assert ch["encoding"] == "protobuf" and ch["schemaName"].startswith("foxglove."), ch
    assert_gone(url)
    # what a Foxglove client decodes from the advertised schemas
    last = {
        ch["topic"]: decode_advertised(ch, seen["messages"][cid][-1])
        for cid, ch in seen["channels"].items()
    }
    for rid in (1, 2):
        assert last[f"/robot{rid}/pose"].frame_id == f"robot{rid}/map"
        assert last[f"/robot{rid}/coverage"].frame_id == f"robot{rid}/map"
        assert last[f"/robot{rid}/map_markers"].entities[0].frame_id == f"robot{rid}/map"
    assert last["/testbed/coverage"].frame_id == "world"
    children = {t.child_frame_id for t in last["/tf"].transforms}
    assert {"robot1/base_link", "robot2/base_link", "true/robot2/base_link"} <= children
    assert {t.child_frame_id for t in last["/tf_static"].transforms} == {
        "true/robot1/map",
        "true/robot2/map",
    }
    # watching changes nothing the robots compute: the same run without --live
    quiet = tmp_path / "without_live"
    world = load_world(WORLDS / "tiny.yaml")
    run_in_process_cmd(world, 0, 12, quiet, {"fusion": "exact"}, progress=False)
    with_live, without = (json.loads((d / "summary.json").read_text()) for d in (tmp_path, quiet))
    assert {**with_live, "wall_s": 0} == {**without, "wall_s": 0}


def test_dds_live_view_and_report(tmp_path, ros_domain):
    from rclpy.serialization import deserialize_message

    from maslam_testbed.recording import message_class

    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    run = Run(
        [
            "--world",
            str(WORLDS / "tiny.yaml"),
            "--rounds",
            "8",
            "--domain",
            str(ros_domain),
            "--live-wait",
            "60",
            "--out",
            str(tmp_path),
        ],
        env=env,
    )
    url = run.live_url()
    seen = watch(url, run.proc)
    assert run.wait() == 0, "".join(run.lines)
    topics = by_topic(seen)
    expected = IN_PROCESS_TOPICS | {"/robot1/state", "/robot1/fused_state", "/robot1/covariance"}
    assert expected <= set(topics), sorted(set(topics))
    for topic, payloads in topics.items():
        assert payloads, f"no message on {topic}"
    types = {ch["topic"]: ch["schemaName"] for ch in seen["channels"].values()}
    for ch in seen["channels"].values():
        assert ch["encoding"] == "cdr" and ch["schemaEncoding"] == "ros2msg", ch
    for rid in (1, 2):  # what Foxglove decodes: the poses and grids in each robot's frame
        for topic in (f"/robot{rid}/pose", f"/robot{rid}/coverage"):
            msg = deserialize_message(topics[topic][-1], message_class(types[topic]))
            assert msg.header.frame_id == f"robot{rid}/map", (topic, msg.header)
    tf = [deserialize_message(p, message_class(types["/tf"])) for p in topics["/tf"]]
    children = {t.child_frame_id for m in tf for t in m.transforms}
    assert {"robot1/base_link", "robot2/base_link", "true/robot1/base_link"} <= children
    assert_gone(url)
    report_renders_with_animation(pathlib.Path(tmp_path))


def report_renders_with_animation(out: pathlib.Path):
    from headless import Chromium, chromium_path

    if chromium_path() is None:
        pytest.skip("chromium not installed (make test installs it when root)")
    assert (out / "run.gif").exists()
    summary = json.loads((out / "summary.json").read_text())
    with Chromium() as browser:
        seen = browser.open((out / "report.html").resolve().as_uri())
        assert seen["errors"] == [], seen["errors"]
        state = browser.evaluate(
            "JSON.stringify([...document.images].map(i => [i.dataset.file, i.naturalWidth])"
            ".concat([[document.querySelector('#run tr[data-key=domain] td').dataset.value]]))"
        )
    *images, (domain,) = json.loads(state)
    assert [f for f, _ in images] == ["map.png", "coverage.png", "run.gif"]
    assert all(w > 0 for _, w in images), images
    assert int(domain) == summary["domain"]
