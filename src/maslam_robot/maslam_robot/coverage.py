"""Coverage: the area a robot knows is seen, per source robot, and its wire format (paper 3.4).

Pure numpy/shapely. Everything is in the robot's *own frame*: origin at the robot's
start, axes world-aligned (compass assumption), so frames of two robots differ by a
translation only. A piece received from robot b is moved into the own frame with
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
- Wire format (:class:`PackedPieces`): flat CSR arrays, the layout of
  ``maslam_msgs_py/msg/Coverage``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, Iterator, List, Optional, Sequence, Tuple

import numpy as np
import shapely
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from .geometry import obstacle_arrays, point_segments_distance
from .safety import checked_sigmas
from .visibility import polygonal, reaching, visibility_polygons

__all__ = [
    "Coverage",
    "ReceivedReplies",
    "PackedPieces",
    "Piece",
    "serialise_pieces",
    "deserialise_pieces",
    "translate",
    "transform_se2",
    "seen_area",
    "seen_areas",
    "coverage_fraction",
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


def _union_all(geoms: list) -> BaseGeometry:
    """``union_all(geoms)``, polygonal; on a GEOS topology error, on a 1 micron grid."""
    try:
        return polygonal(shapely.union_all(geoms))
    except shapely.errors.GEOSException:
        return polygonal(shapely.union_all(geoms, grid_size=1e-6))


def _buffer_twice(g: BaseGeometry, first: float, second: float) -> BaseGeometry:
    """``buffer(buffer(g, first), second)``, polygonal: a morphological opening
    (first < 0) or closing (first > 0). Two segments per quarter circle are enough:
    the distances are a sliver's width, a few centimetres."""
    return polygonal(shapely.buffer(shapely.buffer(g, first, quad_segs=2), second, quad_segs=2))


def translate(piece_in_sender: BaseGeometry, sender_origin_in_own) -> BaseGeometry:
    """Move a geometry from a sender's frame into the own frame: ``p_own = O_sender + p``.

    ``sender_origin_in_own``: (2,) the own estimate of the sender's origin.
    """
    offset = np.asarray(sender_origin_in_own, dtype=float).reshape(2)
    return shapely.transform(piece_in_sender, lambda xy: xy + offset)


def transform_se2(piece_in_sender: BaseGeometry, sender_frame_in_own) -> BaseGeometry:
    """Move a geometry from a sender's frame into the own frame when the frames differ by
    a rotation too (no compass, issue 11): ``p_own = R(theta) p + t`` for the own
    estimate ``(t_x, t_y, theta)`` of the sender's frame (:mod:`maslam_robot.se2`).
    Not yet used by the exchange (sharing without a compass is not built)."""
    tx, ty, theta = (float(v) for v in np.asarray(sender_frame_in_own, dtype=float).reshape(3))
    c, s = math.cos(theta), math.sin(theta)
    M = np.array([[c, s], [-s, c]])  # row vectors: p R^T
    return shapely.transform(piece_in_sender, lambda xy: xy @ M + np.array([tx, ty]))


class ReceivedReplies:
    """What a coverage keeps of the replies it merged, whatever its pieces are (polygons
    here, cells in :mod:`maslam_robot.coverage_grid`): each sender's version last merged
    and, for ``merge_received_together``, the pieces of each source not merged yet."""

    robot_id: int

    def _init_received(self) -> None:
        self._received: Dict[int, int] = {}  # sender id -> last sender version merged
        self._held_back: Dict[int, list] = {}  # source id -> pieces not merged yet

    def received_version(self, sender_id: int) -> int:
        """Sender's version last merged from ``sender_id``
        (-1: none): the next ``since_version``."""
        return self._received.get(int(sender_id), -1)

    def _note_received(self, sender_id: int, version: int) -> None:
        self._received[sender_id] = max(self._received.get(sender_id, -1), int(version))

    def _hold_back(self, received) -> None:
        """Note every sender's version of ``received`` (``(sender_id, version, [(source_id,
        piece), ...])``) and keep the pieces of other sources than this robot."""
        for sender_id, version, pieces in received:
            self._note_received(int(sender_id), version)
            for source_id, piece in pieces:
                if int(source_id) != self.robot_id:
                    self._held_back.setdefault(int(source_id), []).append(piece)

    def _take_held_back(self, now) -> Iterator[Tuple[int, list]]:
        """``(source, its pieces held back)`` in source order, taken out; ``now``: only
        those sources (None: all)."""
        for source_id in sorted(self._held_back):
            if now is None or source_id in now:
                yield source_id, self._held_back.pop(source_id)


