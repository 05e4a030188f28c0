"""Coverage as an occupancy grid: what a robot believes it has seen, cell by cell.

Pure (numpy, shapely; no ROS). The model is nav_msgs/OccupancyGrid's: square cells of
``resolution`` m in one frame (a robot's own map frame, or the world for the truth),
``width`` columns by ``height`` rows; cell ``(i, j)`` (column ``i``, row ``j``) is the
closed square ``[ox + i r, ox + (i + 1) r] x [oy + j r, oy + (j + 1) r]`` with origin
``(ox, oy)``, and the values are stored row by row (``i + j * width``). A cell is

- :data:`OBSTACLE` (100) when a known obstacle meets it: a capsule (point, radius,
  half extent, :mod:`maslam_robot.geometry`) whose axis comes within its radius of the
  square, so a wall of no width still marks every cell it crosses;
- :data:`FREE` (0) otherwise, when its centre lies inside the seen area;
- :data:`UNKNOWN` (-1) otherwise.

Grids are cut from a lattice of cells anchored at the frame's origin
(:func:`grid_around`): a grid that grows as the robot sees more keeps its cells where
they were, so two grids of one frame line up.

A centre exactly on the seen area's boundary may fall either way (the scanline's
half-open rule). Cost: one scan per row of cells across the seen area's edges
(O(rows x edges)), and per obstacle an exact segment-to-square distance for the cells
of its bounding box (:func:`segment_box_distances`), all obstacles in one pass:
2-4 ms for the courtyard's 200 x 150 cells.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from shapely.geometry.base import BaseGeometry

from . import entries
from .geometry import Capsules, obstacle_arrays

UNKNOWN, FREE, OBSTACLE = -1, 0, 100
MAX_CELLS = 1_000_000  # a larger grid is coarsened (resolution doubled) to stay below
PAIRS_PER_PASS = 1_000_000  # (obstacle, cell) distance tests at once, ~100 MB of temporaries


@dataclass(frozen=True)
class GridSpec:
    """Where the cells are: ``resolution`` m, lower-left corner ``(origin_x, origin_y)``
    of cell (0, 0), ``width`` columns (x) by ``height`` rows (y)."""

    resolution: float
    origin_x: float
    origin_y: float
    width: int
    height: int

    def __post_init__(self):
        if not (self.resolution > 0.0 and math.isfinite(self.resolution)):
            raise ValueError(f"resolution must be finite and > 0, got {self.resolution}")
        if self.width < 0 or self.height < 0:
            raise ValueError(f"width and height must be >= 0, got {self.width} x {self.height}")

    def column_edges(self) -> np.ndarray:
        """x of the cells' left edges (``width`` values) and, last, the right edge."""
        return self.origin_x + self.resolution * np.arange(self.width + 1)

    def row_edges(self) -> np.ndarray:
        return self.origin_y + self.resolution * np.arange(self.height + 1)

    def centres(self) -> tuple:
        """``(x, y)`` of every cell centre, each ``height x width``."""
        xs = self.origin_x + self.resolution * (np.arange(self.width) + 0.5)
        ys = self.origin_y + self.resolution * (np.arange(self.height) + 0.5)
        return np.meshgrid(xs, ys)


def grid_around(bounds, resolution: float, max_cells: int = MAX_CELLS) -> GridSpec:
    """The smallest grid of the lattice ``(k * resolution)`` that holds ``bounds``
    ``(xmin, ymin, xmax, ymax)`` with one cell to spare on every side. Above
    ``max_cells`` cells the resolution is doubled until it fits (a coarser grid, never a
    truncated one)."""
    xmin, ymin, xmax, ymax = (float(b) for b in bounds)
    if not all(math.isfinite(b) for b in (xmin, ymin, xmax, ymax)):
        raise ValueError(f"bounds must be finite, got {bounds}")
    if xmin > xmax or ymin > ymax:
        raise ValueError(f"bounds must have xmin <= xmax and ymin <= ymax, got {bounds}")
    r = float(resolution)
    while True:
        i0, i1 = math.floor(xmin / r) - 1, math.ceil(xmax / r) + 1
        j0, j1 = math.floor(ymin / r) - 1, math.ceil(ymax / r) + 1
        if (i1 - i0) * (j1 - j0) <= max_cells:
            return GridSpec(r, i0 * r, j0 * r, i1 - i0, j1 - j0)
        r *= 2.0


