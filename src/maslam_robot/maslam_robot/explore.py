"""Exploration of MASLAM robots: coverage maps, safe moves, greedy next command (paper 3.4).

Pure numpy/shapely; the slam_robot node calls this once per turn.

Frames
------
Everything here is in the robot's *own frame*: origin at the robot's start, axes
world-aligned (compass assumption), so frames of two robots differ by a translation
only. A piece received from robot b is moved into the own frame with
:func:`translate` by the own estimate of b's origin: ``p_own = O_b + p_b``.

Model
-----
- Coverage (the paper's "map of the area it had measured", figure 11): the union of
  *seen areas*, kept as polygons per *source* robot, the robot that saw a piece first
  hand. Own views are source = own id; relayed pieces keep their original source.
  Only what is new travels (versions, :meth:`Coverage.pieces_for`), and a piece is
  never sent back to its source (the paper's fix against error ping-pong through the
  relative origins). Geometry is simplified, so a map's size is O(perimeter).
- Seen area at a step (figure 12, :func:`seen_area`): the sensor disc minus the
  shadows of the *known* obstacles, each grown by ``n_sigma`` stds of its position
  (largest eigenvalue of its 2x2 covariance), so the robot never believes it saw
  behind an obstacle.
- Safe move (the paper's tentativeMove, :func:`is_move_safe`): the disc swept by the
  robot along the move, the move lengthened by one std of overshoot
  (``s_f * distance``), the disc radius the robot radius plus one std of the robot's
  own position, must not touch any known obstacle grown by one std of its position,
  nor leave the walls (``bounds``, known in the own frame).
- Command (:func:`choose_command`): greedy. For candidate headings, the new area the
  seen area at the end of a (safe) move would add to the coverage, minus a penalty
  proportional to the turn (a turn costs heading error and a round). MOVE when the
  current heading wins, else TURN towards the winner (the next turn then MOVEs).
  With nothing new nearby: down a grid distance field towards the nearest uncovered
  region reachable through free space (:func:`frontier_field`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from . import models
from .visibility import obstacle_arrays, polygonal, visibility_polygons

__all__ = [
    "Coverage",
    "PackedPieces",
    "serialise_pieces",
    "deserialise_pieces",
    "translate",
    "position_sigma",
    "seen_area",
    "seen_areas",
    "free_distance",
    "max_safe_distance",
    "is_move_safe",
    "choose_command",
    "coverage_fraction",
    "frontier_field",
    "FrontierField",
]

Piece = Tuple[int, BaseGeometry]  # (source robot id, geometry)


# --------------------------------------------------------------------------- coverage


def _overlay(op, a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    """``op(a, b)``; on a GEOS topology error, again on a 1 micron grid. Views moved
    between frames can have near-coincident edges ("side location conflict")."""
    try:
        return op(a, b)
    except shapely.errors.GEOSException:
        return op(a, b, grid_size=1e-6)


def translate(piece_in_sender: BaseGeometry, sender_origin_in_own) -> BaseGeometry:
    """Move a geometry from a sender's frame into the own frame: ``p_own = O_sender + p``.

    ``sender_origin_in_own``: (2,) the own estimate of the sender's origin.
    """
    offset = np.asarray(sender_origin_in_own, dtype=float).reshape(2)
    return shapely.transform(piece_in_sender, lambda xy: xy + offset)


class Coverage:
    """Area one robot knows is seen, per source robot, in the robot's own frame.

    Each change gets a new local ``version``; the new part it adds is logged as a
    chunk stamped with that version, per source. A requester that last got version
    ``v`` from this robot asks :meth:`pieces_for` ``(requester, v)`` and receives only
    chunks newer than ``v`` (a superset at worst, after log compaction: merging is
    idempotent for the receiver), and never chunks whose source is the requester.

    Parameters
    ----------
    robot_id : int
        Own id (source of own views).
    simplify_tolerance : float
        m, Douglas-Peucker tolerance applied to every stored geometry (bounded size).
    max_chunks : int
        Per source, the change log is compacted beyond this many chunks.
    min_piece_area : float
        m^2, new parts smaller than this are dropped (numerical slivers).
    """

    def __init__(self, robot_id: int, simplify_tolerance: float = 0.02, max_chunks: int = 32,
                 min_piece_area: float = 1e-4, sliver_width: float = 0.0):
        if simplify_tolerance < 0.0 or max_chunks < 2 or min_piece_area < 0.0:
            raise ValueError("need simplify_tolerance >= 0, max_chunks >= 2, min_piece_area >= 0")
        self.robot_id = int(robot_id)
        self.simplify_tolerance = float(simplify_tolerance)
        self.max_chunks = int(max_chunks)
        self.min_piece_area = float(min_piece_area)
        # Pieces received twice through different frames (directly and relayed) differ by
        # the origin estimates' error: their difference is slivers, and a union of such
        # pieces fills with thin holes. Opening new parts and closing unions by
        # sliver_width / 2 keeps the geometry (and its cost) bounded.
        self.sliver_width = float(sliver_width)
        self.version = 0
        self._by_source: Dict[int, BaseGeometry] = {}
        self._chunks: Dict[int, List[Tuple[int, BaseGeometry]]] = {}
        self._received: Dict[int, int] = {}  # sender id -> last sender version merged
        self._union: Optional[BaseGeometry] = Polygon()

    # ---- queries
    def sources(self) -> List[int]:
        return sorted(self._by_source)

    def own(self) -> BaseGeometry:
        """What this robot saw itself."""
        return self.from_source(self.robot_id)

    def from_source(self, source_id: int) -> BaseGeometry:
        return self._by_source.get(int(source_id), Polygon())

    def union(self) -> BaseGeometry:
        """Everything known seen, all sources (cached until the next change)."""
        if self._union is None:
            geoms = list(self._by_source.values())
            self._union = polygonal(shapely.union_all(geoms)) if geoms else Polygon()
        return self._union

    def area(self) -> float:
        return float(self.union().area)

    def received_version(self, sender_id: int) -> int:
        """Sender's version last merged from ``sender_id`` (-1: none): the next ``since_version``."""
        return self._received.get(int(sender_id), -1)

    def n_coordinates(self) -> int:
        """Stored size (vertices of unions and chunk logs), for memory accounting."""
        n = sum(shapely.get_num_coordinates(g) for g in self._by_source.values())
        return int(n + sum(shapely.get_num_coordinates(g) for c in self._chunks.values() for _, g in c))

    # ---- changes
    def _simplify(self, g: BaseGeometry) -> BaseGeometry:
        if self.simplify_tolerance > 0.0:
            g = shapely.simplify(g, self.simplify_tolerance, preserve_topology=True)
        return polygonal(g)

    def add_view(self, source_id: int, geometry: BaseGeometry) -> bool:
        """Add an area seen by ``source_id`` (own frame). True when something new was added."""
        source_id = int(source_id)
        if not geometry.is_valid:  # received pieces can come out of the wire self-touching
            geometry = shapely.make_valid(geometry)
        geometry = polygonal(geometry)
        if geometry.is_empty:
            return False
        old = self._by_source.get(source_id)
        if old is not None and not old.is_valid:
            old = shapely.make_valid(old)
        new_part = polygonal(geometry if old is None else _overlay(shapely.difference, geometry, old))
        if self.sliver_width > 0.0 and old is not None:
            h = self.sliver_width / 2.0
            new_part = polygonal(shapely.buffer(shapely.buffer(new_part, -h, quad_segs=2), h, quad_segs=2))
        if new_part.area < self.min_piece_area:
            return False
        new_part = self._simplify(new_part)
        self.version += 1
        merged = geometry if old is None else _overlay(shapely.union, old, new_part)
        if self.sliver_width > 0.0 and old is not None:
            h = self.sliver_width / 2.0
            merged = polygonal(shapely.buffer(shapely.buffer(merged, h, quad_segs=2), -h, quad_segs=2))
        self._by_source[source_id] = self._simplify(merged)
        log = self._chunks.setdefault(source_id, [])
        log.append((self.version, new_part))
        if len(log) > self.max_chunks:
            # Merge the older half into one chunk stamped with its newest version: a
            # requester older than that gets a little more than new, never less.
            half = len(log) // 2
            merged_old = self._simplify(shapely.union_all([g for _, g in log[:half]]))
            log[:half] = [(log[half - 1][0], merged_old)]
        self._union = None
        return True

    def merge_received(self, source_id: int, geometry_in_own_frame: BaseGeometry, version: int,
                       sender_id: Optional[int] = None) -> bool:
        """Merge a piece that ``sender_id`` (default: ``source_id``) sent at its ``version``.

        The piece must already be in the own frame (:func:`translate`). Pieces whose
        source is this robot are ignored: it knows them first hand, the copy only
        carries the error of the relative origins. Returns True when area was added.
        """
        sender_id = int(source_id if sender_id is None else sender_id)
        self._received[sender_id] = max(self._received.get(sender_id, -1), int(version))
        if int(source_id) == self.robot_id:
            return False
        return self.add_view(source_id, geometry_in_own_frame)

    def pieces_for(self, requester_id: int, since_version: int) -> Tuple[int, List[Piece]]:
        """What is new for ``requester_id`` since it last got ``since_version``.

        Returns ``(version, pieces)``: this coverage's current version (the
        requester's next ``since_version``) and one geometry per source (own frame),
        never for the source ``requester_id``. ``pieces`` is empty when nothing is new.
        """
        requester_id = int(requester_id)
        pieces = []
        for source_id in sorted(self._chunks):
            if source_id == requester_id:
                continue
            new = [g for v, g in self._chunks[source_id] if v > since_version]
            if new:
                g = new[0] if len(new) == 1 else polygonal(shapely.union_all(new))
                if not g.is_empty:
                    pieces.append((source_id, g))
        return self.version, pieces


