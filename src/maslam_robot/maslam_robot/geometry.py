"""Pure 2-D geometry of the MASLAM world (no ROS): obstacles, distances, sight, swept discs.

The one geometry module of the project: the testbed's truth (line of sight, contact)
and the robot's estimates (clearance, seen area, safe moves) use these same functions,
so the dependency runs one way, testbed -> ``maslam_robot`` (never back).

Units are metres and radians; every point is ``(x, y)`` in one common frame (the world
frame in the testbed; a robot's own frame on the robot).

Obstacles
---------
Every obstacle is one *capsule*, given as a tuple ``(point_xy, radius, half_extent_xy)``:
the set of points within ``radius`` of the axis segment
``point - half_extent .. point + half_extent``. This one shape covers

- a circle landmark: ``(center, r, (0, 0))``;
- a segment landmark (a wall): ``(midpoint, 0, (end - start) / 2)``;
- either of them grown by an uncertainty ``g``: the same with ``radius + g``
  (a grown segment is a stadium).

Conventions
-----------
- Line of sight from ``p`` to ``q`` is blocked by a capsule of radius ``r > 0`` when the
  segment ``pq`` passes strictly within ``r`` of its axis, and by a bare segment
  (``r == 0``) when ``pq`` meets it (touching counts). Robots never block sight.
- A swept disc touches a capsule when its centre comes within ``r + disc_radius`` of the
  axis; walls are the sides of ``bounds = (xmin, ymin, xmax, ymax)``.
- Visibility polygons (sensor disc minus shadows) live in one place,
  :mod:`maslam_robot.visibility`; the testbed uses that with the true obstacles.
"""

from __future__ import annotations

import math
from typing import Iterable, NamedTuple, Optional, Sequence

import numpy as np
import shapely
from shapely.geometry import Point, Polygon, box

Obstacle = tuple  # (point_xy, radius, half_extent_xy)

_TINY = 1e-12