def grid_of_bounds(bounds, resolution: float) -> GridSpec:
    """The grid whose cells start at ``(xmin, ymin)`` and whose centres are
    ``xmin + r / 2 + k r < xmax`` (likewise in y): the cells the testbed's true coverage
    samples (``numpy.arange(xmin + r / 2, xmax, r)``)."""
    xmin, ymin, xmax, ymax = (float(b) for b in bounds)
    r = float(resolution)
    width = max(math.ceil((xmax - xmin - r / 2) / r), 0)
    height = max(math.ceil((ymax - ymin - r / 2) / r), 0)
    return GridSpec(r, xmin, ymin, width, height)


def segment_box_distances(a, b, x0, y0, x1, y1) -> np.ndarray:
    """Distance from each closed segment ``a``-``b`` (``a == b``: a point) to each closed
    box ``[x0, x1] x [y0, y1]`` (``a``, ``b``: ``(..., 2)``; the rest broadcast with
    them), exactly: 0 where they meet (Liang-Barsky clipping), else the least of the
    segment's ends to the box and the box's corners to the segment (two disjoint convex
    sets are closest at a vertex of one of them)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ax, ay = a[..., 0], a[..., 1]
    dx, dy = b[..., 0] - ax, b[..., 1] - ay
    x0, y0, x1, y1 = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x0, y0, x1, y1)))
    shape = np.broadcast_shapes(x0.shape, ax.shape)
    t_in, t_out = np.zeros(shape), np.ones(shape)
    meets = np.ones(shape, dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for p, q in ((-dx, ax - x0), (dx, x1 - ax), (-dy, ay - y0), (dy, y1 - ay)):
            p = np.broadcast_to(p, shape)
            ratio = q / p
            meets &= (p != 0.0) | (q >= 0.0)  # parallel to this side: inside its slab or never
            t_in = np.where(p < 0.0, np.maximum(t_in, ratio), t_in)
            t_out = np.where(p > 0.0, np.minimum(t_out, ratio), t_out)
    meets &= t_in <= t_out

    def point_box(px, py):
        ex = np.maximum(np.maximum(x0 - px, px - x1), 0.0)
        ey = np.maximum(np.maximum(y0 - py, py - y1), 0.0)
        return np.hypot(ex, ey)

    length2 = dx * dx + dy * dy

    def point_segment(px, py):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.clip(((px - ax) * dx + (py - ay) * dy) / length2, 0.0, 1.0)
        t = np.where(length2 > 0.0, t, 0.0)
        return np.hypot(px - (ax + t * dx), py - (ay + t * dy))

    d = np.minimum(point_box(ax, ay), point_box(ax + dx, ay + dy))
    for cx, cy in ((x0, y0), (x1, y0), (x0, y1), (x1, y1)):
        d = np.minimum(d, point_segment(cx, cy))
    return np.where(meets, 0.0, d)


def _mark_obstacles(grid: np.ndarray, spec: GridSpec, obstacles) -> None:
    """Set every cell a capsule meets to OBSTACLE: the cells of each capsule's bounding
    box (one more each side), all capsules' at once, tested exactly."""
    capsules = obstacle_arrays(obstacles)
    if not len(capsules.radii) or not spec.width or not spec.height:
        return
    a, b, radius = capsules.starts, capsules.ends, capsules.radii
    r = spec.resolution
    lo = np.minimum(a, b) - radius[:, None]
    hi = np.maximum(a, b) + radius[:, None]
    i0 = np.clip(np.floor((lo[:, 0] - spec.origin_x) / r).astype(np.int64) - 1, 0, spec.width)
    i1 = np.clip(np.ceil((hi[:, 0] - spec.origin_x) / r).astype(np.int64) + 1, 0, spec.width)
    j0 = np.clip(np.floor((lo[:, 1] - spec.origin_y) / r).astype(np.int64) - 1, 0, spec.height)
    j1 = np.clip(np.ceil((hi[:, 1] - spec.origin_y) / r).astype(np.int64) + 1, 0, spec.height)
    w, h = np.maximum(i1 - i0, 0), np.maximum(j1 - j0, 0)
    counts = w * h
    xe, ye = spec.column_edges(), spec.row_edges()
    # (capsule, cell) pairs, in chunks of about PAIRS_PER_PASS so that many large
    # obstacles cannot take unbounded memory
    chunk_of = np.cumsum(counts) // PAIRS_PER_PASS
    for chunk in np.unique(chunk_of[counts > 0]):
        members = np.flatnonzero((chunk_of == chunk) & (counts > 0))
        n = counts[members]
        k = np.repeat(members, n)
        local = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
        i = i0[k] + local % w[k]
        j = j0[k] + local // w[k]
        d = segment_box_distances(a[k], b[k], xe[i], ye[j], xe[i + 1], ye[j + 1])
        touched = d <= radius[k]
        grid[j[touched], i[touched]] = OBSTACLE


