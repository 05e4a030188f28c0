"""Coverage as seen cells of a grid, per source robot (``sharing: lean``, issue 14).

Pure numpy/shapely. The same model and interface as :class:`maslam_robot.coverage.Coverage`
(what a robot knows is seen, per source, in its own frame; versions and change logs per
source; never a piece back to its source), with areas held as *cells* of a square grid
of side ``cell`` m over the own frame instead of polygons. Cell ``(i, j)`` covers
``[i c, (i + 1) c) x [j c, (j + 1) c)``; an area is rasterised by its cells' centres
(a cell is seen when its centre lies in the area).

Why: with polygons every change costs the source's whole area (a difference, an
opening and a union with all it had, and the union of all sources for the decision);
here a change costs the cells of the piece: look-ups and writes in fixed tiles of
``TILE x TILE`` cells (a dict of boolean arrays: memory grows with the area seen, not
with the arena). The decision asks for the uncovered area of its candidate views and
the frontier for covered points (:meth:`GridCoverage.uncovered_areas`,
:meth:`GridCoverage.covers_xy`), never for one geometry of everything.

Received pieces are moved into the own frame cell by cell: each seen cell's centre in
the sender's frame, moved by the estimated origin (``p_own = O_b + p_b``, or the SE(2)
frame without a compass), falls in one own cell (:meth:`GridCoverage.decode`). Two
copies of a source's area through two frames differ by the origin estimates' error:
the difference is strips one cell wide along the boundary; a 2 x 2 opening of the new
cells of a received piece drops them (:func:`opened`), as the polygons' sliver opening
does.

Views (what a reply leaves out): each source numbers its own views (0, 1, ...: every
:meth:`GridCoverage.add_view` that added cells), and every chunk of a change log carries
the newest view of its source it was made from (``view_of``; a merge of received pieces
gets the newest view among them, a compacted chunk the newest of its chunks; -1 when a
piece came without one). A request tells, per source, the newest view the requester
holds (:meth:`GridCoverage.views_held`, raised by :meth:`GridCoverage.note_views` for
every reply whose pieces it keeps), and the reply leaves out each chunk whose view it
holds (:meth:`GridCoverage.pieces_for`). Why nothing is lost: a robot takes in every
chunk of a sender after the version it holds, in order, so what it holds of a source
is all of the source's views up to the newest (by induction over the robots it heard
them from; a chunk left out is made of views it holds, so of cells it holds, but for
the one-cell strips the opening drops). Without it the same views reached a robot
through every relay: with 20 robots 76 % of the coverage cells received were held
already (README, "Scale").

Wire format: the same :class:`~maslam_robot.coverage.PackedPieces` (the layout of
``maslam_msgs_py/msg/Coverage``), every polygon a rectangle: the cells of one row run
(consecutive cells of a row), as the 5-point closed ring ``(x0, y0), (x1, y0), (x1,
y1), (x0, y1), (x0, y0)`` in metres, with ``source_views`` per polygon (its chunk's
view). Any other polygon received is rasterised.
"""

from __future__ import annotations

import math
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon
from shapely.geometry.base import BaseGeometry

from .coverage import PackedPieces, ReceivedReplies
from .visibility import polygonal

__all__ = ["GridCoverage", "opened", "cells_of", "runs_of", "band_rings", "views_by_source"]

TILE = 64  # cells per tile side (a power of two: tile and offset by shift and mask)
_SHIFT = 6
MAX_DECODED_CELLS = 4_000_000  # a reply that decodes to more is refused (ValueError)
MAX_COORD = 1e6  # m: a coordinate beyond is refused (ValueError: no overflow in cells)


def cells_of(geometry: BaseGeometry, cell: float) -> np.ndarray:
    """``(n, 2)`` int64 cells whose centres lie in ``geometry`` (own frame), row-major."""
    g = polygonal(geometry)
    if g.is_empty:
        return np.zeros((0, 2), np.int64)
    x0, y0, x1, y1 = g.bounds
    i = np.arange(math.floor(x0 / cell - 0.5), math.ceil(x1 / cell - 0.5) + 1, dtype=np.int64)
    j = np.arange(math.floor(y0 / cell - 0.5), math.ceil(y1 / cell - 0.5) + 1, dtype=np.int64)
    ii, jj = (a.ravel() for a in np.meshgrid(i, j))
    shapely.prepare(g)
    inside = shapely.contains_xy(g, (ii + 0.5) * cell, (jj + 0.5) * cell)
    return np.stack([ii[inside], jj[inside]], axis=1)