class Coverage(ReceivedReplies):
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

    def __init__(
        self,
        robot_id: int,
        simplify_tolerance: float = 0.02,
        max_chunks: int = 32,
        min_piece_area: float = 1e-4,
        sliver_width: float = 0.0,
        local_merge: bool = False,
    ):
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
        # sharing lean (issue 14): a source's whole area is closed and simplified only
        # when it has grown by half since the last time (see add_view); off, every change
        self.local_merge = bool(local_merge)
        self._tidy_size: Dict[int, int] = {}  # source -> vertices after its last tidy-up
        self.version = 0
        self._by_source: Dict[int, BaseGeometry] = {}
        self._chunks: Dict[int, List[Tuple[int, BaseGeometry]]] = {}
        self._init_received()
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

    def planning_view(self) -> BaseGeometry:
        """What the decision reads (:func:`maslam_robot.exploration.choose_command`): the
        union of all sources."""
        return self.union()

    def nbytes(self) -> int:
        """Stored size in bytes (16 per vertex), for memory accounting."""
        return 16 * self.n_coordinates()

    @staticmethod
    def serialise(pieces: Sequence[Piece]) -> "PackedPieces":
        """:func:`serialise_pieces` (the wire format of :meth:`pieces_for`'s pieces)."""
        return serialise_pieces(pieces)

    @staticmethod
    def decode(packed: "PackedPieces", origin_in_own=None, frame=None) -> List[Piece]:
        """Received pieces moved into the own frame: :func:`deserialise_pieces`, then
        :func:`translate` by ``origin_in_own`` (or :func:`transform_se2` by ``frame``)."""
        pieces = deserialise_pieces(packed)
        if frame is not None:
            return [(source, transform_se2(g, frame)) for source, g in pieces]
        if origin_in_own is None:
            return pieces
        return [(source, translate(g, origin_in_own)) for source, g in pieces]

    def n_coordinates(self) -> int:
        """Stored size (vertices of unions and chunk logs), for memory accounting."""
        n = sum(shapely.get_num_coordinates(g) for g in self._by_source.values())
        return int(
            n + sum(shapely.get_num_coordinates(g) for c in self._chunks.values() for _, g in c)
        )

    # ---- changes
    def _simplify(self, g: BaseGeometry) -> BaseGeometry:
        if self.simplify_tolerance > 0.0:
            g = shapely.simplify(g, self.simplify_tolerance, preserve_topology=True)
            # Topology-preserving keeps each part valid, not the parts apart: a
            # simplified island can cross the hole it sits in ("nested shells").
            if not g.is_valid:
                g = shapely.make_valid(g)
        return polygonal(g)

    def add_view(self, source_id: int, geometry: BaseGeometry) -> bool:
        """Add an area seen by ``source_id`` (own frame). True when something new was added."""
        source_id = int(source_id)
        if not geometry.is_valid:  # received pieces can come out of the wire self-touching
            geometry = shapely.make_valid(geometry)
        geometry = polygonal(geometry)
        if geometry.is_empty:
            return False
        old = self._by_source.get(source_id)  # valid: stored geometries pass _simplify
        new_part = polygonal(
            geometry if old is None else _overlay(shapely.difference, geometry, old)
        )
        if self.sliver_width > 0.0 and old is not None:
            h = self.sliver_width / 2.0
            new_part = _buffer_twice(new_part, -h, h)  # opening: drops slivers
        if new_part.area < self.min_piece_area:
            return False
        new_part = self._simplify(new_part)
        self.version += 1
        merged = geometry if old is None else _overlay(shapely.union, old, new_part)
        if old is not None and self.local_merge and not self._tidy_due(source_id, merged):
            # The cracks a closing would fill are slivers (less than sliver_width wide):
            # left until the next tidy-up, the new part already simplified.
            self._by_source[source_id] = polygonal(merged)
        else:
            if self.sliver_width > 0.0 and old is not None:
                h = self.sliver_width / 2.0
                merged = _buffer_twice(merged, h, -h)  # closing: fills cracks
            self._by_source[source_id] = self._simplify(merged)
            if self.local_merge:
                self._tidy_size[source_id] = shapely.get_num_coordinates(
                    self._by_source[source_id]
                )
        self._union = None
        log = self._chunks.setdefault(source_id, [])
        log.append((self.version, new_part))
        if len(log) > self.max_chunks:
            # Merge the older half into one chunk stamped with its newest version: a
            # requester older than that gets a little more than new, never less.
            half = len(log) // 2
            merged_old = self._simplify(shapely.union_all([g for _, g in log[:half]]))
            log[:half] = [(log[half - 1][0], merged_old)]
        return True

    def _tidy_due(self, source_id: int, merged: BaseGeometry) -> bool:
        """``local_merge``: is it time to close and simplify the source's whole area
        again? When its vertices have grown by half since the last time: the cost of
        those whole-area steps is then shared by the changes in between, and the
        stored size stays within 1.5 times a tidy one."""
        last = self._tidy_size.get(source_id)
        return last is None or shapely.get_num_coordinates(merged) > 1.5 * max(last, 64)

    def merge_received(
        self,
        source_id: int,
        geometry_in_own_frame: BaseGeometry,
        version: int,
        sender_id: Optional[int] = None,
    ) -> bool:
        """Merge a piece that ``sender_id`` (default: ``source_id``) sent at its ``version``.

        The piece must already be in the own frame (:func:`translate`). Pieces whose
        source is this robot are ignored: it knows them first hand, the copy only
        carries the error of the relative origins. Returns True when area was added.
        """
        self._note_received(int(source_id if sender_id is None else sender_id), version)
        if int(source_id) == self.robot_id:
            return False
        return self.add_view(source_id, geometry_in_own_frame)

    def merge_received_together(self, received, now=None) -> int:
        """Merge a turn's replies at once (``sharing: lean``): ``received`` lists
        ``(sender_id, version, [(source_id, geometry in the own frame), ...])``.

        The pieces of one source, from every reply, are joined in one union and merged by
        one :meth:`add_view` (one difference, one opening, one union with what the source
        had), instead of one per reply and source as :meth:`merge_received` does; pieces
        of this robot are ignored as there. Each sender's version is recorded as by
        :meth:`merge_received`. ``now``: the sources to merge now (None: all); the
        pieces of the others are held back, to be merged with those of a later call
        that takes them. Returns the number of sources that added area."""
        self._hold_back(received)
        added = 0
        for source_id, held in self._take_held_back(now):
            geoms = [g if g.is_valid else shapely.make_valid(g) for g in held]
            g = geoms[0] if len(geoms) == 1 else _union_all(geoms)
            added += self.add_view(source_id, g)
        return added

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
    - ``source_views``: int64, empty or n_polygons: the newest of its source's views the
      polygon's piece holds (-1: not known; grid coverage, ``sharing: lean``:
      :mod:`maslam_robot.coverage_grid`, "Views"); empty from polygon coverage.
    """

    source_ids: np.ndarray
    polygon_offsets: np.ndarray
    ring_offsets: np.ndarray
    coords: np.ndarray
    source_views: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


def serialise_pieces(pieces: Sequence[Piece]) -> PackedPieces:
    """Flatten ``[(source_id, geometry), ...]`` (polygonal geometries) into arrays."""
    polys, sources = [], []
    for source_id, geometry in pieces:
        parts = [p for p in shapely.get_parts(polygonal(geometry)) if not p.is_empty]
        polys.extend(parts)
        sources.extend([int(source_id)] * len(parts))
    if not polys:
        return PackedPieces(
            np.zeros(0, np.int64),
            np.zeros(1, np.int64),
            np.zeros(1, np.int64),
            np.zeros(0, np.float64),
        )
    _, coords, (ring_offsets, polygon_offsets) = shapely.to_ragged_array(
        np.array(polys, dtype=object)
    )
    return PackedPieces(
        np.asarray(sources, dtype=np.int64),
        np.asarray(polygon_offsets, dtype=np.int64),
        np.asarray(ring_offsets, dtype=np.int64),
        np.ascontiguousarray(coords, dtype=np.float64).ravel(),
    )


def deserialise_pieces(packed: PackedPieces) -> List[Piece]:
    """Inverse of :func:`serialise_pieces`: one geometry per source, sources in order of
    appearance.

    Raises ValueError on inconsistent arrays (e.g. a corrupt message).
    """
    sources = np.asarray(packed.source_ids, dtype=np.int64).ravel()
    poly_off = np.asarray(packed.polygon_offsets, dtype=np.int64).ravel()
    ring_off = np.asarray(packed.ring_offsets, dtype=np.int64).ravel()
    coords = np.asarray(packed.coords, dtype=np.float64).ravel()
    if len(sources) == 0:
        return []
    n_pts = len(coords) // 2
    if (
        len(coords) % 2
        or len(poly_off) != len(sources) + 1
        or poly_off[0] != 0
        or ring_off[0] != 0
        or np.any(np.diff(poly_off) < 1)
        or np.any(np.diff(ring_off) < 4)
        or poly_off[-1] != len(ring_off) - 1
        or ring_off[-1] != n_pts
        or not np.all(np.isfinite(coords))
    ):
        raise ValueError("inconsistent packed pieces (offsets, sizes or coordinates)")
    polys = shapely.from_ragged_array(
        shapely.GeometryType.POLYGON, coords.reshape(-1, 2), (ring_off, poly_off)
    )
    out: Dict[int, list] = {}
    s: int | np.int64  # an array element in the first loop, a dict key in the second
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
        result.append((s, polygonal(g)))  # valid: repaired parts, or their union
    return result


# ---------------------------------------------------------------------- seen area


def seen_areas(
    origins_in_own,
    sensor_range: float,
    known_obstacles,
    obstacle_sigmas,
    bounds=None,
    n_sigma: float = 2.0,
    *,
    circle_segments: int = 64,
) -> list:
    """:func:`seen_area` for several positions (same obstacles), a list of geometries.

    ``circle_segments``: arc resolution of the obstacles (see
    :func:`~maslam_robot.visibility.visibility_polygons`).
    """
    origins = np.asarray(origins_in_own, dtype=float).reshape(-1, 2)
    A, B, r = obstacle_arrays(known_obstacles)
    grow = n_sigma * checked_sigmas(obstacle_sigmas, len(r))
    if len(r) and len(origins):
        # Only obstacles that may reach a sensor disc, grown in full (the cap below only
        # shrinks the growth): visibility_polygons would leave out the others anyway.
        near = reaching(origins, float(sensor_range), A, B, r + grow)
        if not near.all():
            A, B, r, grow = A[near], B[near], r[near], grow[near]
    if len(r):
        # Cap the growth so the estimated position stays outside: an obstacle grown
        # over the robot would hide everything, though the robot cannot be inside it.
        dist = point_segments_distance(origins[:, None, :], A[None], B[None])
        # (cos: just outside the tangent-polygon bulge, so visibility never shrinks it back.)
        limit = dist * math.cos(math.pi / max(2, int(circle_segments))) * (1.0 - 1e-9) - r[None, :]
        grow = np.clip(np.minimum(grow[None, :], limit), 0.0, None)
    return visibility_polygons(
        origins,
        sensor_range,
        (A, B, r),
        bounds=bounds,
        grow=grow if len(r) else None,
        circle_segments=circle_segments,
    )


def seen_area(
    pose_xy,
    sensor_range: float,
    known_obstacles,
    obstacle_sigmas,
    bounds=None,
    n_sigma: float = 2.0,
) -> BaseGeometry:
    """Area the robot may count as seen from ``pose_xy`` (own frame).

    The visibility polygon among ``known_obstacles`` ((point, radius, half_extent) in
    the own frame), each grown by ``n_sigma * obstacle_sigmas[i]`` (m, e.g. from
    :func:`position_sigma` of its covariance), the growth capped so the robot's
    estimated position stays outside; clipped to ``bounds``.
    """
    return seen_areas(
        np.asarray(pose_xy, dtype=float)[:2],
        sensor_range,
        known_obstacles,
        obstacle_sigmas,
        bounds,
        n_sigma,
    )[0]


def coverage_fraction(union: BaseGeometry, free_area_geometry: BaseGeometry) -> float:
    """Fraction of ``free_area_geometry`` covered by ``union`` (0 when the free area is empty)."""
    free = polygonal(free_area_geometry)
    if free.is_empty or free.area <= 0.0:
        return 0.0
    return float(shapely.intersection(polygonal(union), free).area / free.area)
