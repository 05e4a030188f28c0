"""Frame names (REP-105) and the transforms of the estimated and the true frame trees.

Pure (no ROS); the nodes turn :class:`Transform2D` into geometry_msgs/TransformStamped.
In a compass world every robot knows its heading, so every map frame has the world's
axes and a transform between two map frames is a translation. Without a compass (issue
11) a map frame is its robot's start pose: the transforms between map frames carry the
estimated rotation too (``headings``), and the true start frames their start headings.

Estimated frames, published by the robots on ``/tf``:

- ``robot<i>/map``: robot i's own frame (origin at its start, world axes), the frame of
  its maps, markers and coverage grid (REP-105 ``map``: fixed, no drift);
- ``robot<i>/base_link``: its estimated (fused) pose in ``robot<i>/map``;
- ``robot<i>/robot<j>/map``: robot i's estimate of robot j's map frame, for every robot
  j it has located (the origin entry of j in its fused map), a leaf under
  ``robot<i>/map``;
- the parent of ``robot<i>/map``: ``robot<k>/map`` for the lowest ``k < i`` that robot i
  has located, at robot i's estimate of its own origin in k's frame (``-O_k``).

Why not ``robot<i>/map -> robot<j>/map`` from every robot i that located j: two robots
that locate each other (a sighting ties both ways) would publish ``robot1/map ->
robot2/map`` and ``robot2/map -> robot1/map``, a cycle tf2 refuses, and a third robot
gives a frame two parents. Here only a frame's owner names its parent, and parents have
lower ids: every frame has one parent at most and no chain of parents comes back, so the
estimated frames are a tree for every group of robots tied together (rooted at its lowest
robot's map frame), whatever each robot believes; every estimate of every origin is
still published, as the leaves.

True frames, published by the testbed, a tree of their own rooted at ``world`` (so the
estimated tree stays a tree): ``world -> true/robot<i>/map`` (the true start, on
``/tf_static``) and ``world -> true/robot<i>/base_link`` (the true pose). The truth of an
estimated frame ``F`` is ``true/F``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from . import entries

WORLD = "world"
TRUE_PREFIX = "true/"


class Transform2D(NamedTuple):
    """``child``'s pose in ``parent``: translation ``(x, y)`` m, rotation ``yaw`` rad about z."""

    parent: str
    child: str
    x: float
    y: float
    yaw: float = 0.0


def map_frame(robot_id: int) -> str:
    return f"robot{int(robot_id)}/map"


def base_frame(robot_id: int) -> str:
    return f"robot{int(robot_id)}/base_link"


def estimate_frame(observer_id: int, robot_id: int) -> str:
    """Robot ``observer_id``'s estimate of robot ``robot_id``'s map frame."""
    return f"robot{int(observer_id)}/robot{int(robot_id)}/map"


def true_frame(frame: str) -> str:
    return TRUE_PREFIX + frame


def located_origins(M) -> dict:
    """``{robot j: (x, y)}``: where map ``M`` (a GaussianMap of its robot) puts the origin
    of every other robot it has located, in its own frame."""
    out = {}
    for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
        if k == entries.ORIGIN and e != entries.origin_id(M.robot_id):
            s = entries.entry_slice(i)
            out[-int(e)] = (float(M.x[s][0]), float(M.x[s][1]))
    return out


def robot_transforms(M, headings=None) -> list:
    """What robot ``M.robot_id`` publishes from its fused map ``M``: its pose, its
    estimates of the located robots' frames, and its own frame's parent (see the module
    docstring), in that order. ``headings`` (no compass): ``{robot j: theta_j}``, the
    estimated rotation of j's frame in ours; with a compass every frame has yaw 0."""
    rid = int(M.robot_id)
    own = map_frame(rid)
    out = [Transform2D(own, base_frame(rid), float(M.x[0]), float(M.x[1]), float(M.x[2]))]
    origins = located_origins(M)
    yaw = {j: float((headings or {}).get(j, 0.0)) for j in origins}
    for j in sorted(origins):
        x, y = origins[j]
        out.append(Transform2D(own, estimate_frame(rid, j), x, y, yaw[j]))
    lower = [j for j in origins if j < rid]
    if lower:
        k = min(lower)
        ox, oy = origins[k]
        if headings is None:
            out.append(Transform2D(map_frame(k), own, -ox, -oy))
        else:  # the inverse of (t, theta): (-R(theta)^T t, -theta)
            c, s = math.cos(yaw[k]), math.sin(yaw[k])
            out.append(
                Transform2D(map_frame(k), own, -(c * ox + s * oy), s * ox - c * oy, -yaw[k])
            )
    return out


def true_start_transforms(starts: dict, headings=None) -> list:
    """``world -> true/robot<i>/map`` for ``starts`` ``{robot: (x, y)}`` in the world;
    ``headings`` ``{robot: theta}`` (no compass: each frame is its start pose)."""
    return [
        Transform2D(
            WORLD,
            true_frame(map_frame(rid)),
            float(p[0]),
            float(p[1]),
            *([] if headings is None else [float(headings[rid])]),
        )
        for rid, p in sorted(starts.items())
    ]


def estimated_headings(core):
    """``{robot j: theta_j}`` of a robot core without a compass, else None."""
    if core.config.compass:
        return None
    return {j: float(T[2]) for j, (T, _) in getattr(core.fusion, "frames", {}).items()}


def true_pose_transforms(poses: dict) -> list:
    """``world -> true/robot<i>/base_link`` for ``poses`` ``{robot: (x, y, heading)}``."""
    return [
        Transform2D(WORLD, true_frame(base_frame(rid)), float(p[0]), float(p[1]), float(p[2]))
        for rid, p in sorted(poses.items())
    ]


def yaw_quaternion(yaw: float) -> tuple:
    """``(x, y, z, w)`` of a rotation by ``yaw`` about z."""
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)