def opened(cells: np.ndarray, held=None) -> np.ndarray:
    """The cells of a 2 x 2 morphological opening of ``cells`` (unique ``(n, 2)``): those
    inside some 2 x 2 block of cells all in the set. Drops strips one cell wide.

    ``held`` (a :class:`_Tiles`, or None): cells held already that count as in the set
    for the blocks (never returned): a strip one cell wide along them is kept, an
    isolated one dropped (the opening of ``cells`` and ``held`` together, within
    ``cells``)."""
    if len(cells) == 0:
        return cells
    lo = cells.min(axis=0) - 1
    w, h = (cells.max(axis=0) - lo + 2).tolist()  # one cell of margin on every side
    mask = np.zeros((w, h), dtype=bool)
    mask[cells[:, 0] - lo[0], cells[:, 1] - lo[1]] = True
    if held is not None and held.count:
        # the held cells among the 8 neighbours of each cell (all a block can reach)
        near = _unique((cells[:, None, :] + _NEIGHBOURS[None, :, :]).reshape(-1, 2))
        near = near[~mask[near[:, 0] - lo[0], near[:, 1] - lo[1]]]
        near = near[held.contains(near)]
        mask[near[:, 0] - lo[0], near[:, 1] - lo[1]] = True
    block = mask[:-1, :-1] & mask[1:, :-1] & mask[:-1, 1:] & mask[1:, 1:]  # (w - 1, h - 1)
    keep = np.zeros_like(mask)
    keep[:-1, :-1] |= block
    keep[1:, :-1] |= block
    keep[:-1, 1:] |= block
    keep[1:, 1:] |= block
    return cells[keep[cells[:, 0] - lo[0], cells[:, 1] - lo[1]]]


_NEIGHBOURS = np.array(
    [(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1) if (a, b) != (0, 0)], dtype=np.int64
)


def runs_of(cells: np.ndarray) -> np.ndarray:
    """Row runs of unique cells: ``(k, 3)`` int64 ``(i_first, j, length)``, by row then i."""
    if len(cells) == 0:
        return np.zeros((0, 3), np.int64)
    c = cells[np.argsort(_keys(cells[:, ::-1]), kind="stable")]  # by row j, then i
    start = np.ones(len(c), dtype=bool)
    start[1:] = (c[1:, 1] != c[:-1, 1]) | (c[1:, 0] != c[:-1, 0] + 1)
    first = np.flatnonzero(start)
    length = np.diff(np.append(first, len(c)))
    return np.column_stack([c[first, 0], c[first, 1], length])


_OFF = 1 << 30  # cell indices in (-2^30, 2^30): 8 million km at 0.25 m cells


def _keys(cells: np.ndarray) -> np.ndarray:
    """One int64 per cell, ordered by (i, j): sorting and uniqueness on 1-D keys."""
    return ((cells[:, 0] + _OFF) << 32) | (cells[:, 1] + _OFF)


def bands_of(cells: np.ndarray) -> tuple:
    """The row runs of distinct cells (:func:`runs_of`) grouped into bands, ``(band_runs,
    bounds)``: band ``k`` is ``band_runs[bounds[k]:bounds[k + 1]]``, the ``k``-th run of
    each row of a block of consecutive rows, bottom row first (:func:`band_rings`)."""
    runs = runs_of(cells)
    if len(runs) == 0:
        return runs, np.zeros(1, dtype=np.intp)
    j = runs[:, 1]
    row_start = np.ones(len(runs), dtype=bool)
    row_start[1:] = j[1:] != j[:-1]
    first = np.maximum.accumulate(np.where(row_start, np.arange(len(runs)), 0))
    rank = np.arange(len(runs)) - first
    order = np.lexsort((j, rank))
    r, jj = rank[order], j[order]
    new_band = np.ones(len(order), dtype=bool)
    new_band[1:] = (r[1:] != r[:-1]) | (jj[1:] != jj[:-1] + 1)
    return runs[order], np.append(np.flatnonzero(new_band), len(order))