def _as_xy(value, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (2,):
        raise ValueError(f"{name} must be a 2-vector (x, y), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


class Capsules(NamedTuple):
    """Obstacles as arrays of their capsule axes (see :func:`obstacle_arrays`)."""

    starts: np.ndarray  # n x 2
    ends: np.ndarray  # n x 2
    radii: np.ndarray  # n


def obstacle_arrays(obstacles, grow=None) -> Capsules:
    """Obstacles as arrays ``(starts n x 2, ends n x 2, radii n)`` of their capsule axes.

    ``obstacles`` is a sequence of ``(point_xy, radius, half_extent_xy)``, an already
    built :class:`Capsules` (returned as is; build once, query often) or a plain tuple
    of the three arrays. ``grow`` (scalar or one value per obstacle, >= 0) is added to
    every radius.
    """
    if isinstance(obstacles, Capsules):
        return _grown(obstacles, grow)
    if (
        isinstance(obstacles, tuple)
        and len(obstacles) == 3
        and isinstance(obstacles[0], np.ndarray)
        and obstacles[0].ndim == 2
    ):
        starts, ends, radii = (np.array(a, dtype=float) for a in obstacles)
        if np.any(radii < 0.0):
            raise ValueError("obstacle radii must be >= 0")
        return _grown(Capsules(starts, ends, radii), grow)
    n = len(obstacles)
    fast = _obstacle_tuples_as_arrays(obstacles)
    if fast is not None:
        return _grown(fast, grow)
    starts = np.zeros((n, 2))
    ends = np.zeros((n, 2))
    radii = np.zeros(n)
    for i, obstacle in enumerate(obstacles):
        try:
            point, radius, half_extent = obstacle
        except (TypeError, ValueError):
            raise ValueError(
                f"obstacle {i} must be (point_xy, radius, half_extent_xy), got {obstacle!r}"
            ) from None
        point = _as_xy(point, f"obstacle {i} point")
        half_extent = _as_xy(half_extent, f"obstacle {i} half_extent")
        radius = float(radius)
        if not (radius >= 0.0 and math.isfinite(radius)):
            raise ValueError(f"obstacle {i} radius must be finite and >= 0, got {radius}")
        starts[i] = point - half_extent
        ends[i] = point + half_extent
        radii[i] = radius
    return _grown(Capsules(starts, ends, radii), grow)


def _obstacle_tuples_as_arrays(obstacles) -> Optional[Capsules]:
    """:func:`obstacle_arrays` of a sequence of ``(point_xy, radius, half_extent_xy)``
    converted all at once (the same values: the same subtractions and additions, element
    for element), or None when any is not a well-formed obstacle (then the loop checks
    each in turn and says which)."""
    n = len(obstacles)
    if n == 0 or not all(isinstance(o, tuple) and len(o) == 3 for o in obstacles):
        return None
    try:
        points = np.array([o[0] for o in obstacles], dtype=float)
        radii = np.array([o[1] for o in obstacles], dtype=float)
        half = np.array([o[2] for o in obstacles], dtype=float)
    except (TypeError, ValueError):
        return None
    if points.shape != (n, 2) or half.shape != (n, 2) or radii.shape != (n,):
        return None
    if not (np.isfinite(points).all() and np.isfinite(half).all()):
        return None
    if not (np.isfinite(radii).all() and (radii >= 0.0).all()):
        return None
    return Capsules(points - half, points + half, radii)


def _grown(capsules: Capsules, grow) -> Capsules:
    if grow is None:
        return capsules
    n = len(capsules.radii)
    try:
        grow_arr = np.broadcast_to(np.asarray(grow, dtype=float), (n,))
    except ValueError:
        raise ValueError(
            f"grow must be a scalar or one value per obstacle ({n}), "
            f"got {np.asarray(grow).tolist()}"
        ) from None
    if np.any(~np.isfinite(grow_arr)) or np.any(grow_arr < 0.0):
        raise ValueError(f"grow must be finite and >= 0, got {np.asarray(grow).tolist()}")
    return Capsules(capsules.starts, capsules.ends, capsules.radii + grow_arr)


# --------------------------------------------------------------------------- distances


def point_segment_distance(p, a, b) -> float:
    """Distance from point ``p`` to the closed segment ``a``-``b`` (a == b allowed)."""
    p, a, b = (np.asarray(v, dtype=float) for v in (p, a, b))
    return float(point_segments_distance(p[None, :], a[None, :], b[None, :])[0])


def closest_points_on_segments(P, A, B) -> np.ndarray:
    """Closest points of closed segments ``A``-``B`` to points ``P``, broadcast over the
    leading axes (each ``(..., 2)``)."""
    P, A, B = (np.asarray(v, dtype=float) for v in (P, A, B))
    d = B - A
    dd = np.einsum("...i,...i->...", d, d)
    t = np.einsum("...i,...i->...", P - A, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(dd > 0.0, t / np.where(dd > 0.0, dd, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return A + t[..., None] * d


def point_segments_distance(P, A, B) -> np.ndarray:
    """Distances from points ``P`` to closed segments ``A``-``B``, broadcast over the
    leading axes (each ``(..., 2)``): rows of pairs (n x 2 each), or all pairs with
    ``P[:, None]`` against ``A[None], B[None]`` (an m x n matrix). The one
    point-to-segment distance of the project."""
    P = np.asarray(P, dtype=float)
    return np.linalg.norm(P - closest_points_on_segments(P, A, B), axis=-1)


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _segments_intersect(p, q, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Closed intersection test of segment p-q with each segment A[i]-B[i] (touching counts)."""
    r = q - p
    if r[0] == 0.0 and r[1] == 0.0:  # p-q is a point
        return point_segments_distance(np.broadcast_to(p, A.shape), A, B) == 0.0
    s = B - A
    d1 = _cross(r, A - p)
    d2 = _cross(r, B - p)
    d3 = _cross(s, p - A)
    d4 = _cross(s, q - A)
    proper = (d1 * d2 <= 0.0) & (d3 * d4 <= 0.0)
    # Collinear case: all four orientations zero; then overlap of the projections decides.
    collinear = (d1 == 0.0) & (d2 == 0.0)
    if np.any(collinear):
        lo = np.minimum(p, q)
        hi = np.maximum(p, q)
        lo2 = np.minimum(A, B)
        hi2 = np.maximum(A, B)
        overlap = np.all((lo <= hi2) & (lo2 <= hi), axis=-1)
        proper = np.where(collinear, overlap, proper)
    return proper


def segment_segment_distance(a, b, c, d) -> float:
    """Distance between the closed segments ``a``-``b`` and ``c``-``d``."""
    a, b, c, d = (np.asarray(v, dtype=float) for v in (a, b, c, d))
    return float(_segment_segments_distance(a, b, c[None, :], d[None, :])[0])


def _segment_segments_distance(p, q, A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Distance from segment p-q to each segment A[i]-B[i]."""
    n = A.shape[0]
    P = np.broadcast_to(p, (n, 2))
    Q = np.broadcast_to(q, (n, 2))
    dist = np.minimum.reduce(
        [
            point_segments_distance(P, A, B),
            point_segments_distance(Q, A, B),
            point_segments_distance(A, P, Q),
            point_segments_distance(B, P, Q),
        ]
    )
    return np.where(_segments_intersect(p, q, A, B), 0.0, dist)


def segment_intersects_circle(a, b, center, radius: float) -> bool:
    """Whether the closed segment ``a``-``b`` passes strictly within ``radius`` of ``center``."""
    return point_segment_distance(center, a, b) < float(radius)


def point_in_obstacle(p, obstacle: Obstacle, margin: float = 0.0) -> bool:
    """Whether point ``p`` lies strictly within ``radius + margin`` of the obstacle's axis."""
    starts, ends, radii = obstacle_arrays([obstacle])
    return point_segment_distance(p, starts[0], ends[0]) < radii[0] + float(margin)


# --------------------------------------------------------------------------- line of sight


def blocking_obstacles(
    p_from, p_to, obstacles: Capsules | Sequence[Obstacle], grow=None
) -> np.ndarray:
    """Boolean mask: which obstacles block the sight line from ``p_from`` to ``p_to``."""
    p = _as_xy(p_from, "p_from")
    q = _as_xy(p_to, "p_to")
    starts, ends, radii = obstacle_arrays(obstacles, grow)
    if len(radii) == 0:
        return np.zeros(0, dtype=bool)
    dist = _segment_segments_distance(p, q, starts, ends)
    hits = _segments_intersect(p, q, starts, ends)
    return np.where(radii > 0.0, dist < radii, hits)


def line_of_sight(
    p_from,
    p_to,
    obstacles: Capsules | Sequence[Obstacle],
    skip: Iterable[int] = (),
    grow=None,
) -> bool:
    """Whether ``p_to`` is visible from ``p_from`` (no obstacle blocks the segment).

    ``obstacles``: capsules ``(point_xy, radius, half_extent_xy)`` or a :class:`Capsules`.
    ``skip`` lists indices of obstacles to ignore (e.g. the target landmark itself, whose
    own point lies inside or on it).
    """
    mask = blocking_obstacles(p_from, p_to, obstacles, grow)
    for i in skip:
        mask[i] = False
    return not bool(np.any(mask))


# --------------------------------------------------------------------------- swept disc


def _ray_disc(p: np.ndarray, u: np.ndarray, c: np.ndarray, R: float) -> float:
    """First t >= 0 with |p + t u - c| = R (u unit); 0 if already inside and moving in."""
    m = p - c
    bq = float(m @ u)
    cq = float(m @ m) - R * R
    if cq <= 0.0:  # inside or touching
        return 0.0 if bq < 0.0 else math.inf
    if bq >= 0.0:
        return math.inf
    disc = bq * bq - cq
    if disc < 0.0:
        return math.inf
    return cq / (-bq + math.sqrt(disc))


def _ray_rectangle(p: np.ndarray, u: np.ndarray, a: np.ndarray, b: np.ndarray, R: float) -> float:
    """First t >= 0 at which p + t u enters the rectangle {s in [0, L], |w| <= R} around a-b."""
    d = b - a
    L = float(math.hypot(d[0], d[1]))
    if L <= _TINY or R <= 0.0:
        return math.inf
    e = d / L
    n = np.array([-e[1], e[0]])
    ps, pw = float((p - a) @ e), float((p - a) @ n)
    us, uw = float(u @ e), float(u @ n)
    if 0.0 < ps < L and abs(pw) < R:  # inside: only moving towards the axis collides
        return 0.0 if (pw * uw < 0.0 or pw == 0.0) else math.inf
    lo, hi = -math.inf, math.inf
    for pos, vel, a_lo, a_hi in ((ps, us, 0.0, L), (pw, uw, -R, R)):
        if abs(vel) < _TINY:
            if not (a_lo <= pos <= a_hi):
                return math.inf
            continue
        t1, t2 = (a_lo - pos) / vel, (a_hi - pos) / vel
        if t1 > t2:
            t1, t2 = t2, t1
        lo, hi = max(lo, t1), min(hi, t2)
    if lo > hi or hi <= 0.0:
        return math.inf
    return max(lo, 0.0)


def disc_capsule_contact(start_xy, direction_xy, disc_radius: float, obstacle: Obstacle) -> float:
    """Distance a disc can travel along a unit direction before touching one capsule.

    Returns ``inf`` if it never touches, 0 if it already overlaps and moves inwards.
    """
    p = _as_xy(start_xy, "start_xy")
    u = _unit(direction_xy)
    starts, ends, radii = obstacle_arrays([obstacle])
    return _disc_capsule_contact(p, u, float(disc_radius), starts[0], ends[0], float(radii[0]))


def _disc_capsule_contact(p, u, rho, a, b, r) -> float:
    R = r + rho
    t = min(_ray_disc(p, u, a, R), _ray_disc(p, u, b, R))
    return min(t, _ray_rectangle(p, u, a, b, R))


def _unit(direction_xy) -> np.ndarray:
    u = _as_xy(direction_xy, "direction_xy")
    norm = math.hypot(u[0], u[1])
    if norm <= _TINY:
        raise ValueError(f"direction must be non-zero, got {u.tolist()}")
    return u / norm


def swept_disc_contact_distance(
    start_xy,
    direction_xy,
    disc_radius: float,
    obstacles: Capsules | Sequence[Obstacle] = (),
    bounds=None,
    other_discs: Sequence = (),
) -> float:
    """How far a disc can slide from ``start_xy`` along ``direction_xy`` before contact.

    Parameters
    ----------
    start_xy : (2,) centre of the moving disc.
    direction_xy : (2,) direction of motion (normalised here).
    disc_radius : radius of the moving disc, m.
    obstacles : capsules ``(point_xy, radius, half_extent_xy)``.
    bounds : optional ``(xmin, ymin, xmax, ymax)``; the disc must stay inside.
    other_discs : ``(center_xy, radius)`` of other discs (e.g. other robots).

    Returns
    -------
    float : distance (m) to the first contact, ``inf`` if nothing is ever hit.
    """
    p = _as_xy(start_xy, "start_xy")
    u = _unit(direction_xy)
    rho = float(disc_radius)
    if not (rho >= 0.0):
        raise ValueError(f"disc_radius must be >= 0, got {disc_radius}")
    best = math.inf
    starts, ends, radii = obstacle_arrays(obstacles)
    for a, b, r in zip(starts, ends, radii):
        best = min(best, _disc_capsule_contact(p, u, rho, a, b, float(r)))
    for center, radius in other_discs:
        c = _as_xy(center, "other disc centre")
        best = min(best, _ray_disc(p, u, c, rho + float(radius)))
    if bounds is not None:
        xmin, ymin, xmax, ymax = (float(v) for v in bounds)
        for pos, vel, lo, hi in (
            (p[0], u[0], xmin + rho, xmax - rho),
            (p[1], u[1], ymin + rho, ymax - rho),
        ):
            if vel > _TINY:
                best = min(best, max((hi - pos) / vel, 0.0))
            elif vel < -_TINY:
                best = min(best, max((lo - pos) / vel, 0.0))
    return best


# --------------------------------------------------------------------------- shadows


def capsule_polygon(obstacle: Obstacle, grow: float = 0.0, quad_segs: int = 64):
    """The obstacle as a shapely geometry (a polygon; a LineString for a bare segment)."""
    starts, ends, radii = obstacle_arrays([obstacle], grow)
    a, b, r = starts[0], ends[0], float(radii[0])
    if np.allclose(a, b, rtol=0.0, atol=_TINY):
        return Point(a).buffer(r, quad_segs=quad_segs) if r > 0.0 else Point(a)
    line = shapely.LineString([a, b])
    return line.buffer(r, quad_segs=quad_segs) if r > 0.0 else line


def bounds_polygon(bounds) -> Polygon:
    """``(xmin, ymin, xmax, ymax)`` as a shapely box."""
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    return box(xmin, ymin, xmax, ymax)