@dataclass
class PackedPieces:
    """Pieces as flat arrays for a ROS message (CSR layout, as ``shapely.to_ragged_array``).

    - ``coords``: float64 ``[x0, y0, x1, y1, ...]``, all rings' points, rings closed.
    - ``ring_offsets``: int64, n_rings + 1: ring j is points
      ``ring_offsets[j] : ring_offsets[j+1]``.
    - ``polygon_offsets``: int64, n_polygons + 1: polygon k is rings
      ``polygon_offsets[k] : polygon_offsets[k+1]``, exterior first, then holes.
    - ``source_ids``: int64, n_polygons: the source robot of each polygon.
    """

    source_ids: np.ndarray
    polygon_offsets: np.ndarray
    ring_offsets: np.ndarray
    coords: np.ndarray


def serialise_pieces(pieces: Sequence[Piece]) -> PackedPieces:
    """Flatten ``[(source_id, geometry), ...]`` (polygonal geometries) into arrays."""
    polys, sources = [], []
    for source_id, geometry in pieces:
        parts = [p for p in shapely.get_parts(polygonal(geometry)) if not p.is_empty]
        polys.extend(parts)
        sources.extend([int(source_id)] * len(parts))
    if not polys:
        return PackedPieces(np.zeros(0, np.int64), np.zeros(1, np.int64), np.zeros(1, np.int64),
                            np.zeros(0, np.float64))
    _, coords, (ring_offsets, polygon_offsets) = shapely.to_ragged_array(np.array(polys, dtype=object))
    return PackedPieces(np.asarray(sources, dtype=np.int64), np.asarray(polygon_offsets, dtype=np.int64),
                        np.asarray(ring_offsets, dtype=np.int64),
                        np.ascontiguousarray(coords, dtype=np.float64).ravel())