def band_rings(cells: np.ndarray, cell: float) -> list:
    """Distinct cells as the rings of *band* polygons, in metres: band ``k`` of a block
    of consecutive rows holds the ``k``-th row run of each row (:func:`runs_of`), its
    ring through the left ends of the runs at their rows' centre lines upwards and the
    right ends downwards, closed along the first row's bottom and the last row's top.
    A band's cross-section at a row's centre line is that row's run exactly, so the
    cells whose centres the bands contain are ``cells`` again (:func:`cells_of`): 2
    vertices a row instead of a rectangle's 5 a run."""
    band_runs, bounds = bands_of(cells)
    if len(band_runs) == 0:
        return []
    # Every band at once: band k holds the runs band_runs[a_k:b_k] (L_k of them) and
    # its ring 2 L_k + 5 points: (x0[a], yb), the left ends upwards, (x0[b-1], yt),
    # (x1[b-1], yt), the right ends downwards, (x1[a], yb), (x0[a], yb).
    x0, x1 = band_runs[:, 0] * cell, (band_runs[:, 0] + band_runs[:, 2]) * cell
    yc = (band_runs[:, 1] + 0.5) * cell
    a, b = bounds[:-1], bounds[1:]
    size = b - a
    yb, yt = band_runs[a, 1] * cell, (band_runs[b - 1, 1] + 1) * cell
    start = np.concatenate([[0], np.cumsum(2 * size + 5)])
    out = np.empty((int(start[-1]), 2))
    s0 = start[:-1]
    band, t = _ranges(np.zeros(len(size), dtype=np.int64), size)  # run t of each band
    up, down = a[band] + t, b[band] - 1 - t
    out[s0] = np.stack([x0[a], yb], axis=1)
    out[s0[band] + 1 + t] = np.stack([x0[up], yc[up]], axis=1)
    out[s0 + 1 + size] = np.stack([x0[b - 1], yt], axis=1)
    out[s0 + 2 + size] = np.stack([x1[b - 1], yt], axis=1)
    out[s0[band] + 3 + size[band] + t] = np.stack([x1[down], yc[down]], axis=1)
    out[s0 + 2 * size + 3] = np.stack([x1[a], yb], axis=1)
    out[s0 + 2 * size + 4] = np.stack([x0[a], yb], axis=1)
    return np.split(out, start[1:-1])


def joined_view(*views: int) -> int:
    """The view of cells made of pieces of these views: the newest, or -1 (not known)
    when one of them is not known."""
    return -1 if min(views) < 0 else max(views)


def raise_views(into: Dict[int, int], views: Dict[int, int], skip: Optional[int] = None) -> None:
    """Raise ``into[source]`` to ``views[source]`` where that is newer (-1, not known,
    raises nothing), for every source but ``skip``: the newest view held of each."""
    for s, v in views.items():
        if s != skip and v > into.get(s, -1):
            into[s] = v


def views_by_source(packed: PackedPieces) -> Dict[int, int]:
    """``{source: the newest view of its pieces}`` in packed pieces, -1 for a source one
    of whose polygons has no view known (or for all, when ``source_views`` is not one
    per polygon: a sender that keeps none)."""
    sources = np.asarray(packed.source_ids, dtype=np.int64).ravel().tolist()
    views = np.asarray(packed.source_views, dtype=np.int64).ravel().tolist()
    if len(views) != len(sources):
        views = [-1] * len(sources)
    out: Dict[int, int] = {}
    for s, v in zip(sources, views):
        out[s] = joined_view(v, out.get(s, v))
    return out


def _polygons(rings: list) -> np.ndarray:
    """Polygons of closed rings (arrays of points), without holes."""
    sizes = [len(r) for r in rings]
    return shapely.polygons(
        shapely.linearrings(np.concatenate(rings), indices=np.repeat(np.arange(len(rings)), sizes))
    )


def _exteriors(polys: np.ndarray) -> list:
    """``[np.asarray(p.exterior.coords) for p in polys]``, read in one call when every
    polygon is a single non-empty ring (the coordinates of all, split)."""
    counts = shapely.get_num_coordinates(polys)
    if np.any(counts == 0) or np.any(shapely.get_num_interior_rings(polys) > 0):
        return [np.asarray(p.exterior.coords) for p in polys]
    return np.split(shapely.get_coordinates(polys), np.cumsum(counts)[:-1])


def _first_centre_at_or_above(v: np.ndarray, cell: float) -> np.ndarray:
    """The least k with ``(k + 0.5) cell >= v`` (exact in floating point)."""
    k = np.ceil(v / cell - 0.5).astype(np.int64)
    k += (k + 0.5) * cell < v
    k -= (k - 0.5) * cell >= v
    return k


def _first_centre_above(v: np.ndarray, cell: float) -> np.ndarray:
    """The least k with ``(k + 0.5) cell > v`` (exact in floating point)."""
    k = np.floor(v / cell - 0.5).astype(np.int64) + 1
    k += (k + 0.5) * cell <= v
    k -= (k - 0.5) * cell > v
    return k


def _ranges(starts: np.ndarray, counts: np.ndarray) -> tuple:
    """``(owner, value)``: for each ``t``, ``starts[t] + 0 .. counts[t] - 1``, owner ``t``."""
    owner = np.repeat(np.arange(len(counts)), counts)
    value = np.repeat(starts, counts) + (
        np.arange(len(owner)) - np.repeat(np.cumsum(counts) - counts, counts)
    )
    return owner, value


