"""The live view: a run served over the Foxglove WebSocket protocol (``--live [PORT]``).

The server is foxglove-sdk's (:class:`LiveServer`, one ``foxglove.Context`` per run so
its channels are this run's only), listening on 127.0.0.1 unless ``--live-host`` says
otherwise, and stopped with the run. Foxglove (desktop or web app, "Open connection",
``ws://127.0.0.1:8765``) shows it on a machine without ROS.

Two sources, one set of topic names (those of the README's graph table), so one layout
(``config/foxglove_layout.json``) serves both run modes:

- a DDS run: the recorder process forwards every message it records, as published (CDR
  with the ``ros2msg`` schemas of run.mcap; :mod:`maslam_testbed.ros.recorder`), so
  Foxglove decodes visualization_msgs, nav_msgs, geometry_msgs and tf2_msgs itself;
- an in-process run (no ROS, no messages): :class:`InProcessLive` builds Foxglove's own
  schemas from the cores after every round. In the world frame ``world``:
  ``/testbed/ground_truth`` (SceneUpdate: true landmarks, true robot poses as arrows),
  ``/testbed/coverage`` (Grid: what the robots truly saw, on the testbed's 0.1 m cells
  that summary.json's coverage counts); per robot i in its frame ``robot<i>/map``:
  ``/robot<i>/map_markers`` (SceneUpdate: estimated pose arrow, landmarks and
  estimated origins of the others, each with its 95 % ellipse), ``/robot<i>/pose``
  (PoseInFrame, the fused pose), ``/robot<i>/coverage`` (Grid: what it believes it has
  seen, 0.2 m cells); ``/tf`` (FrameTransforms: each robot's frames as it publishes
  them over DDS, :func:`maslam_robot.frames.robot_transforms`, and the true poses) and
  ``/tf_static`` (the true starts). Grids hold int8 cells: -1 unknown, 0 seen free,
  100 obstacle.

It only reads the cores (their fused maps and coverage, as the DDS nodes publish them
every turn), so a run with ``--live`` computes what it computes without it.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from maslam_robot import entries, frames, grid

from .outputs import CHI2_2DOF_95, _ellipse_points

LIVE_HOST = "127.0.0.1"
LIVE_PORT = 8765  # Foxglove's default
ROBOT_GRID_RESOLUTION = 0.2  # m, as the robot nodes' /robot<i>/coverage
COLOURS = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16)]


@dataclass(frozen=True)
class LiveOptions:
    """``--live [PORT]``, ``--live-host``, ``--live-wait`` (s to wait, before the first
    round, for a client subscribed to every channel; 0: do not wait) and ``--live-rate``
    (in-process: at most that many rounds per second, so that a person can follow)."""

    port: int = LIVE_PORT
    host: str = LIVE_HOST
    wait: float = 0.0
    rate: float = 10.0


class LiveServer:
    """A Foxglove WebSocket server of one run: ``port`` (0: any free one; see ``.port``),
    ``host`` (127.0.0.1 unless asked). Tracks which channels a client subscribed to."""

    def __init__(self, port: int = LIVE_PORT, host: str = LIVE_HOST, name: str = "maslam"):
        import foxglove
        from foxglove.websocket import ServerListener

        self.context = foxglove.Context()
        self._lock = threading.Condition()
        self.subscribed: set = set()
        server = self

        class Listener(ServerListener):
            def on_subscribe(self, client, channel):
                with server._lock:
                    server.subscribed.add(int(channel.id))
                    server._lock.notify_all()

            def on_unsubscribe(self, client, channel):
                with server._lock:
                    server.subscribed.discard(int(channel.id))

        self.server = foxglove.start_server(
            name=name, host=host, port=port, context=self.context, server_listener=Listener()
        )
        self.host, self.port = host, int(self.server.port)

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def wait_subscribed(self, channel_ids, timeout: float) -> bool:
        """Block until a client has subscribed to every one of ``channel_ids`` (True) or
        ``timeout`` s have passed (False)."""
        want = {int(c) for c in channel_ids}
        deadline = time.monotonic() + timeout
        with self._lock:
            while not want <= self.subscribed:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._lock.wait(min(left, 0.2))
        return True

    def stop(self, drain: float = 0.5) -> None:
        """Close the server; while a client is subscribed, first give its send queue
        ``drain`` s (the SDK has no flush, and closing at once dropped the last round)."""
        with self._lock:
            watched = bool(self.subscribed)
        if watched and drain > 0:
            time.sleep(drain)
        self.server.stop()


# ------------------------------------------------------------- Foxglove messages
def _colour(n: int, a: float = 1.0):
    from foxglove.messages import Color

    r, g, b = COLOURS[n % len(COLOURS)]
    return Color(r=r, g=g, b=b, a=a)


def _pose(x: float, y: float, yaw: float = 0.0):
    from foxglove.messages import Pose, Quaternion, Vector3

    qx, qy, qz, qw = frames.yaw_quaternion(yaw)
    return Pose(position=Vector3(x=x, y=y, z=0.0), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


def _arrow(x, y, yaw, colour):
    from foxglove.messages import ArrowPrimitive

    return ArrowPrimitive(
        pose=_pose(x, y, yaw),
        shaft_length=0.35,
        shaft_diameter=0.08,
        head_length=0.2,
        head_diameter=0.2,
        color=colour,
    )


def ellipse_line(centre, P2, colour, thickness=0.03):
    """The 95 % ellipse of a point (``centre``, 2x2 covariance ``P2``) as a closed line."""
    from foxglove.messages import LinePrimitive, LinePrimitiveLineType, Point3

    pts = _ellipse_points(np.asarray(centre, dtype=float), P2, k=CHI2_2DOF_95, n=32)
    return LinePrimitive(
        type=LinePrimitiveLineType.LineLoop,
        thickness=thickness,
        points=[Point3(x=float(p[0]), y=float(p[1]), z=0.0) for p in pts[:-1]],
        color=colour,
    )


def map_scene(M, stamp, colour_index: int):
    """Robot ``M.robot_id``'s fused map as a SceneUpdate in its frame: its pose, each
    landmark (sphere) and estimated origin (cube) with its 95 % ellipse, and labels."""
    from foxglove.messages import (
        CubePrimitive,
        SceneEntity,
        SceneUpdate,
        SpherePrimitive,
        TextPrimitive,
        Vector3,
    )

    rid = int(M.robot_id)
    colour = _colour(colour_index)
    spheres, cubes, lines, texts = [], [], [], []
    for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
        if k == entries.SIGHTING:
            continue
        s = entries.entry_slice(i)
        cx, cy = float(M.x[s][0]), float(M.x[s][1])
        lines.append(ellipse_line((cx, cy), M.P[s, s], colour))
        if k == entries.ORIGIN:
            cubes.append(
                CubePrimitive(pose=_pose(cx, cy), size=Vector3(x=0.2, y=0.2, z=0.05), color=colour)
            )
            if e != entries.origin_id(rid):
                texts.append(
                    TextPrimitive(
                        pose=_pose(cx + 0.2, cy + 0.2),
                        billboard=True,
                        font_size=12.0,
                        scale_invariant=True,
                        color=colour,
                        text=f"O{-e} by {rid}",
                    )
                )
        else:
            spheres.append(
                SpherePrimitive(
                    pose=_pose(cx, cy), size=Vector3(x=0.12, y=0.12, z=0.12), color=colour
                )
            )
    entity = SceneEntity(
        timestamp=stamp,
        frame_id=frames.map_frame(rid),
        id=f"robot{rid}/map",
        arrows=[_arrow(float(M.x[0]), float(M.x[1]), float(M.x[2]), colour)],
        spheres=spheres,
        cubes=cubes,
        lines=lines,
        texts=texts,
    )
    return SceneUpdate(entities=[entity])


def truth_scene(world, poses: dict, stamp):
    """The truth in ``world``: landmarks (grey cylinders; walls as lines) and each robot's
    true pose (an arrow in its colour)."""
    from foxglove.messages import (
        Color,
        CylinderPrimitive,
        LinePrimitive,
        Point3,
        SceneEntity,
        SceneUpdate,
        Vector3,
    )

    grey = Color(r=0.4, g=0.4, b=0.4, a=1.0)
    cylinders, lines = [], []
    for lm in world.landmarks:
        if lm.shape == "circle":
            d = 2.0 * float(lm.radius) if lm.radius > 0 else 0.1
            cylinders.append(
                CylinderPrimitive(
                    pose=_pose(float(lm.point[0]), float(lm.point[1])),
                    size=Vector3(x=d, y=d, z=0.3),
                    bottom_scale=1.0,
                    top_scale=1.0,
                    color=grey,
                )
            )
        else:
            a, b = lm.start, lm.end
            lines.append(
                LinePrimitive(
                    thickness=max(2.0 * float(lm.radius), 0.05),
                    points=[
                        Point3(x=float(a[0]), y=float(a[1]), z=0.0),
                        Point3(x=float(b[0]), y=float(b[1]), z=0.0),
                    ],
                    color=grey,
                )
            )
    arrows = [
        _arrow(float(p[0]), float(p[1]), float(p[2]), _colour(n))
        for n, (rid, p) in enumerate(sorted(poses.items()))
    ]
    entity = SceneEntity(
        timestamp=stamp,
        frame_id=frames.WORLD,
        id="truth",
        cylinders=cylinders,
        lines=lines,
        arrows=arrows,
    )
    return SceneUpdate(entities=[entity])


def grid_message(spec, cells: np.ndarray, stamp, frame_id: str):
    """``cells`` (height x width int8, row 0 at the spec's lower edge) as a Foxglove Grid
    whose cell (0, 0) has its lower-left corner at the spec's origin."""
    from foxglove.messages import Grid, PackedElementField, PackedElementFieldNumericType, Vector2

    data = np.ascontiguousarray(cells, dtype=np.int8)
    return Grid(
        timestamp=stamp,
        frame_id=frame_id,
        pose=_pose(float(spec.origin_x), float(spec.origin_y)),
        column_count=int(spec.width),
        cell_size=Vector2(x=float(spec.resolution), y=float(spec.resolution)),
        row_stride=int(spec.width),
        cell_stride=1,
        fields=[
            PackedElementField(name="occupancy", offset=0, type=PackedElementFieldNumericType.Int8)
        ],
        data=data.tobytes(),
    )


def frame_transforms(transforms, stamp):
    from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Vector3

    out = []
    for t in transforms:
        qx, qy, qz, qw = frames.yaw_quaternion(t.yaw)
        out.append(
            FrameTransform(
                timestamp=stamp,
                parent_frame_id=t.parent,
                child_frame_id=t.child,
                translation=Vector3(x=float(t.x), y=float(t.y), z=0.0),
                rotation=Quaternion(x=qx, y=qy, z=qz, w=qw),
            )
        )
    return FrameTransforms(transforms=out)


def true_coverage_grid(world, coverage):
    """``(spec, cells)`` of the testbed's true coverage (all robots), world frame."""
    spec = grid.grid_of_bounds(world.bounds, coverage.resolution)
    seen = np.logical_or.reduce([coverage.seen[r] for r in sorted(coverage.seen)])
    return spec, grid.rasterise_cells(spec, coverage.points, seen, world.obstacles)


class InProcessLive:
    """The channels of an in-process run and what goes on them after each round."""

    def __init__(self, world, server: LiveServer):
        from foxglove.channels import (
            FrameTransformsChannel,
            GridChannel,
            PoseInFrameChannel,
            SceneUpdateChannel,
        )

        ctx = server.context
        self.world, self.server = world, server
        self.truth = SceneUpdateChannel("/testbed/ground_truth", context=ctx)
        self.true_coverage = GridChannel("/testbed/coverage", context=ctx)
        self.tf = FrameTransformsChannel("/tf", context=ctx)
        self.tf_static = FrameTransformsChannel("/tf_static", context=ctx)
        self.robots = {
            spec.id: (
                SceneUpdateChannel(f"/robot{spec.id}/map_markers", context=ctx),
                PoseInFrameChannel(f"/robot{spec.id}/pose", context=ctx),
                GridChannel(f"/robot{spec.id}/coverage", context=ctx),
            )
            for spec in world.robots
        }

    def channels(self) -> list:
        out = [self.truth, self.true_coverage, self.tf, self.tf_static]
        return out + [c for chans in self.robots.values() for c in chans]

    def publish(self, loop, cores) -> None:
        """Everything after one round: the truth, then each robot's view."""
        from foxglove.messages import PoseInFrame, Timestamp

        stamp = Timestamp.from_epoch_secs(time.time())
        world = self.world
        poses = {spec.id: loop.sim.pose(spec.id) for spec in world.robots}
        starts = {spec.id: spec.start for spec in world.robots}
        headings = None if world.compass else {r.id: r.heading for r in world.robots}
        self.tf_static.log(frame_transforms(frames.true_start_transforms(starts, headings), stamp))
        self.truth.log(truth_scene(world, poses, stamp))
        if loop.coverage is not None:
            spec, cells = true_coverage_grid(world, loop.coverage)
            self.true_coverage.log(grid_message(spec, cells, stamp, frames.WORLD))
        transforms = list(frames.true_pose_transforms(poses))
        for n, spec in enumerate(world.robots):
            M = cores[spec.id].fused_map()
            markers, pose, coverage = self.robots[spec.id]
            markers.log(map_scene(M, stamp, n))
            x, y, yaw = (float(v) for v in M.x[:3])
            pose.log(
                PoseInFrame(
                    timestamp=stamp, frame_id=frames.map_frame(spec.id), pose=_pose(x, y, yaw)
                )
            )
            gspec, cells = grid.belief_grid(
                M, cores[spec.id].coverage.union(), ROBOT_GRID_RESOLUTION
            )
            coverage.log(grid_message(gspec, cells, stamp, frames.map_frame(spec.id)))
            transforms += frames.robot_transforms(M, frames.estimated_headings(cores[spec.id]))
        self.tf.log(frame_transforms(transforms, stamp))


class Pacer:
    """At most ``rate`` calls per second (``rate`` <= 0 or inf: no pause)."""

    def __init__(self, rate: float):
        self.period = 1.0 / rate if rate > 0 and math.isfinite(rate) else 0.0
        self.next = time.monotonic()

    def __call__(self) -> None:
        if self.period:
            self.next += self.period
            pause = self.next - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            else:
                self.next = time.monotonic()