def deserialise_pieces(packed: PackedPieces) -> List[Piece]:
    """Inverse of :func:`serialise_pieces`: one geometry per source, sources in order of appearance.

    Raises ValueError on inconsistent arrays (e.g. a corrupt message).
    """
    sources = np.asarray(packed.source_ids, dtype=np.int64).ravel()
    poly_off = np.asarray(packed.polygon_offsets, dtype=np.int64).ravel()
    ring_off = np.asarray(packed.ring_offsets, dtype=np.int64).ravel()
    coords = np.asarray(packed.coords, dtype=np.float64).ravel()
    if len(sources) == 0:
        return []
    n_pts = len(coords) // 2
    if (len(coords) % 2 or len(poly_off) != len(sources) + 1 or poly_off[0] != 0 or ring_off[0] != 0
            or np.any(np.diff(poly_off) < 1) or np.any(np.diff(ring_off) < 4)
            or poly_off[-1] != len(ring_off) - 1 or ring_off[-1] != n_pts or not np.all(np.isfinite(coords))):
        raise ValueError("inconsistent packed pieces (offsets, sizes or coordinates)")
    polys = shapely.from_ragged_array(shapely.GeometryType.POLYGON, coords.reshape(-1, 2), (ring_off, poly_off))
    out: Dict[int, list] = {}
    for s, p in zip(sources, polys):
        out.setdefault(int(s), []).append(p)
    result = []
    for s, ps in out.items():
        # Repair each polygon first (a hole outside its shell, a bow tie): well-formed
        # arrays can still hold them, and GEOS refuses to overlay invalid input.
        try:
            ps = [p if p.is_valid else polygonal(shapely.make_valid(p)) for p in ps]
            g = ps[0] if len(ps) == 1 else shapely.union_all(ps)  # also merges touching parts
        except shapely.errors.GEOSException as exc:
            raise ValueError(f"coverage polygons of robot {s} cannot be merged ({exc})") from None
        result.append((s, polygonal(shapely.make_valid(g) if not g.is_valid else g)))
    return result


# ---------------------------------------------------------------------- seen area


def position_sigma(cov) -> np.ndarray:
    """sqrt of the largest eigenvalue of 2x2 covariance(s): (2, 2) -> scalar, (n, 2, 2) -> (n,)."""
    C = np.asarray(cov, dtype=float)
    a, b, c = C[..., 0, 0], 0.5 * (C[..., 0, 1] + C[..., 1, 0]), C[..., 1, 1]
    lam = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b**2)
    return np.sqrt(np.maximum(lam, 0.0))