def _scanline(
    xy: np.ndarray, ring_off: np.ndarray, poly_off: np.ndarray, polys: np.ndarray, cell: float
) -> tuple:
    """Cells whose centres lie strictly inside each polygon ``polys`` (indices into
    ``poly_off``: its rings ``poly_off[k] .. poly_off[k + 1] - 1``, outer and holes, of
    points ``xy[ring_off[r] : ring_off[r + 1]]``), by the even-odd rule on every row's
    centre line: ``(cells (n, 2), owner (n,))``, ``owner`` an index into ``polys``. The
    cells :func:`shapely.contains_xy` finds for a valid polygon (up to a centre exactly
    on a horizontal side), at a cost of its sides and rows, not of its bounding box.
    ValueError beyond MAX_DECODED_CELLS."""
    polys = np.asarray(polys, dtype=np.int64)
    ring_owner, rings = _ranges(poly_off[polys], poly_off[polys + 1] - poly_off[polys])
    n_pts = ring_off[rings + 1] - ring_off[rings]
    edge_ring, a = _ranges(ring_off[rings], n_pts)  # every point starts a side ...
    b = a + 1
    last = b == ring_off[rings + 1][edge_ring]
    b[last] = ring_off[rings][edge_ring[last]]  # ... the last one back to the first
    x0, y0, x1, y1 = xy[a, 0], xy[a, 1], xy[b, 0], xy[b, 1]
    lo, hi = np.minimum(y0, y1), np.maximum(y0, y1)
    # rows whose centre line y meets the side, lo <= y < hi (horizontal sides: none)
    j0 = _first_centre_at_or_above(lo, cell)
    rows = np.maximum(_first_centre_at_or_above(hi, cell) - j0, 0)
    if int(rows.sum()) > MAX_DECODED_CELLS:
        raise ValueError("coverage decodes to too many cells")
    side, j = _ranges(j0, rows)
    y = (j + 0.5) * cell
    x = x0[side] + (y - y0[side]) * (x1[side] - x0[side]) / (y1[side] - y0[side])
    owner = ring_owner[edge_ring[side]]
    # every closed ring meets a line an even number of times: after sorting by
    # (polygon, row, x), the crossings pair up as (enter, leave) at even positions
    order = np.lexsort((x, j, owner))
    x, j, owner = x[order], j[order], owner[order]
    xa, xb, jr, who = x[0::2], x[1::2], j[0::2], owner[0::2]
    ia = _first_centre_above(xa, cell)
    count = np.maximum(_first_centre_at_or_above(xb, cell) - ia, 0)
    if int(count.sum()) > MAX_DECODED_CELLS:
        raise ValueError("coverage decodes to too many cells")
    run, ci = _ranges(ia, count)
    return np.stack([ci, jr[run]], axis=1), who[run]


def _split_by(owner: np.ndarray, cells: np.ndarray) -> list:
    """``[(s, cells[owner == s])]`` for every value ``s`` of ``owner`` in order of first
    appearance, each part in the cells' order (one stable sort, not a pass a value)."""
    if len(owner) == 0:
        return []
    order = np.argsort(owner, kind="stable")
    values, first, counts = np.unique(owner, return_index=True, return_counts=True)
    parts = np.split(cells[order], np.cumsum(counts)[:-1])
    return [(int(values[k]), parts[k]) for k in np.argsort(first, kind="stable").tolist()]


def _unique(cells: np.ndarray) -> np.ndarray:
    """The distinct cells, ordered by (i, j)."""
    if len(cells) < 2:
        return cells
    k = np.unique(_keys(cells))
    return np.stack([(k >> 32) - _OFF, (k & 0xFFFFFFFF) - _OFF], axis=1)


class _Tiles:
    """A set of cells as boolean tiles ``{(ti, tj): (TILE, TILE) array}``."""

    def __init__(self):
        self.tiles: Dict[Tuple[int, int], np.ndarray] = {}
        self.count = 0

    def _groups(self, cells: np.ndarray):
        """``(tile key, local i, local j, selection)`` for each tile the cells meet."""
        t = cells >> _SHIFT
        local = cells & (TILE - 1)
        first = t[0]
        if np.all(t == first):  # mostly: a piece within one tile
            everything = np.ones(len(cells), dtype=bool)
            yield (int(first[0]), int(first[1])), local[:, 0], local[:, 1], everything
            return
        # the cells grouped by tile in one stable sort (tiles in key order, as
        # np.unique gives them); the selection is the group's indices
        order = np.argsort(_keys(t), kind="stable")
        ts = t[order]
        cut = np.flatnonzero((ts[1:, 0] != ts[:-1, 0]) | (ts[1:, 1] != ts[:-1, 1])) + 1
        for a, b in zip([0] + cut.tolist(), cut.tolist() + [len(order)]):
            sel = order[a:b]
            yield (int(ts[a, 0]), int(ts[a, 1])), local[sel, 0], local[sel, 1], sel

    def contains(self, cells: np.ndarray) -> np.ndarray:
        out = np.zeros(len(cells), dtype=bool)
        if len(cells) == 0 or not self.tiles:
            return out
        for key, li, lj, sel in self._groups(cells):
            tile = self.tiles.get(key)
            if tile is not None:
                out[sel] = tile[li, lj]
        return out

    def add(self, cells: np.ndarray) -> None:
        """Add unique cells none of which is in the set yet."""
        if len(cells) == 0:
            return
        for key, li, lj, _ in self._groups(cells):
            tile = self.tiles.get(key)
            if tile is None:
                tile = self.tiles[key] = np.zeros((TILE, TILE), dtype=bool)
            tile[li, lj] = True
        self.count += len(cells)

    def cells(self) -> np.ndarray:
        out = [np.zeros((0, 2), np.int64)]
        for (ti, tj), tile in sorted(self.tiles.items()):
            li, lj = np.nonzero(tile)
            out.append(np.stack([li + (ti << _SHIFT), lj + (tj << _SHIFT)], axis=1))
        return np.concatenate(out).astype(np.int64)

    def nbytes(self) -> int:
        return sum(t.nbytes for t in self.tiles.values())


