"""Seeded worlds of constant landmark density, for scale benchmarks (``./maslam world``).

Pure numpy/shapely (no ROS). World frame, metres and radians. The output is a mapping in
the world-file schema (:mod:`maslam_testbed.world`) and its YAML text; the loader checks
it like any hand-written file.

Model
-----
- ``bounds = (0, 0, W, H)``. The area is tiled by square cells of ``spacing`` m (default
  4 m); each cell gets at most one landmark, placed at the cell centre plus a uniform
  jitter of up to ``jitter`` m per axis. So the density is one landmark per
  ``spacing^2`` m^2 wherever a cell is kept, whatever the size of the world.
- A landmark is a segment (a wall) with probability ``segment_fraction``, of length
  uniform in ``segment_length`` and uniform direction; otherwise a circle (a post) of
  radius uniform in ``post_radius``.
- ``robots`` robots start along the bottom edge (``y = start_margin``), evenly spread
  (robot ``i`` of ``N`` at ``x = (i - 1/2) W / N``), heading into the world (+y),
  without scripts: they explore.
- Passages stay open: a draw is kept only if its surface is at least ``min_gap`` m from
  every landmark placed before, from the walls, and at least ``start_clearance`` m from
  every robot's start (centre to surface). A cell gets up to ``tries`` draws; a cell
  where none fits stays empty (next to the starts, mostly).

Determinism: every random number comes from ``numpy.random.default_rng(seed)`` in a
fixed order (cells row by row from the bottom left, the same draws per try), so a seed
gives the same world bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely
import yaml

__all__ = ["WorldSpec", "generate_world", "world_yaml", "parse_size"]


@dataclass(frozen=True)
class WorldSpec:
    """What to generate; lengths in m."""

    robots: int
    width: float
    height: float
    seed: int = 0
    name: str = ""  # "" -> "scale<robots>"
    spacing: float = 4.0  # one landmark cell per spacing x spacing
    jitter: float = 1.0  # max offset of a landmark from its cell centre, per axis
    segment_fraction: float = 0.15
    segment_length: tuple = (1.5, 3.0)
    post_radius: tuple = (0.3, 0.6)
    min_gap: float = 1.2  # surface to surface, and to the walls
    start_margin: float = 2.0  # distance of the start line from the bottom wall
    start_clearance: float = 2.0  # robot start centre to any landmark surface
    tries: int = 4
    sensor_range: float = 6.0
    sensor_sigma: float = 0.05
    motion_forward: float = 0.05
    motion_turn: float = 0.02
    radio_range: float = 15.0
    robot_radius: float = 0.2

    def __post_init__(self):
        if isinstance(self.robots, bool) or int(self.robots) != self.robots or self.robots < 1:
            raise ValueError(f"robots must be a positive integer, got {self.robots!r}")
        if not (self.width > 0.0 and self.height > 0.0):
            raise ValueError(f"size must be positive, got {self.width} x {self.height}")
        if int(self.seed) != self.seed or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if not self.spacing > 0.0 or not 0.0 <= self.jitter:
            raise ValueError("need spacing > 0 and jitter >= 0")
        if self.height <= self.start_margin + self.robot_radius:
            raise ValueError(f"height {self.height} m leaves no room for the start line")
        if self.width / self.robots < 2.0 * self.robot_radius:
            raise ValueError(f"{self.robots} robots do not fit along {self.width} m")


def parse_size(text: str) -> tuple[float, float]:
    """``"120x80"`` -> ``(120.0, 80.0)``; ValueError otherwise."""
    parts = str(text).lower().split("x")
    if len(parts) != 2:
        raise ValueError(f"size must be WxH (metres), e.g. 120x80, got {text!r}")
    w, h = (float(p) for p in parts)
    if not (math.isfinite(w) and math.isfinite(h) and w > 0.0 and h > 0.0):
        raise ValueError(f"size must be two positive numbers, got {text!r}")
    return w, h


def _starts(spec: WorldSpec) -> np.ndarray:
    """(N, 2) robot starts along the bottom edge, evenly spread."""
    i = np.arange(spec.robots)
    x = (i + 0.5) * spec.width / spec.robots
    return np.stack([x, np.full(spec.robots, spec.start_margin)], axis=-1)


def _round(v: float) -> float:
    return round(float(v), 3)


def generate_world(spec: WorldSpec) -> dict:
    """The world as a mapping in the world-file schema (see the module docstring)."""
    rng = np.random.default_rng(int(spec.seed))
    starts = _starts(spec)
    start_points = shapely.points(starts)
    W, H, s = float(spec.width), float(spec.height), float(spec.spacing)
    nx, ny = max(1, int(W // s)), max(1, int(H // s))
    # Cells centred in the area (the remainder split between both sides).
    x0 = 0.5 * (W - nx * s) + 0.5 * s
    y0 = 0.5 * (H - ny * s) + 0.5 * s
    axes: list = []  # shapely axis (Point or LineString) of every kept landmark
    radii: list = []
    landmarks: list = []
    # Rounding the written coordinates moves a surface by < 1 mm: keep a margin for it.
    slack = 0.005
    for j in range(ny):
        for i in range(nx):
            centre = np.array([x0 + i * s, y0 + j * s])
            for _ in range(spec.tries):
                # The same five draws on every try, used or not: fixed stream order.
                offset = rng.uniform(-spec.jitter, spec.jitter, size=2)
                is_segment = rng.random() < spec.segment_fraction
                length = rng.uniform(*spec.segment_length)
                angle = rng.uniform(0.0, math.pi)
                radius = rng.uniform(*spec.post_radius)
                p = centre + offset
                if is_segment:
                    half = 0.5 * length * np.array([math.cos(angle), math.sin(angle)])
                    a, b = np.round(p - half, 3), np.round(p + half, 3)
                    axis = shapely.LineString([a, b])
                    r = 0.0
                    pts = np.stack([a, b])
                else:
                    c = np.round(p, 3)
                    r = _round(radius)
                    axis = shapely.Point(c)
                    pts = c[None, :]
                lo, hi = pts.min(axis=0) - r, pts.max(axis=0) + r
                if min(lo[0], lo[1], W - hi[0], H - hi[1]) < spec.min_gap + slack:
                    continue
                if np.any(shapely.distance(axis, start_points) - r < spec.start_clearance):
                    continue
                if axes and np.any(
                    shapely.distance(axis, np.array(axes, dtype=object)) - r - np.array(radii)
                    < spec.min_gap + slack
                ):
                    continue
                axes.append(axis)
                radii.append(r)
                lid = len(landmarks) + 1
                if is_segment:
                    landmarks.append(
                        {"id": lid, "segment": {"start": a.tolist(), "end": b.tolist()}}
                    )
                else:
                    landmarks.append({"id": lid, "circle": {"center": c.tolist(), "radius": r}})
                break
    robots = [
        {
            "id": k + 1,
            "start": [_round(starts[k, 0]), _round(starts[k, 1])],
            "heading": _round(math.pi / 2.0),
        }
        for k in range(spec.robots)
    ]
    return {
        "name": spec.name or f"scale{spec.robots}",
        "bounds": [0.0, 0.0, W, H],
        "noise": {
            "sensor": {"range": spec.sensor_range, "sigma": spec.sensor_sigma},
            "motion": {"forward": spec.motion_forward, "turn": spec.motion_turn},
        },
        "radio": {"range": spec.radio_range},
        "robot_radius": spec.robot_radius,
        "landmarks": landmarks,
        "robots": robots,
    }


def _flow(value) -> str:
    """A YAML flow value: numbers, lists and mappings on one line."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {_flow(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_flow(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def yaml_flow(value) -> str:
    """``value`` as one line of YAML flow style (what a file reads back as ``value``)."""
    # a scalar dumps as "2\n...\n" (YAML's end-of-document marker): left out
    flow = yaml.safe_dump(value, default_flow_style=True, width=10**6).strip()
    return flow.removesuffix("...").strip()


_GENERATED_KEYS = ("name", "bounds", "noise", "radio", "robot_radius", "landmarks", "robots")


def world_yaml(world: dict, header: str = "") -> str:
    """YAML text of a generated world, one landmark and one robot per line."""
    lines = [f"# {line}" if line else "#" for line in header.splitlines()]
    lines.append(f"name: {world['name']}")
    for key in ("bounds", "noise", "radio", "robot_radius"):
        lines.append(f"{key}: {_flow(world[key])}")
    for key, value in world.items():  # other keys set on it (./maslam world --set), in order
        if key not in _GENERATED_KEYS:
            lines.append(f"{key}: {yaml_flow(value)}")
    for key in ("landmarks", "robots"):
        lines.append(f"{key}:" + ("" if world[key] else " []"))
        lines.extend(f"  - {_flow(item)}" for item in world[key])
    return "\n".join(lines) + "\n"