def _sigmas(obstacle_sigmas, n) -> np.ndarray:
    if obstacle_sigmas is None:
        return np.zeros(n)
    s = np.broadcast_to(np.asarray(obstacle_sigmas, dtype=float), (n,)).copy()
    if np.any(~np.isfinite(s)) or np.any(s < 0.0):
        raise ValueError("obstacle sigmas must be finite and >= 0")
    return s


def seen_areas(origins_in_own, sensor_range: float, known_obstacles, obstacle_sigmas, bounds=None,
               n_sigma: float = 2.0, *, circle_segments: int = 64) -> list:
    """:func:`seen_area` for several positions (same obstacles), a list of geometries.

    ``circle_segments``: arc resolution of the obstacles (see
    :func:`~maslam_robot.visibility.visibility_polygons`).
    """
    origins = np.asarray(origins_in_own, dtype=float).reshape(-1, 2)
    A, B, r = obstacle_arrays(known_obstacles)
    grow = n_sigma * _sigmas(obstacle_sigmas, len(r))
    if len(r):
        # Cap the growth so the estimated position stays outside: an obstacle grown
        # over the robot would hide everything, though the robot cannot be inside it.
        AB = B - A
        L2 = np.maximum(np.einsum("ij,ij->i", AB, AB), 1e-300)
        rel = origins[:, None, :] - A[None]
        t = np.clip(np.einsum("mnj,nj->mn", rel, AB) / L2, 0.0, 1.0)
        dist = np.hypot(*(rel - t[..., None] * AB[None]).transpose(2, 0, 1))
        # (cos: just outside the tangent-polygon bulge, so visibility never shrinks it back.)
        limit = dist * math.cos(math.pi / max(2, int(circle_segments))) * (1.0 - 1e-9) - r[None, :]
        grow = np.clip(np.minimum(grow[None, :], limit), 0.0, None)
    return visibility_polygons(origins, sensor_range, (A, B, r), bounds=bounds,
                               grow=grow if len(r) else None, circle_segments=circle_segments)


def seen_area(pose_xy, sensor_range: float, known_obstacles, obstacle_sigmas, bounds=None,
              n_sigma: float = 2.0) -> BaseGeometry:
    """Area the robot may count as seen from ``pose_xy`` (own frame).

    The visibility polygon among ``known_obstacles`` ((point, radius, half_extent) in
    the own frame), each grown by ``n_sigma * obstacle_sigmas[i]`` (m, e.g. from
    :func:`position_sigma` of its covariance), the growth capped so the robot's
    estimated position stays outside; clipped to ``bounds``.
    """
    return seen_areas(np.asarray(pose_xy, dtype=float)[:2], sensor_range, known_obstacles, obstacle_sigmas,
                      bounds, n_sigma)[0]


# --------------------------------------------------------------------- safe moves


def free_distance(start_in_own, headings, clearance: float, obstacles, obstacle_sigmas, bounds=None) -> np.ndarray:
    """How far a disc of radius ``clearance`` can travel from ``start_in_own`` along each heading.

    Distance until the disc first touches an obstacle grown by its sigma
    (``obstacle_sigmas``, m) or a wall of ``bounds``; 0 when it touches already,
    ``inf`` when nothing is in the way. Exact (ray against capsules and box).
    """
    p = np.asarray(start_in_own, dtype=float).reshape(-1)[:2]
    h = np.atleast_1d(np.asarray(headings, dtype=float))
    u = np.stack([np.cos(h), np.sin(h)], axis=-1)  # (m, 2)
    A, B, r = obstacle_arrays(obstacles)
    rho = r + _sigmas(obstacle_sigmas, len(r)) + float(clearance)  # (n,)
    t_free = np.full(len(h), np.inf)
    if len(r):
        best = np.full((len(h), len(r)), np.inf)
        for C in (A, B):  # end circles: |p + t u - C| = rho
            w = C - p
            b = u @ w.T
            c = np.einsum("ij,ij->i", w, w) - rho**2
            disc = b**2 - c[None, :]
            with np.errstate(invalid="ignore"):
                t = b - np.sqrt(disc)
            best = np.where((disc >= 0.0) & (b > 0.0) & (t < best), t, best)
        AB = B - A
        L = np.hypot(AB[:, 0], AB[:, 1])
        seg = L > 0.0
        e = np.where(seg[:, None], AB / np.where(seg, L, 1.0)[:, None], 0.0)
        nrm = np.stack([-e[:, 1], e[:, 0]], axis=-1)
        s0 = np.einsum("ij,ij->i", p - A, nrm)
        un = u @ nrm.T
        for sgn in (1.0, -1.0):  # sides: (x - A) . n = +-rho, within the segment
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (sgn * rho[None, :] - s0[None, :]) / un
            t = np.where(np.isfinite(t), t, -1.0)  # parallel to the side: no crossing
            xs = p[None, None, :] + t[..., None] * u[:, None, :] - A[None]
            proj = np.einsum("mnj,nj->mn", xs, e)
            ok = seg[None, :] & (un != 0.0) & (t >= 0.0) & (proj >= 0.0) & (proj <= L[None, :]) & (t < best)
            best = np.where(ok, t, best)
        # Already touching: no move at all is free.
        AP = p - A
        tt = np.clip(np.einsum("ij,ij->i", AP, AB) / np.maximum(L**2, 1e-300), 0.0, 1.0)
        d0 = np.hypot(*(AP - tt[:, None] * AB).T)
        best[:, d0 <= rho] = 0.0
        t_free = best.min(axis=1)
    if bounds is not None:
        xmin, ymin, xmax, ymax = (float(v) for v in bounds)
        lo = np.array([xmin, ymin]) + clearance
        hi = np.array([xmax, ymax]) - clearance
        if np.any(p < lo) or np.any(p > hi):
            return np.zeros(len(h))
        with np.errstate(divide="ignore"):
            tw = np.where(u > 0, (hi - p) / u, np.where(u < 0, (lo - p) / u, np.inf))
        t_free = np.minimum(t_free, tw.min(axis=1))
    return t_free


