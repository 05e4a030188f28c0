"""Sensor faults and hidden landmark ids: what a real sensor gives instead of the oracle.

Pure numpy (no ROS). World frame, m. The paper's sensor reports every visible landmark
with its true id and exact shape; a world may ask for less (world file keys
``landmark_ids``, ``size_sigma``, ``faults``; :mod:`maslam_testbed.world`):

- ``landmark_ids: hidden``: a landmark detection carries no id (``id = 0``). Its kind
  (circle or segment) is still measured, and its size with noise, as a laser's circle
  or line fit would give: a circle's radius ``r + e``, a segment's half length
  ``L + e`` (its direction exact), ``e ~ N(0, size_sigma^2)``, kept >= ``MIN_SIZE``.
  ``unique`` landmarks are fiducials (a tag with a readable code): they keep their id.
- ``detection_probability`` p: each visible landmark is reported with probability p,
  independently (robots are always seen: sightings have their own schedule).
- ``clutter`` c: each turn ``Poisson(c)`` false detections, uniform in the area the
  sensor truly sees (disc of its range, inside the bounds, in line of sight, not
  inside an obstacle: rejection sampling), each shaped like a landmark of the world
  drawn at random (a false detection looks like a true one), its size noisy as above.
  Only with hidden ids (a false detection has no id to carry).
- ``bias`` b: a constant offset added to every (dx, dy) of that robot (landmarks,
  clutter, robots): a miscalibrated sensor, which the robot does not know of.
- ``misidentify``: ``[{round: k, seen: s, as: r}, ...]``: in round ``k`` the robot reads
  robot ``s`` as robot ``r`` (a wrong id on a sighting; no randomness, applied by the
  simulator before the other faults).

The testbed keeps, for the metrics only, which true landmark each detection came from
(``0``: clutter; ``None``: a robot). It never reaches a robot: a detection is the
fields of ``maslam_msgs_py/msg/Detection`` and nothing else.

Randomness: a robot's faults draw from their own stream (``SeedSequence(seed,
spawn_key=(robot_id, 2))``, beside its motion and sensing streams), so a world without
faults draws exactly what it drew before, and a fault changes nothing else's noise.
Per call: one uniform (miss) and one normal (size) per visible landmark in id order,
then the clutter count and, per false detection, its position tries, its shape and its
size noise.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from maslam_robot import geometry
from maslam_robot.entries import DETECTED_LANDMARK
from maslam_robot.models import Detection

__all__ = ["SensorFaults", "LANDMARK_IDS", "MIN_SIZE", "corrupt", "FAULT_STREAM"]

LANDMARK_IDS = ("known", "hidden")
FAULT_STREAM = 2  # spawn_key purpose of the fault generator (0 motion, 1 sensing)
MIN_SIZE = 1e-3  # m, a measured radius or half length is never below this
CLUTTER_TRIES = 200  # rejection-sampling tries per false detection (then it is skipped)


@dataclass(frozen=True)
class SensorFaults:
    """One robot's sensor faults (defaults: none)."""

    detection_probability: float = 1.0
    clutter: float = 0.0  # expected false detections per turn
    bias: tuple = field(default=(0.0, 0.0))  # m, world axes
    # ((round, seen, reported), ...): in that round the robot's detection of robot
    # ``seen`` carries the id ``reported`` (a robot misidentified at a sighting)
    misidentify: tuple = ()

    @property
    def active(self) -> bool:
        return self.detection_probability < 1.0 or self.clutter > 0.0 or any(self.bias)


def _noisy_shape(radius: float, half, size_noise: float):
    """(radius, hx, hy) with the size measured: radius + e, or half length + e."""
    if radius > 0.0:
        return max(radius + size_noise, MIN_SIZE), 0.0, 0.0
    length = math.hypot(float(half[0]), float(half[1]))
    scale = max(length + size_noise, MIN_SIZE) / length
    return 0.0, float(half[0]) * scale, float(half[1]) * scale