def _scanline_inside(spec: GridSpec, seen: BaseGeometry) -> np.ndarray:
    """``height x width`` booleans: cell centres inside the polygons of ``seen``, by the
    even-odd rule along each row of centres (the crossings of its horizontal line with
    every ring's edges, half-open in y so that a vertex counts once)."""
    rings = []
    for poly in getattr(seen, "geoms", [seen]):
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        rings.append(np.asarray(poly.exterior.coords))
        rings.extend(np.asarray(r.coords) for r in poly.interiors)
    inside = np.zeros((spec.height, spec.width), dtype=bool)
    if not rings:
        return inside
    p = np.concatenate([ring[:-1] for ring in rings])
    q = np.concatenate([ring[1:] for ring in rings])
    xs = spec.origin_x + spec.resolution * (np.arange(spec.width) + 0.5)
    ys = spec.origin_y + spec.resolution * (np.arange(spec.height) + 0.5)
    y_lo, y_hi = np.minimum(p[:, 1], q[:, 1]), np.maximum(p[:, 1], q[:, 1])
    rows = np.flatnonzero((ys >= y_lo.min()) & (ys < y_hi.max()))
    for jj in rows:
        y = ys[jj]
        crossing = (y_lo <= y) & (y < y_hi)
        if not crossing.any():
            continue
        pc, qc = p[crossing], q[crossing]
        x = pc[:, 0] + (y - pc[:, 1]) * (qc[:, 0] - pc[:, 0]) / (qc[:, 1] - pc[:, 1])
        inside[jj] = np.searchsorted(np.sort(x), xs, side="right") % 2 == 1
    return inside


def rasterise(spec: GridSpec, seen: BaseGeometry, obstacles=()) -> np.ndarray:
    """The ``height x width`` int8 grid of ``seen`` (a shapely area in the grid's frame:
    Polygon or MultiPolygon, or a collection of them) and ``obstacles`` (capsules
    ``(point, radius, half_extent)``, or :class:`maslam_robot.geometry.Capsules`)."""
    grid = np.full((spec.height, spec.width), UNKNOWN, dtype=np.int8)
    if seen is not None and not seen.is_empty and spec.width and spec.height:
        grid[_scanline_inside(spec, seen)] = FREE
    _mark_obstacles(grid, spec, obstacles)
    return grid


def rasterise_cells(spec: GridSpec, points, seen_mask, obstacles=()) -> np.ndarray:
    """The grid of a coverage already measured on cells: ``points`` (n x 2) are centres
    of ``spec``'s cells and ``seen_mask`` (n) says which were seen; the others of the
    grid are unknown unless an obstacle meets them (the testbed's
    :class:`maslam_testbed.true_coverage.TrueCoverage` measures on such cells)."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    seen_mask = np.asarray(seen_mask, dtype=bool).reshape(-1)
    if len(points) != len(seen_mask):
        raise ValueError(f"{len(points)} points but {len(seen_mask)} seen flags")
    grid = np.full((spec.height, spec.width), UNKNOWN, dtype=np.int8)
    fi = (points[:, 0] - spec.origin_x) / spec.resolution - 0.5
    fj = (points[:, 1] - spec.origin_y) / spec.resolution - 0.5
    i, j = np.rint(fi).astype(np.int64), np.rint(fj).astype(np.int64)
    if np.any(np.abs(fi - i) > 1e-6) or np.any(np.abs(fj - j) > 1e-6):
        raise ValueError("points are not the centres of the grid's cells")
    if np.any((i < 0) | (i >= spec.width) | (j < 0) | (j >= spec.height)):
        raise ValueError("points outside the grid")
    grid[j[seen_mask], i[seen_mask]] = FREE
    _mark_obstacles(grid, spec, obstacles)
    return grid


def map_obstacles(M) -> Capsules:
    """The landmarks of a map (:class:`maslam_robot.fusion.GaussianMap`) as capsules
    at their estimated points, in the map's frame (arrays: no check per obstacle)."""
    kinds = np.asarray(M.kinds).reshape(-1)
    rows = np.flatnonzero(np.isin(kinds, (entries.LANDMARK, entries.UNIQUE_LANDMARK)))
    shapes = np.asarray(M.shapes, dtype=float).reshape(-1, 3)[rows]
    starts = entries.POSE_DIM + entries.POINT_DIM * rows
    points = np.column_stack([M.x[starts], M.x[starts + 1]]).reshape(-1, 2)
    half = shapes[:, 1:3].reshape(-1, 2)
    return Capsules(points - half, points + half, shapes[:, 0].copy())