def max_safe_distance(pose_in_own, robot_radius: float, overshoot_sigma: float, obstacles, obstacle_sigmas,
                      bounds=None, pose_sigma: float = 0.0, headings=None) -> np.ndarray:
    """Longest commanded move that :func:`is_move_safe` accepts, per heading (default: the pose's)."""
    pose = np.asarray(pose_in_own, dtype=float)
    hs = pose[2] if headings is None else headings
    free = free_distance(pose[:2], hs, float(robot_radius) + float(pose_sigma), obstacles, obstacle_sigmas, bounds)
    return free / (1.0 + float(overshoot_sigma))


def is_move_safe(pose_in_own, distance: float, robot_radius: float, overshoot_sigma: float, obstacles,
                 obstacle_sigmas, bounds=None, pose_sigma: float = 0.0) -> bool:
    """tentativeMove's test: can the robot at ``pose_in_own`` (x, y, phi) MOVE ``distance``?

    The disc of radius ``robot_radius + pose_sigma`` (``pose_sigma``: one std of the
    robot's own position, m) swept from the start along the heading over
    ``distance * (1 + overshoot_sigma)`` (``overshoot_sigma``: the fractional std of
    travel, ``MotionNoise.forward``; one std of overshoot) must not touch any obstacle
    grown by one std of its position (``obstacle_sigmas``, m), nor a wall of
    ``bounds`` = (xmin, ymin, xmax, ymax). All in the own frame.
    """
    if distance < 0.0:
        raise ValueError("a move distance is >= 0")
    pose = np.asarray(pose_in_own, dtype=float)
    free = free_distance(pose[:2], pose[2], float(robot_radius) + float(pose_sigma), obstacles, obstacle_sigmas,
                         bounds)[0]
    length = float(distance) * (1.0 + float(overshoot_sigma))
    # free == 0 means touching at the start: then no move, not even 0, is safe.
    return bool(free > 0.0 and length <= free)


def _clearance(points, obstacles_abr, sigmas, clearance, bounds) -> np.ndarray:
    """Signed gap between discs (radius ``clearance``) at points and grown obstacles / walls."""
    A, B, r = obstacles_abr
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    gap = np.full(len(pts), np.inf)
    if len(r):
        AB = B - A
        L2 = np.maximum(np.einsum("ij,ij->i", AB, AB), 1e-300)
        rel = pts[:, None, :] - A[None]
        t = np.clip(np.einsum("mnj,nj->mn", rel, AB) / L2, 0.0, 1.0)
        d = np.hypot(*(rel - t[..., None] * AB[None]).transpose(2, 0, 1))
        gap = (d - (r + sigmas)[None, :]).min(axis=1)
    if bounds is not None:
        xmin, ymin, xmax, ymax = bounds
        wall = np.minimum.reduce([pts[:, 0] - xmin, xmax - pts[:, 0], pts[:, 1] - ymin, ymax - pts[:, 1]])
        gap = np.minimum(gap, wall)
    return gap - clearance


# ----------------------------------------------------------------------- commands