class GridCoverage(ReceivedReplies):
    """Area one robot knows is seen, per source robot, as grid cells in its own frame.

    The interface of :class:`maslam_robot.coverage.Coverage` (see there for versions,
    change logs and :meth:`pieces_for`); pieces are ``(n, 2)`` int64 cell arrays here,
    and :meth:`serialise` / :meth:`decode` turn them into the wire format and back.

    Parameters
    ----------
    robot_id : int
        Own id (source of own views).
    cell : float
        m, side of a grid cell.
    max_chunks : int
        Per source, the change log is compacted beyond this many chunks.
    min_cells : int
        A change adding fewer new cells is dropped.
    wire_tolerance : float
        m, Douglas-Peucker tolerance of the band polygons sent (0: exact, the cells
        come back as they were; more: fewer bytes, cells within it of a band's side
        may flip).
    open_against_held : bool
        The opening of a received piece's new cells counts the source's cells held
        already (:func:`opened` with ``held``): a one-cell strip that extends a
        source's area is kept. Default False: dropped, and never sent again, so a
        receiver's copy of a source's area keeps such gaps (True, measured: copies
        closer to their source, but more bytes and no better exploration; README).
    """

    def __init__(
        self,
        robot_id: int,
        cell: float = 0.25,
        max_chunks: int = 32,
        min_cells: int = 1,
        wire_tolerance: float = 0.0,
        open_against_held: bool = False,
    ):
        if not cell > 0.0 or max_chunks < 2 or min_cells < 1 or not wire_tolerance >= 0.0:
            raise ValueError("need cell > 0, max_chunks >= 2, min_cells >= 1, wire_tolerance >= 0")
        self.wire_tolerance = float(wire_tolerance)
        self.open_against_held = bool(open_against_held)
        self.robot_id = int(robot_id)
        self.cell = float(cell)
        self.max_chunks = int(max_chunks)
        self.min_cells = int(min_cells)
        self.version = 0
        # Benchmarks (scale_bench): cells of received pieces decoded, and of them the
        # cells that a merge added (new for their source, after the opening).
        self.received_cells = 0
        self.received_cells_added = 0
        self._by_source: Dict[int, _Tiles] = {}
        self._all = _Tiles()  # the union of all sources
        self._chunks: Dict[int, List[Tuple[int, np.ndarray]]] = {}
        self._wire: Dict[int, Tuple[np.ndarray, list]] = {}  # id(chunk) -> (chunk, rings)
        # Views (module docstring, "Views"): per source the newest of its views held, and
        # each chunk's view (the newest view of its source held when it was made).
        self._views: Dict[int, int] = {}
        self._view_of: Dict[int, Tuple[np.ndarray, int]] = {}  # id(chunk) -> (chunk, view)
        self._pending_views: Dict[int, int] = {}  # source -> newest view not merged yet
        self._init_received()
        self._union: Optional[BaseGeometry] = None

    # ---- queries
    def sources(self) -> List[int]:
        return sorted(self._by_source)

    def own(self) -> BaseGeometry:
        return self.from_source(self.robot_id)

    def from_source(self, source_id: int) -> BaseGeometry:
        t = self._by_source.get(int(source_id))
        return Polygon() if t is None else self.geometry(t.cells())

    def union(self) -> BaseGeometry:
        """Everything known seen, as a valid (Multi)Polygon (cached until the next
        change): the union of the row runs of seen cells (:meth:`geometry`), so its area
        is the cells' and a cell's centre lies in it exactly when the cell is seen. (The
        runs themselves share edges, an invalid MultiPolygon that ``make_valid`` shrinks;
        the decision on turned arenas and the summary read this union.)"""
        if self._union is None:
            runs = self.geometry(self._all.cells())
            self._union = runs if runs.is_empty else polygonal(shapely.union_all(list(runs.geoms)))
        return self._union

    def seen_cells(self) -> np.ndarray:
        """``(n, 2)`` int64: every seen cell ``(i, j)`` of all sources, once each."""
        return self._all.cells()

    def planning_view(self) -> "GridCoverage":
        """What the decision reads (:func:`maslam_robot.exploration.choose_command`)."""
        return self

    def area(self) -> float:
        return self._all.count * self.cell * self.cell

    def nbytes(self) -> int:
        """Stored size: the tiles of every source and of the union, and the chunk logs."""
        n = self._all.nbytes() + sum(t.nbytes() for t in self._by_source.values())
        return int(n + sum(c.nbytes for log in self._chunks.values() for _, c in log))

    def covers_xy(self, x, y) -> np.ndarray:
        """Whether points (own frame) lie in a seen cell."""
        x, y = np.asarray(x, dtype=float).ravel(), np.asarray(y, dtype=float).ravel()
        cells = np.stack([np.floor(x / self.cell), np.floor(y / self.cell)], axis=1)
        return self._all.contains(cells.astype(np.int64))

    def uncovered_areas(self, geometries: Sequence[BaseGeometry]) -> np.ndarray:
        """m^2 of each geometry's cells not seen yet (the decision's gain)."""
        out = np.zeros(len(geometries))
        geoms = np.array([polygonal(g) for g in geometries], dtype=object)
        if len(geoms) == 0:
            return out
        b = shapely.bounds(geoms)  # nan for empty geometries
        full = np.isfinite(b).all(axis=1)
        if not full.any():
            return out
        c = self.cell
        lo, hi = np.min(b[full, :2], axis=0), np.max(b[full, 2:], axis=0)
        # The cells not seen yet in the box around all of them, once; then each
        # geometry's centres among those.
        i = np.arange(math.floor(lo[0] / c - 0.5), math.ceil(hi[0] / c - 0.5) + 1)
        j = np.arange(math.floor(lo[1] / c - 0.5), math.ceil(hi[1] / c - 0.5) + 1)
        ii, jj = np.meshgrid(i.astype(np.int64), j.astype(np.int64))
        cells = np.stack([ii.ravel(), jj.ravel()], axis=1)
        unseen = cells[~self._all.contains(cells)]
        x, y = (unseen[:, 0] + 0.5) * c, (unseen[:, 1] + 0.5) * c
        for k in np.flatnonzero(full):
            near = (x >= b[k, 0]) & (x <= b[k, 2]) & (y >= b[k, 1]) & (y <= b[k, 3])
            if near.any():
                g = geoms[k]
                shapely.prepare(g)
                out[k] = np.count_nonzero(shapely.contains_xy(g, x[near], y[near])) * c * c
        return out

    def geometry(self, cells: np.ndarray) -> BaseGeometry:
        """Unique cells as rectangles of row runs (a MultiPolygon; parts may share edges)."""
        runs = runs_of(cells)
        if len(runs) == 0:
            return Polygon()
        c = self.cell
        boxes = shapely.box(
            runs[:, 0] * c, runs[:, 1] * c, (runs[:, 0] + runs[:, 2]) * c, (runs[:, 1] + 1) * c
        )
        return MultiPolygon(list(boxes))

    # ---- changes
    def add_view(self, source_id: int, geometry: BaseGeometry) -> bool:
        """Add an area seen by ``source_id`` (own frame). True when cells were added:
        then it is the source's next view (numbered from 0)."""
        source_id = int(source_id)
        view = self._views.get(source_id, -1) + 1
        added = self.add_cells(source_id, cells_of(geometry, self.cell), view=view)
        if added:
            self._views[source_id] = view
        return added

    def add_cells(
        self, source_id: int, cells: np.ndarray, opening: bool = False, view: int = -1
    ) -> bool:
        """Add cells seen by ``source_id``; ``opening``: only the new cells that survive
        a 2 x 2 opening (:func:`opened`; received pieces); ``view``: the newest of the
        source's views they hold (-1: not known), the chunk's. True when cells were added."""
        source_id = int(source_id)
        cells = _unique(np.asarray(cells, dtype=np.int64).reshape(-1, 2))
        tiles = self._by_source.get(source_id)
        new = cells if tiles is None else cells[~tiles.contains(cells)]
        if opening and tiles is not None:
            new = opened(new, tiles if self.open_against_held else None)
        if len(new) < self.min_cells:
            return False
        if opening:
            self.received_cells_added += len(new)
        if tiles is None:
            tiles = self._by_source[source_id] = _Tiles()
        tiles.add(new)
        self._all.add(new[~self._all.contains(new)])
        self._union = None
        self.version += 1
        log = self._chunks.setdefault(source_id, [])
        log.append((self.version, new))
        self._view_of[id(new)] = (new, int(view))
        if len(log) > self.max_chunks:
            # The older half as one chunk stamped with its newest version (a requester
            # older than that gets a little more than new, never less) and the newest
            # view of its chunks.
            half = len(log) // 2
            merged = np.concatenate([g for _, g in log[:half]])
            self._view_of[id(merged)] = (
                merged,
                joined_view(*(self.view_of(g) for _, g in log[:half])),
            )
            for _, g in log[:half]:
                self._view_of.pop(id(g), None)
            log[:half] = [(log[half - 1][0], merged)]
        return True

    def view_of(self, chunk: np.ndarray) -> int:
        """The view of a chunk of the change log (-1: not one of them)."""
        kept = self._view_of.get(id(chunk))
        return kept[1] if kept is not None and kept[0] is chunk else -1

    def views_held(self) -> Dict[int, int]:
        """``{source: the newest of its views held}`` (what a request tells, so that a
        reply leaves out the chunks made of views held already); never this robot's own."""
        return {s: v for s, v in self._views.items() if s != self.robot_id}

    def own_views(self) -> int:
        """How many views of its own this robot made (numbered 0 .. own_views() - 1)."""
        return self._views.get(self.robot_id, -1) + 1

    def note_views(self, packed: PackedPieces) -> None:
        """Take in the views of a reply's pieces that are kept (merged now or held back),
        before they are merged: a source's newest view held is raised to the newest
        among them, and the chunk their merge makes gets it. A piece without a view (a
        sender that keeps none, or a chunk of one that did not know it) makes that
        chunk's view unknown (always sent on) and raises nothing."""
        views = views_by_source(packed)
        views.pop(self.robot_id, None)
        for s, v in views.items():
            self._pending_views[s] = joined_view(v, self._pending_views.get(s, v))
        raise_views(self._views, views)

    def merge_received(
        self, source_id: int, cells_in_own: np.ndarray, version: int, sender_id=None
    ) -> bool:
        """:meth:`Coverage.merge_received` for a piece of cells (own frame)."""
        self._note_received(int(source_id if sender_id is None else sender_id), version)
        if int(source_id) == self.robot_id:
            return False
        return self.add_cells(source_id, cells_in_own, opening=True)

    def merge_received_together(self, received, now=None) -> int:
        """:meth:`Coverage.merge_received_together` for pieces of cells: each source's
        cells from every reply merged in one :meth:`add_cells` (opened)."""
        self._hold_back(received)
        added = 0
        for source_id, held in self._take_held_back(now):
            view = self._pending_views.pop(source_id, -1)
            added += self.add_cells(source_id, np.concatenate(held), opening=True, view=view)
        return added

    def pieces_for(
        self, requester_id: int, since_version: int, views_held: Optional[dict] = None
    ) -> Tuple[int, list]:
        """What is new for ``requester_id`` since ``since_version``: ``(version, [(source,
        cells)])``, never the requester's own cells (see :meth:`Coverage.pieces_for`);
        one piece per chunk of the change log (a source's chunks are disjoint), so that
        each chunk's wire form is built once for every requester (:meth:`serialise`).
        ``views_held``: the requester's :meth:`views_held`; a chunk whose view it holds
        is left out (module docstring, "Views")."""
        requester_id = int(requester_id)
        held = views_held or {}
        pieces = []
        for source_id in sorted(self._chunks):
            if source_id == requester_id:
                continue
            have = held.get(source_id, -1)
            pieces += [
                (source_id, g)
                for v, g in self._chunks[source_id]
                if v > since_version and not 0 <= self.view_of(g) <= have
            ]
        return self.version, pieces

    # ---- wire
    def serialise(self, pieces) -> PackedPieces:
        """Pieces of cells as band polygons in metres (:func:`band_rings`), each
        simplified by ``wire_tolerance`` (the module docstring)."""
        sources, rings, views = [], [], []
        for source_id, cells in pieces:
            band = self._rings(cells)
            rings += band
            sources += [int(source_id)] * len(band)
            views += [self.view_of(cells)] * len(band)
        sizes = np.array([len(r) for r in rings], dtype=np.int64)
        return PackedPieces(
            np.array(sources, dtype=np.int64),
            np.arange(len(rings) + 1, dtype=np.int64),
            np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
            np.concatenate(rings).ravel() if rings else np.zeros(0, np.float64),
            np.array(views, dtype=np.int64),
        )

    def _rings(self, cells: np.ndarray) -> list:
        """The wire rings of distinct cells, kept for a chunk of the change log."""
        kept = self._wire.get(id(cells))
        if kept is not None and kept[0] is cells:
            return kept[1]
        rings = band_rings(np.asarray(cells, dtype=np.int64).reshape(-1, 2), self.cell)
        if self.wire_tolerance > 0.0 and rings:
            polys = shapely.simplify(_polygons(rings), self.wire_tolerance, preserve_topology=True)
            rings = _exteriors(polys)
        if len(self._wire) > 4 * sum(len(log) for log in self._chunks.values()) + 64:
            live = {id(g) for log in self._chunks.values() for _, g in log}
            self._wire = {k: v for k, v in self._wire.items() if k in live}
        self._wire[id(cells)] = (cells, rings)
        return rings

    def decode(self, packed: PackedPieces, origin_in_own=None, frame=None) -> list:
        """Received pieces ``[(source, cells in the own frame)]``, sources in order of
        appearance: every polygon moved by ``origin_in_own`` (or the SE(2) ``frame``,
        no compass) and rasterised row by row (:func:`_scanline`: the cells whose
        centres it contains); a rectangle of whole cells cell by cell instead, each
        centre moved. ValueError on inconsistent arrays or too
        many cells."""
        sources = np.asarray(packed.source_ids, dtype=np.int64).ravel()
        poly_off = np.asarray(packed.polygon_offsets, dtype=np.int64).ravel()
        ring_off = np.asarray(packed.ring_offsets, dtype=np.int64).ravel()
        xy = np.asarray(packed.coords, dtype=np.float64).reshape(-1, 2)
        if len(sources) == 0:
            return []
        if (
            len(poly_off) != len(sources) + 1
            or poly_off[0] != 0
            or np.any(np.diff(poly_off) < 1)
            or poly_off[-1] != len(ring_off) - 1
            or ring_off[0] != 0
            or np.any(np.diff(ring_off) < 4)
            or ring_off[-1] != len(xy)
            or not np.all(np.isfinite(xy))
            or (len(xy) > 0 and float(np.max(np.abs(xy))) > MAX_COORD)
        ):
            raise ValueError("inconsistent packed pieces (offsets, sizes or coordinates)")
        one_ring = np.diff(poly_off) == 1
        five = np.zeros(len(sources), dtype=bool)
        starts = ring_off[poly_off[:-1]]
        five[one_ring] = (ring_off[poly_off[:-1] + 1] - starts)[one_ring] == 5
        rect = np.zeros(len(sources), dtype=bool)
        c = self.cell
        if five.any():
            p = xy[starts[five][:, None] + np.arange(5)]  # (k, 5, 2)
            width = (p[:, 1, 0] - p[:, 0, 0]) / c
            ok = (
                (p[:, 0, 0] == p[:, 3, 0])
                & (p[:, 0, 0] == p[:, 4, 0])
                & (p[:, 1, 0] == p[:, 2, 0])
                & (p[:, 0, 1] == p[:, 1, 1])
                & (p[:, 0, 1] == p[:, 4, 1])
                & (p[:, 2, 1] == p[:, 3, 1])
                & (width >= 0.5)
                & (np.abs(width - np.rint(width)) < 1e-6)
                & (np.abs((p[:, 2, 1] - p[:, 1, 1]) / c - 1.0) < 1e-6)
            )
            rect[np.flatnonzero(five)[ok]] = True
        out: Dict[int, List[np.ndarray]] = {}
        if rect.any():  # one row run each: its cells' centres moved one by one
            p = xy[starts[rect][:, None] + np.array([0, 2])]  # (k, 2, 2): corners
            length = np.rint((p[:, 1, 0] - p[:, 0, 0]) / c).astype(np.int64)
            if int(length.sum()) > MAX_DECODED_CELLS:
                raise ValueError("coverage decodes to too many cells")
            run = np.repeat(np.arange(len(length)), length)
            along = np.arange(len(run)) - np.repeat(np.cumsum(length) - length, length)
            centres = np.stack(
                [p[run, 0, 0] + (along + 0.5) * c, 0.5 * (p[run, 0, 1] + p[run, 1, 1])], axis=1
            )
            cells = np.floor(self._moved(centres, origin_in_own, frame) / c).astype(np.int64)
            for s, part in _split_by(sources[rect][run], cells):
                out.setdefault(s, []).append(part)
        rest = np.flatnonzero(~rect)
        if len(rest):  # any other polygon: its moved sides rasterised row by row
            moved = self._moved(xy, origin_in_own, frame)
            cells, owner = _scanline(moved, ring_off, poly_off, rest, c)
            for s, part in _split_by(sources[rest][owner], cells):
                out.setdefault(s, []).append(part)
        pieces = [(s, np.concatenate(v)) for s, v in out.items()]
        self.received_cells += sum(len(g) for _, g in pieces)
        return pieces

    @staticmethod
    def _moved(points: np.ndarray, origin_in_own, frame) -> np.ndarray:
        if frame is not None:
            tx, ty, theta = (float(v) for v in np.asarray(frame, dtype=float).reshape(3))
            co, si = math.cos(theta), math.sin(theta)
            return points @ np.array([[co, si], [-si, co]]) + np.array([tx, ty])
        if origin_in_own is not None:
            return points + np.asarray(origin_in_own, dtype=float).reshape(2)
        return points