def corrupt(
    detections,
    sources,
    world,
    faults: SensorFaults,
    hidden: bool,
    size_sigma: float,
    rng: np.random.Generator,
    here,
    sensor_range: float,
    obstacles,
    axes_heading=None,
):
    """The detections a faulty / id-less sensor returns instead of ``detections``.

    ``sources[i]`` is the true landmark id of ``detections[i]`` (None for a robot).
    Returns ``(detections, sources)``, ``0`` the source of a false detection.
    ``obstacles``: the world's capsules (:func:`geometry.obstacle_arrays`).
    ``axes_heading``: None when the wire's (dx, dy) are in world axes (``dxdy_world``),
    else the robot's true heading: a false detection's offset is then turned into the
    robot's axes, as the sensor reports it (``r (cos b, sin b)`` of range-bearing is the
    same offset).
    """
    bx, by = (float(v) for v in faults.bias)
    out, out_sources = [], []
    for d, src in zip(detections, sources):
        if int(d.kind) != DETECTED_LANDMARK:
            out.append(d._replace(dx=d.dx + bx, dy=d.dy + by))
            out_sources.append(src)
            continue
        missed = rng.random() >= faults.detection_probability
        size_noise = size_sigma * rng.standard_normal()
        if missed:
            continue
        shape = (d.radius, d.half_extent_x, d.half_extent_y)
        if hidden:
            shape = _noisy_shape(d.radius, (d.half_extent_x, d.half_extent_y), size_noise)
        out.append(
            Detection(
                DETECTED_LANDMARK,
                d.id if (d.unique or not hidden) else 0,
                d.unique,
                d.dx + bx,
                d.dy + by,
                *shape,
            )
        )
        out_sources.append(src)
    if faults.clutter > 0.0:
        here = np.asarray(here, dtype=float)
        for _ in range(int(rng.poisson(faults.clutter))):
            p = _clutter_point(rng, here, sensor_range, world.bounds, obstacles)
            template = (
                world.landmarks[int(rng.integers(len(world.landmarks)))]
                if world.landmarks
                else None
            )
            size_noise = size_sigma * rng.standard_normal()
            if p is None:
                continue
            if template is None:
                shape = _noisy_shape(0.3, (0.0, 0.0), size_noise)
            else:
                shape = _noisy_shape(template.radius, template.half_extent, size_noise)
            off = p - here
            if axes_heading is not None:  # into the robot's axes (models.SensorNoise.wire)
                c, s = math.cos(axes_heading), math.sin(axes_heading)
                off = np.array([c * off[0] + s * off[1], -s * off[0] + c * off[1]])
            out.append(
                Detection(
                    DETECTED_LANDMARK, 0, False, float(off[0]) + bx, float(off[1]) + by, *shape
                )
            )
            out_sources.append(0)
    return out, out_sources


def _clutter_point(rng, here, sensor_range: float, bounds, obstacles):
    """A point uniform in the truly visible part of the sensor disc, or None."""
    xmin, ymin, xmax, ymax = bounds
    A, B, r = obstacles
    for _ in range(CLUTTER_TRIES):
        rad = sensor_range * math.sqrt(rng.random())
        ang = 2.0 * math.pi * rng.random()
        p = here + rad * np.array([math.cos(ang), math.sin(ang)])
        if not (xmin <= p[0] <= xmax and ymin <= p[1] <= ymax):
            continue
        if A.shape[0] and np.any(geometry.point_segments_distance(p[None, :], A, B) < r):
            continue  # inside an obstacle
        if geometry.line_of_sight(here, p, obstacles):
            return p
    return None


def without_faults(data: dict) -> dict:
    """A world file's data (as loaded from YAML) without the faults of issue 12's fault
    worlds: no ``bias`` and no ``misidentify`` (world and robots), every landmark
    reporting its own id (no ``code``). A copy; the reference a fault world is judged
    against (``tools/fault_vs_clean.py``): the same world and laps, the same noise."""
    import copy

    out = copy.deepcopy(data)
    for lm in out.get("landmarks", []):
        lm.pop("code", None)
    for holder in [out] + list(out.get("robots", [])):
        faults = holder.get("faults")
        if isinstance(faults, dict):
            faults.pop("bias", None)
            faults.pop("misidentify", None)
            if not faults:
                holder.pop("faults")
    out["name"] = f"{out['name']}_without_fault"
    return out