def choose_command(pose, P_pose, obstacles, obstacle_covs, coverage_union, sensor_range: float,
                   robot_radius: float, motion: models.MotionNoise, bounds, step: float = 1.0,
                   n_headings: int = 16, keep_heading_bonus: float = 0.25, rng: Optional[np.random.Generator] = None,
                   *, seen_n_sigma: float = 2.0, min_step: Optional[float] = None, min_gain: Optional[float] = None,
                   frontier_cells: int = 64, candidate_circle_segments: int = 16,
                   fallback_turn: float = math.pi / 2,
                   escape: bool = True, info: Optional[dict] = None,
                   safety_sigmas: float = 1.0) -> Tuple[int, float]:
    """Next command of a FindAll robot: ``(models.MOVE, metres)`` or ``(models.TURN, radians)``.

    Parameters (all in the own frame)
    ----------
    pose : (3,) estimated (x, y, phi).  P_pose : (3, 3) its covariance.
    obstacles : known obstacles, (point, radius, half_extent) each, estimated.
    obstacle_covs : (n, 2, 2) covariances of the obstacles' points, or None.
    coverage_union : geometry already seen (e.g. ``Coverage.union()``).
    sensor_range, robot_radius : m.  motion : the robot's fractional motion noise.
    bounds : (xmin, ymin, xmax, ymax) walls, or None.
    step : longest move, m.  n_headings : candidate headings, evenly spaced from phi.
    keep_heading_bonus : penalty of turning, as a fraction of ``2 * sensor_range * step``
        (the area a step into unseen land adds) per pi radians of turn.
    rng : only to break exact ties and pick the fallback turn's sign; None: deterministic.
    seen_n_sigma : obstacles grown by this many stds when predicting the seen area.
    min_step : shortest useful move (default ``0.1 * step``); shorter safe moves do not count.
    min_gain : m^2, least new area that counts (default 10 % of ``2 * range * step``).
    frontier_cells : grid cells along the longer side of ``bounds`` for the frontier field
        (:func:`frontier_field`) used when no heading adds ``min_gain``.
    candidate_circle_segments : arc resolution when predicting the candidates' seen areas.
    fallback_turn : rad, turn when nothing is safe or nothing is left to explore.
    escape : when the (inflated) robot already touches something, so that no move is
        safe by the rule, take the move that gains most clearance among those safe
        for the nominal geometry (no sigmas) instead of turning forever.
    info : optional dict, filled with diagnostics (gains, scores, reason).
    safety_sigmas : margins in standard deviations (pose, overshoot, obstacles); the
        paper's tentativeMove uses 1.

    Every MOVE returned is safe by :func:`is_move_safe` with
    ``overshoot_sigma = motion.forward`` and ``pose_sigma`` = :func:`position_sigma` of
    ``P_pose[:2, :2]`` (one std everywhere), except escape moves (see above).
    """
    pose = np.asarray(pose, dtype=float).reshape(3)
    x, y, phi = pose
    if not (step > 0.0 and n_headings >= 1 and sensor_range > 0.0 and robot_radius >= 0.0):
        raise ValueError("need step > 0, n_headings >= 1, sensor_range > 0, robot_radius >= 0")
    A, B, r = obstacle_arrays(obstacles)
    n_obs = len(r)
    if obstacle_covs is None or n_obs == 0:
        sig = np.zeros(n_obs)
    else:
        sig = position_sigma(np.asarray(obstacle_covs, dtype=float).reshape(n_obs, 2, 2))
    pose_sigma = safety_sigmas * float(position_sigma(np.asarray(P_pose, dtype=float)[:2, :2]))
    s_f = safety_sigmas * float(motion.forward)
    sig_seen = sig
    sig = safety_sigmas * sig  # margins of the safety checks below
    a_ref = 2.0 * sensor_range * step
    min_step = 0.1 * step if min_step is None else float(min_step)
    min_gain = 0.1 * a_ref if min_gain is None else float(min_gain)
    info = {} if info is None else info
    caps = (A, B, r)

    # Candidates ordered by preference on ties: current heading, then small turns, CCW first.
    k = np.arange(n_headings)
    dphi = np.array([models.wrap_angle(2.0 * math.pi * kk / n_headings) for kk in k])
    order = np.lexsort((dphi < 0, np.abs(dphi)))
    dphi = dphi[order]
    headings = phi + dphi
    u = np.stack([np.cos(headings), np.sin(headings)], axis=-1)

    free = free_distance((x, y), headings, robot_radius + pose_sigma, caps, sig, bounds)
    # (1 - 1e-9): stay clear of the boundary against float round-off in the re-check.
    dist = np.minimum(step, free / (1.0 + s_f) * (1.0 - 1e-9))
    safe = dist >= min_step
    info.update(headings=headings, distances=dist, safe=safe, pose_sigma=pose_sigma)

    def turn_or_move(i: int, distance: float) -> Tuple[int, float]:
        return (models.MOVE, float(distance)) if i == 0 else (models.TURN, float(dphi[i]))

    def signed(angle: float) -> float:
        return angle if rng is None or rng.random() < 0.5 else -angle

    if not np.any(safe):
        if escape and free.max() <= 0.0:
            # Inflated robot touches something already: get out along the nominal geometry.
            nominal_free = free_distance((x, y), headings, robot_radius, caps, np.zeros(n_obs), bounds)
            d_esc = np.minimum(step, nominal_free / (1.0 + s_f) * (1.0 - 1e-9))
            ends = np.array([x, y]) + d_esc[:, None] * u
            gain = _clearance(ends, caps, sig, robot_radius + pose_sigma, bounds) \
                - _clearance([(x, y)], caps, sig, robot_radius + pose_sigma, bounds)[0]
            ok = (d_esc >= min_step) & (gain > 0.0)
            if np.any(ok):
                g = np.where(ok, gain, -np.inf)
                i = 0 if ok[0] and g[0] >= 0.9 * g.max() else int(np.argmax(g))
                info["reason"] = "escape"
                return turn_or_move(i, d_esc[i])
        info["reason"] = "nothing safe"
        return models.TURN, signed(float(fallback_turn))

    # New area the seen area at each safe end point would add.
    idx = np.flatnonzero(safe)
    ends = np.array([x, y]) + dist[idx, None] * u[idx]
    # Predictions only: coarser arcs (still circumscribed, so never over-optimistic).
    views = seen_areas(ends, sensor_range, caps, sig_seen, bounds, n_sigma=seen_n_sigma,
                       circle_segments=candidate_circle_segments)
    cov = polygonal(coverage_union) if coverage_union is not None else Polygon()
    views_arr = np.array(views, dtype=object)
    if cov.is_empty:
        new_area = shapely.area(views_arr)
    else:
        # The coverage clipped around each view: differences with far fewer vertices.
        # (intersection with a box, not clip_by_rect: GEOS's clip can emit 3-point rings)
        boxes = shapely.box(ends[:, 0] - sensor_range, ends[:, 1] - sensor_range,
                            ends[:, 0] + sensor_range, ends[:, 1] + sensor_range)
        near_cov = shapely.intersection(cov, boxes)
        new_area = shapely.area(shapely.difference(views_arr, near_cov))
    gain = np.full(n_headings, -np.inf)
    gain[idx] = new_area
    penalty = keep_heading_bonus * a_ref * np.abs(dphi) / math.pi
    score = np.where(safe & (gain >= min_gain), gain - penalty, -np.inf)
    info.update(gains=gain, scores=score)
    if np.isfinite(score).any():
        top = score.max()
        near = np.flatnonzero(score >= top - 1e-9 * a_ref)  # ties: keep order of preference
        i = int(near[0] if rng is None else rng.choice(near))
        info["reason"] = "greedy"
        return turn_or_move(i, dist[i])

    # Nothing new nearby: descend the distance-to-frontier field (no local minima,
    # unlike heading straight for a target through clutter).
    field = None
    if bounds is not None:
        # Same clearance as the safety test, else the field leads through gaps no
        # safe move can pass and the robot dithers in front of them.
        field = frontier_field(coverage_union, caps, sig, bounds, robot_radius + pose_sigma, seen_n_sigma * sig_seen,
                               max_cells=frontier_cells)
    if field is None:
        info["reason"] = "explored"
        return models.TURN, signed(float(fallback_turn))
    d_end = np.where(safe, field.distance_at(np.array([x, y]) + dist[:, None] * u), np.inf)
    info.update(frontier_distances=d_end)
    if not np.isfinite(d_end).any():
        info["reason"] = "frontier unreachable"
        return models.TURN, signed(float(fallback_turn))
    best = d_end.min()
    i = 0 if d_end[0] <= best + field.cell else int(np.argmin(d_end))  # keep heading if about as good
    info["reason"] = "frontier"
    return turn_or_move(i, dist[i])