def belief_grid(M, seen: BaseGeometry, resolution: float) -> tuple:
    """``(spec, cells)``: what robot ``M.robot_id`` believes it has seen, ``seen`` (its
    coverage in its own frame), with the landmarks of its (fused) map ``M`` as obstacles,
    on a grid of its frame's lattice around all of it and the robot's position."""
    obstacles = map_obstacles(M)
    x, y = float(M.x[0]), float(M.x[1])
    lo = np.array([x, y])
    hi = lo.copy()
    if seen is not None and not seen.is_empty:
        b = seen.bounds
        lo, hi = np.minimum(lo, b[:2]), np.maximum(hi, b[2:])
    if len(obstacles.radii):
        r = obstacles.radii[:, None]
        lo = np.minimum(lo, (np.minimum(obstacles.starts, obstacles.ends) - r).min(axis=0))
        hi = np.maximum(hi, (np.maximum(obstacles.starts, obstacles.ends) + r).max(axis=0))
    spec = grid_around((lo[0], lo[1], hi[0], hi[1]), resolution)
    return spec, rasterise(spec, seen, obstacles)


def belief_grid_of_cells(
    M, cells: np.ndarray, cell: float, union=None, max_cells: int = MAX_CELLS
) -> tuple:
    """:func:`belief_grid` of a coverage held as seen cells (``cells``: unique ``(n, 2)``
    integer ``(i, j)``, cell ``(i, j)`` the square ``[i c, (i + 1) c] x [j c, (j + 1) c]``
    of the frame, :class:`maslam_robot.coverage_grid.GridCoverage`), at the cells' own
    resolution ``cell``: the same grid as ``belief_grid(M, union of the cells, cell)``
    (the lattices coincide and no centre lies on a cell's side), written from the cells
    directly instead of scanning the union's rings. A grid coarsened above
    :data:`MAX_CELLS` has its centres on the cells' corners: then ``union()`` (a
    callable giving the cells' union) is rasterised as :func:`belief_grid` does
    (``max_cells``: :func:`grid_around`'s)."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    c = float(cell)
    obstacles = map_obstacles(M)
    x, y = float(M.x[0]), float(M.x[1])
    lo = np.array([x, y])
    hi = lo.copy()
    if len(cells):
        lo = np.minimum(lo, cells.min(axis=0) * c)
        hi = np.maximum(hi, (cells.max(axis=0) + 1) * c)
    if len(obstacles.radii):
        r = obstacles.radii[:, None]
        lo = np.minimum(lo, (np.minimum(obstacles.starts, obstacles.ends) - r).min(axis=0))
        hi = np.maximum(hi, (np.maximum(obstacles.starts, obstacles.ends) + r).max(axis=0))
    spec = grid_around((lo[0], lo[1], hi[0], hi[1]), c, max_cells)
    if spec.resolution != c:
        if union is None:
            raise ValueError("a coarsened grid needs the cells' union")
        return spec, rasterise(spec, union(), obstacles)
    out = np.full((spec.height, spec.width), UNKNOWN, dtype=np.int8)
    i0, j0 = round(spec.origin_x / c), round(spec.origin_y / c)
    out[cells[:, 1] - j0, cells[:, 0] - i0] = FREE
    _mark_obstacles(out, spec, obstacles)
    return spec, out
