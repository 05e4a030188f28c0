"""Visibility polygon of a range-limited sensor among circles, segments and capsules.

The one definition of "what a sensor at ``origin`` can see", shared by the robot (the
area it believes it has mapped, paper 3.4 and figure 12) and by the testbed (the area
really covered). Pure numpy/shapely, no ROS.

Model
-----
- A point ``p`` is *visible* from ``origin`` when ``|p - origin| <= sensor_range``, ``p``
  lies inside ``bounds`` (if given) and the closed segment ``origin -> p`` meets no
  obstacle. Points inside an obstacle are therefore never visible (the obstacle's own
  interior is hidden), nor is the obstacle's far side.
- Obstacles are given as ``(point_xy, radius, half_extent_xy)``, the shape fields of
  ``maslam_msgs_py/msg/Detection``: a circle when ``radius > 0`` and
  ``half_extent == 0``; a segment ``point +- half_extent`` when ``radius == 0``. In
  general (both non-zero, or after ``grow``) the shape is a *capsule*: every point within
  ``radius`` of the segment. ``grow`` adds an extra radius per obstacle (circles become
  bigger circles, segments capsules); the robot uses it to inflate obstacles by their
  position uncertainty so that it never believes it saw behind one.
- All coordinates are in one frame of the caller's choosing (world frame in the
  testbed, the robot's own frame on the robot); nothing here depends on headings.

Geometry
--------
The shadow of a convex obstacle ``K`` not containing the origin is
``{origin + t (q - origin) : q in K, t >= 1}``; truncated far beyond the sensor range
it is convex and equals the convex hull of ``K``'s near boundary and of far points on
the rays through ``K``. Its sides are the exact tangent lines from the origin
(tangents to the capsule's end circles; for a bare segment, the rays through its
endpoints). The near arc of every circle is replaced by the polygon of its tangent
lines (at most ``2 pi / 64`` apart), which *contains* the arc, so polygonisation only
ever hides a little more (at most ``r (1/cos(pi/64) - 1) ~ 0.0012 r``), never less.
The sensor disc is a 64-gon inscribed in the circle (again: seen area slightly under
the exact one, by at most ``range (1 - cos(pi/64)) ~ 0.0012 range``).

``visible = (sensor disc  intersect  bounds box)  minus  union of shadows``.

An origin strictly inside an obstacle sees nothing (empty polygon). An origin within
``r (1/cos(pi/64) - 1)`` of a capsule's straight side (grazing it) sees that capsule
shrunk to keep the origin outside: the only case where less is hidden than exact.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from .geometry import closest_points_on_segments, obstacle_arrays, point_segments_distance

# Circle polygonisation: at most 2 pi / CIRCLE_SEGMENTS between vertices.
CIRCLE_SEGMENTS = 64
_FAR_POINTS = 7  # far arc of a shadow: span < pi, so <= 30 degrees apart
# Far arc radius / max(sensor range, obstacle reach): chords between far points (<= 30
# degrees apart) stay outside the sensor disc and behind the obstacle, so the
# truncated shadow covers all of the shadow inside the disc.
_FAR_FACTOR = 1.01 / math.cos(math.pi / (2 * (_FAR_POINTS - 1)))
_INSIDE_EPS = 1e-12

__all__ = [
    "CIRCLE_SEGMENTS",
    "visibility_polygon",
    "visibility_polygons",
    "obstacle_polygons",
    "polygonal",
    "reaching",
]


def obstacle_polygons(obstacles, grow=None) -> list:
    """Each obstacle (capsule) as a shapely geometry (64 segments per full circle).

    A bare segment (radius 0) is returned as a LineString.
    """
    A, B, r = obstacle_arrays(obstacles, grow)
    out = []
    for a, b, rad in zip(A, B, r):
        line = shapely.LineString([a, b]) if np.any(a != b) else shapely.Point(a)
        out.append(line.buffer(rad, quad_segs=CIRCLE_SEGMENTS // 4) if rad > 0 else line)
    return out


def polygonal(geometry: BaseGeometry) -> BaseGeometry:
    """The polygonal part of a geometry, as a Polygon or MultiPolygon (maybe empty)."""
    if geometry is None or geometry.is_empty:
        return Polygon()
    if isinstance(geometry, (Polygon, MultiPolygon)):
        return geometry
    parts = [g for g in shapely.get_parts(geometry) if isinstance(g, (Polygon, MultiPolygon))]
    parts = [p for g in parts for p in shapely.get_parts(g)]
    if not parts:
        return Polygon()
    return parts[0] if len(parts) == 1 else MultiPolygon(parts)


def _near_arc_points(o, C, r, k):
    """Points whose hull contains the near side of circles (C, r) seen from o.

    Exact tangent points at both ends, tangent-line intersections of ``k`` pieces in
    between (circumscribed polygon of the arc). o, C: (n, 2); r: (n,); needs
    |C - o| > r (r may be 0). Returns (n, k + 2, 2).
    """
    dC = o - C
    d = np.hypot(dC[:, 0], dC[:, 1])
    psi = np.arctan2(dC[:, 1], dC[:, 0])  # direction from the centre to the origin
    gamma = np.arccos(np.clip(r / d, 0.0, 1.0))  # half-angle of the near arc
    delta = 2.0 * gamma / k
    ends = psi[:, None] + gamma[:, None] * np.array([-1.0, 1.0])
    mids = psi[:, None] - gamma[:, None] + delta[:, None] * (np.arange(k) + 0.5)
    angles = np.concatenate([ends[:, :1], mids, ends[:, 1:]], axis=1)
    radii = np.concatenate(
        [r[:, None], np.repeat((r / np.cos(delta / 2.0))[:, None], k, axis=1), r[:, None]], axis=1
    )
    return C[:, None, :] + radii[..., None] * np.stack([np.cos(angles), np.sin(angles)], axis=-1)


def _shadow_hulls(o, A, B, r, far, k):
    """Shadow polygons of capsules (A, B, r) seen from origins o; all arrays per pair.

    The origin must be outside each capsule (distance > r). ``far``: (n,) distance of
    the far arc from the origin, beyond the capsule. ``k``: pieces per near arc (a near arc
    spans < pi).
    Returns an array of shapely geometries (convex hulls; a degenerate hull is a
    LineString or Point).
    """
    n = len(o)
    if n == 0:
        return np.empty(0, dtype=object)
    near = np.concatenate([_near_arc_points(o, A, r, k), _near_arc_points(o, B, r, k)], axis=1)
    Q = closest_points_on_segments(o, A, B)
    ref = np.arctan2(Q[:, 1] - o[:, 1], Q[:, 0] - o[:, 0])
    rel = np.arctan2(near[..., 1] - o[:, None, 1], near[..., 0] - o[:, None, 0]) - ref[:, None]
    rel = (rel + math.pi) % (2.0 * math.pi) - math.pi  # the obstacle subtends < pi around ref
    lo, hi = rel.min(axis=1), rel.max(axis=1)
    fa = ref[:, None] + lo[:, None] + (hi - lo)[:, None] * np.linspace(0.0, 1.0, _FAR_POINTS)
    farpts = o[:, None, :] + far[:, None, None] * np.stack([np.cos(fa), np.sin(fa)], axis=-1)
    pts = np.concatenate([near, farpts], axis=1)
    m = pts.shape[1]
    # A LineString through the points has the same hull and is much cheaper to build
    # than a MultiPoint (no per-point geometries).
    lines = shapely.linestrings(pts.reshape(-1, 2), indices=np.repeat(np.arange(n), m))
    return shapely.convex_hull(lines)


_UNIT_CIRCLE = np.stack(
    [
        np.cos(np.arange(CIRCLE_SEGMENTS + 1) * (2.0 * math.pi / CIRCLE_SEGMENTS)),
        np.sin(np.arange(CIRCLE_SEGMENTS + 1) * (2.0 * math.pi / CIRCLE_SEGMENTS)),
    ],
    axis=-1,
)
_UNIT_CIRCLE[-1] = _UNIT_CIRCLE[0]


def reaching(origins, sensor_range: float, A, B, radii) -> np.ndarray:
    """Which capsules ``(A, B, radii)`` may come within ``sensor_range`` of one of the
    ``origins`` (m, 2): those that do not are farther than ``sensor_range`` from every
    origin. By the triangle inequality from the origins' centre ``c``, ``|o - q| >=
    |c - q| - max |o - c|`` for every point ``q``; a micrometre of margin covers the
    rounding of either side. O(m + n), not the O(m n) of the pairs."""
    c = origins.mean(axis=0)
    spread = float(np.max(np.hypot(*(origins - c).T)))
    d_c = point_segments_distance(c, A, B)
    return d_c - spread - radii < sensor_range + 1e-6


def _discs(origins, sensor_range):
    """Sensor discs: 64-gons inscribed in the circles, one per origin (vectorised)."""
    ring = origins[:, None, :] + sensor_range * _UNIT_CIRCLE[None]
    return shapely.polygons(ring)


def visibility_polygons(
    origins_xy,
    sensor_range: float,
    obstacles,
    bounds=None,
    grow=None,
    *,
    circle_segments: int = CIRCLE_SEGMENTS,
) -> list:
    """:func:`visibility_polygon` for several origins at once (same obstacles); a list.

    ``grow`` may also be an (m, n) array: one row of extra radii per origin.
    ``circle_segments``: resolution of the obstacles' arcs (per full circle, even);
    coarser is faster and hides a little more (the sensor disc stays a 64-gon).
    """
    k = max(1, int(circle_segments) // 2)
    origins = np.asarray(origins_xy, dtype=float).reshape(-1, 2)
    sensor_range = float(sensor_range)
    if not sensor_range > 0.0:
        raise ValueError(f"sensor_range must be > 0, got {sensor_range}")
    m = len(origins)
    A, B, r0 = obstacle_arrays(obstacles)
    n = len(r0)
    if grow is None:
        r = np.broadcast_to(r0, (m, n))
    else:
        g = (
            np.broadcast_to(np.asarray(grow, dtype=float), (m, n))
            if np.ndim(grow) == 2
            else np.broadcast_to(np.asarray(grow, dtype=float), (n,))[None, :].repeat(m, axis=0)
        )
        if np.any(g < 0.0):
            raise ValueError("grow must be >= 0")
        r = r0[None, :] + g
    if m and n:
        # Pairs only with the obstacles that reach some origin's sensor disc: the others
        # neither hide anything nor hold an origin (below), so the result is the same.
        near = reaching(origins, sensor_range, A, B, r.max(axis=0))
        if not near.all():
            A, B, r, n = A[near], B[near], r[:, near], int(near.sum())

    bounds_box = None
    if bounds is not None:
        xmin, ymin, xmax, ymax = (float(b) for b in bounds)
        bounds_box = (xmin, ymin, xmax, ymax)

    # All (origin, obstacle) pairs at once.
    oi: np.ndarray
    ki: np.ndarray
    oi, ki = np.meshgrid(np.arange(m), np.arange(n), indexing="ij")
    oi, ki = oi.ravel(), ki.ravel()
    o = origins[oi]
    Ap, Bp, rp = A[ki], B[ki], r.ravel()
    dist = point_segments_distance(o, Ap, Bp)
    inside = (dist < rp) | (dist <= _INSIDE_EPS)
    blind = np.zeros(m, dtype=bool)
    blind[oi[inside]] = True
    # Only obstacles reaching into the sensor disc cast a shadow inside it.
    use = ~inside & (dist - rp < sensor_range) & ~blind[oi]
    # The tangent polygons of a circle's near arc never enclose the origin (it lies on
    # the outer side of every tangent it sees). Those of a capsule's two end circles
    # bulge past its straight sides by up to r (1/cos(pi/2k) - 1): an origin closer to a
    # side than that would fall inside the hull, so shrink such a capsule to keep it out.
    capsule = np.any(Ap != Bp, axis=1) & (rp > 0.0)
    rp = np.where(
        use & capsule, np.minimum(rp, dist * math.cos(math.pi / (2 * k)) * (1.0 - 1e-9)), rp
    )
    # Far arc beyond both the sensor disc and the obstacle's farthest point: the far
    # points must lie in the shadow (behind the obstacle) for the hull to be exact.
    reach = np.maximum(np.hypot(*(Ap - o).T), np.hypot(*(Bp - o).T)) + rp
    far_d = _FAR_FACTOR * np.maximum(sensor_range, reach)
    hulls = _shadow_hulls(o[use], Ap[use], Bp[use], rp[use], far_d[use], k)
    owner = oi[use]
    near_d = dist[use]
    is_poly = shapely.get_type_id(hulls) == 3 if len(hulls) else np.zeros(0, dtype=bool)

    bases = _discs(origins, sensor_range)
    if bounds_box is not None:
        bases = shapely.clip_by_rect(bases, *bounds_box)  # convex: the clip is exact and valid
    out = []
    for j in range(m):
        if blind[j]:
            out.append(Polygon())
            continue
        base = bases[j]
        sel = (owner == j) & is_poly
        # Nearest obstacle first: its shadow is usually the largest, and later shadows
        # that no longer touch what is left are skipped (faster than one big union).
        for h in hulls[sel][np.argsort(near_d[sel], kind="stable")]:
            if base.is_empty:
                break
            if shapely.intersects(base, h):
                base = shapely.difference(base, h)
        out.append(polygonal(base))
    return out


def visibility_polygon(
    origin_xy,
    sensor_range: float,
    obstacles: Sequence,
    bounds: Optional[Sequence] = None,
    grow=None,
    *,
    circle_segments: int = CIRCLE_SEGMENTS,
) -> BaseGeometry:
    """Region a range-limited sensor at ``origin_xy`` sees among obstacles.

    Parameters
    ----------
    origin_xy : array_like, shape (2,)
        Sensor position.
    sensor_range : float
        Sensor range (m), > 0.
    obstacles : sequence of (point_xy (2,), radius float, half_extent_xy (2,))
        Circles (radius > 0, half_extent 0), segments ``point +- half_extent``
        (radius 0), or capsules (both).
    bounds : (xmin, ymin, xmax, ymax), optional
        Clip the result to this box (the walls).
    grow : float or array_like (n,), optional
        Extra radius per obstacle (segments become capsules).
    circle_segments : int, keyword only
        Polygonisation of the obstacles' arcs, per full circle (default 64).

    Returns
    -------
    shapely Polygon or MultiPolygon
        Points within ``sensor_range`` with a clear line of sight (see module
        docstring for the polygonisation, which errs on the hidden side). Empty when
        the origin is inside an obstacle.
    """
    return visibility_polygons(
        np.asarray(origin_xy, dtype=float).reshape(1, 2),
        sensor_range,
        obstacles,
        bounds=bounds,
        grow=grow,
        circle_segments=circle_segments,
    )[0]