@dataclass
class FrontierField:
    """Grid distance (m, 8-connected steps) through free cells to the nearest uncovered cell."""

    origin: np.ndarray  # (2,) lower-left corner of the grid
    cell: float  # m, cell size
    distance: np.ndarray  # (ny, nx), inf where unreachable or not free

    def distance_at(self, points) -> np.ndarray:
        """Least distance over the 4 cells around each point (inf outside the grid)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        ny, nx = self.distance.shape
        g = (pts - self.origin) / self.cell - 0.5
        i0 = np.floor(g).astype(int)
        out = np.full(len(pts), np.inf)
        for di in (0, 1):
            for dj in (0, 1):
                ix, iy = i0[:, 0] + di, i0[:, 1] + dj
                ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
                vals = np.full(len(pts), np.inf)
                vals[ok] = self.distance[iy[ok], ix[ok]]
                out = np.minimum(out, vals)
        return out


def _raster_capsules(cx, cy, A, B, radii_sets) -> list:
    """Grid masks (len(cy), len(cx)) of cell centres within ``radii`` of segments A-B.

    ``radii_sets``: list of (n,) radius arrays, one mask each (one distance pass). One
    small bounding-box window per obstacle: cheap for many cells and obstacles.
    """
    masks = [np.zeros((len(cy), len(cx)), dtype=bool) for _ in radii_sets]
    reach = np.max(np.stack(radii_sets), axis=0) if len(radii_sets) else np.zeros(len(A))
    for k, (a, b) in enumerate(zip(A, B)):
        lo = np.minimum(a, b) - reach[k]
        hi = np.maximum(a, b) + reach[k]
        i0, i1 = np.searchsorted(cx, lo[0]), np.searchsorted(cx, hi[0], side="right")
        j0, j1 = np.searchsorted(cy, lo[1]), np.searchsorted(cy, hi[1], side="right")
        if i0 >= i1 or j0 >= j1:
            continue
        px = cx[i0:i1][None, :] - a[0]
        py = cy[j0:j1][:, None] - a[1]
        ab = b - a
        L2 = float(ab @ ab)
        t = np.clip((px * ab[0] + py * ab[1]) / L2, 0.0, 1.0) if L2 > 0.0 else 0.0
        dx, dy = px - t * ab[0], py - t * ab[1]
        d2 = dx * dx + dy * dy
        for mask, radii in zip(masks, radii_sets):
            mask[j0:j1, i0:i1] |= d2 <= radii[k] * radii[k]
    return masks


def frontier_field(coverage_union, obstacles, obstacle_sigmas, bounds, robot_radius: float, seen_grow=0.0,
                   max_cells: int = 64) -> Optional[FrontierField]:
    """Distance field to the frontier on a grid over ``bounds`` (own frame); None if all is covered.

    Free cells: centre farther than ``robot_radius`` from every obstacle grown by its
    sigma and from the walls. Targets: free cells around whose centre two points 15 %
    of a cell off along the diagonals are uncovered (so thin coverage slivers do not
    count) and which lie
    farther than ``seen_grow`` (the seen-area growth) + half a cell from every
    obstacle, so that they can be seen at all.
    """
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    size = max(xmax - xmin, ymax - ymin)
    cell = size / max_cells
    nx, ny = max(1, int(math.ceil((xmax - xmin) / cell))), max(1, int(math.ceil((ymax - ymin) / cell)))
    cx = xmin + (np.arange(nx) + 0.5) * cell
    cy = ymin + (np.arange(ny) + 0.5) * cell
    A, B, r = obstacle_arrays(obstacles)
    sig = _sigmas(obstacle_sigmas, len(r))
    free = np.ones((ny, nx), dtype=bool)
    free[:, (cx - xmin <= robot_radius) | (xmax - cx <= robot_radius)] = False
    free[(cy - ymin <= robot_radius) | (ymax - cy <= robot_radius), :] = False
    seen_grow = np.broadcast_to(np.asarray(seen_grow, dtype=float), r.shape)
    blocked, unseeable = _raster_capsules(cx, cy, A, B, [r + sig + robot_radius, r + seen_grow + 0.5 * cell])
    free &= ~blocked
    target = free & ~unseeable
    target = target.ravel()
    X, Y = np.meshgrid(cx, cy)
    pts = np.stack([X.ravel(), Y.ravel()], axis=-1)
    cov = polygonal(coverage_union) if coverage_union is not None else Polygon()
    if not cov.is_empty and target.any():
        shapely.prepare(cov)
        idx = np.flatnonzero(target)
        unc = np.ones(len(idx), dtype=bool)
        # Two points off the centre along both diagonals: any sliver thinner than
        # ~eps (simplification, rounding) around the centre contains at most one.
        eps = 0.15 * cell
        for dx, dy in ((eps, eps), (-eps, eps)):
            unc &= ~shapely.contains_xy(cov, pts[idx, 0] + dx, pts[idx, 1] + dy)
        target[idx] = unc
    if not target.any():
        return None
    front = target.reshape(ny, nx)
    D = np.full((ny, nx), np.inf)
    D[front] = 0.0
    k = 0
    while front.any():  # breadth-first wave from the targets through free cells
        k += 1
        grown = front.copy()
        grown[1:, :] |= front[:-1, :]
        grown[:-1, :] |= front[1:, :]
        grown[:, 1:] |= grown[:, :-1].copy()
        grown[:, :-1] |= grown[:, 1:].copy()
        front = grown & free & np.isinf(D)
        D[front] = k * cell
    return FrontierField(np.array([xmin, ymin]), cell, D)


def coverage_fraction(union: BaseGeometry, free_area_geometry: BaseGeometry) -> float:
    """Fraction of ``free_area_geometry`` covered by ``union`` (0 when the free area is empty)."""
    free = polygonal(free_area_geometry)
    if free.is_empty or free.area <= 0.0:
        return 0.0
    return float(shapely.intersection(polygonal(union), free).area / free.area)
