"""Path planning over what a robot believes free: shortest grid paths as MOVE/TURN commands.

Pure numpy/scipy, in the robot's own frame (m, rad). Used to reach a gathering task's
way-point (:mod:`maslam_robot.gather`, issue 16) through the known map, with the same
safety margins as exploration (:mod:`maslam_robot.safety`), not along straight lines.

Model
-----
The robot is a disc of radius ``robot_radius``; it believes an obstacle (capsule, see
:mod:`maslam_robot.geometry`) lies where its map puts it, give or take its position std
``obstacle_sigmas`` (m, per obstacle), and itself where its pose says, give or take
``pose_sigma`` (m, sqrt of the largest eigenvalue of its position covariance). A point
``p`` is *safe* when the disc of radius ``robot_radius + k * pose_sigma`` centred there
touches no obstacle grown by ``k * sigma`` and no wall of ``bounds``:
``clearance(p) = min(dist(p, axis_i) - r_i - k sigma_i, dist(p, walls)) - robot_radius
- k pose_sigma > 0`` (:func:`maslam_robot.safety.clearance`, the gap exploration uses).

Grid: cells of side ``h`` over ``bounds``, centres ``c``. A cell is *free* when
``clearance(c) > h * sqrt(2) / 2``. Every point of an edge between two 8-neighbour
centres (length <= h sqrt(2)) lies within ``h sqrt(2) / 2`` of one of its ends, and
clearance is 1-Lipschitz, so a path of free centres keeps ``clearance > 0`` everywhere
along it: the grid is conservative by half a cell diagonal, never optimistic.

Search: Dijkstra (:func:`scipy.sparse.csgraph.dijkstra`) over the free cells, 8- or
4-connected, edge costs ``h`` and ``h sqrt(2)``; the goal is the set of free cells within
``goal_radius`` of the way-point (a robot needs to be *near* it, and others may already
stand on it), the nearest by path length wins. The robot's start joins the grid through
a free cell whose segment from the start is checked exactly against the grown obstacles
(a robot that exploration left at its margin may stand in a cell that is not free).

Commands: the cell path, merged into straight runs, then per leg a TURN (wrapped to
(-pi, pi]) when the heading differs by more than ``turn_tolerance`` and MOVEs of at
most ``step`` m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Tuple

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from .geometry import _segment_segments_distance, obstacle_arrays, point_segments_distance
from .models import MOVE, TURN, wrap_angle
from .safety import checked_sigmas, clearance

__all__ = [
    "PlanOptions",
    "Plan",
    "FreeGrid",
    "free_grid",
    "grid_shortest_path",
    "plan_path",
    "segment_clearance",
    "commands_along",
    "REACHED",
    "UNREACHABLE",
    "REFUSED",
]

REACHED = "ok"
UNREACHABLE = "unreachable"
REFUSED = "refused"

_SQRT2 = math.sqrt(2.0)


@dataclass(frozen=True)
class PlanOptions:
    """resolution : grid cell side h, m.  step : longest MOVE, m.
    k_sigma : margins in standard deviations (exploration's ``safety_sigmas``).
    connectivity : 8 (diagonals allowed) or 4.  turn_tolerance : rad, smaller heading
    differences are not turned for.  start_search_cells : how far (in cells) the start
    may be from the cell it joins the grid through."""

    resolution: float = 0.25
    step: float = 1.0
    k_sigma: float = 1.0
    connectivity: int = 8
    turn_tolerance: float = 1e-6
    start_search_cells: int = 3

    def __post_init__(self):
        if not (self.resolution > 0.0 and self.step > 0.0 and self.k_sigma >= 0.0):
            raise ValueError("need resolution > 0, step > 0, k_sigma >= 0")
        if self.connectivity not in (4, 8):
            raise ValueError("connectivity must be 4 or 8")


@dataclass(frozen=True)
class FreeGrid:
    """Cells over ``bounds`` (own frame): ``free[row, col]``, centres ``xs[col]``, ``ys[row]``."""

    bounds: Tuple[float, float, float, float]
    resolution: float
    xs: np.ndarray
    ys: np.ndarray
    free: np.ndarray  # (ny, nx) bool
    gap: np.ndarray  # (ny, nx) clearance of the centre, m

    def centre(self, cell: Tuple[int, int]) -> np.ndarray:
        return np.array([self.xs[cell[1]], self.ys[cell[0]]])


@dataclass(frozen=True)
class Plan:
    """``status``: REACHED (a path), UNREACHABLE (no free path to the goal), or REFUSED
    (``reason`` says why: goal in an obstacle or out of the arena, start not safe).
    ``waypoints`` (k, 2) from the start to the goal cell, own frame; ``commands``
    ((MOVE|TURN, amount), ...); ``length`` m."""

    status: str
    reason: str = ""
    waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    commands: tuple = ()
    length: float = math.inf


def _margins(obstacles, obstacle_sigmas, robot_radius, pose_sigma, k_sigma):
    caps = obstacle_arrays(obstacles)
    sig = k_sigma * checked_sigmas(obstacle_sigmas, len(caps.radii))
    disc = float(robot_radius) + k_sigma * float(pose_sigma)
    return caps, sig, disc


def free_grid(
    bounds,
    obstacles,
    obstacle_sigmas,
    robot_radius: float,
    pose_sigma: float = 0.0,
    options: PlanOptions = PlanOptions(),
) -> FreeGrid:
    """The grid of cells the robot believes free (module docstring), in its own frame."""
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    if not (xmax > xmin and ymax > ymin and all(map(math.isfinite, (xmin, ymin, xmax, ymax)))):
        raise ValueError(f"bounds must be finite with xmax > xmin, ymax > ymin, got {bounds}")
    h = float(options.resolution)
    nx = max(1, int(math.floor((xmax - xmin) / h)))
    ny = max(1, int(math.floor((ymax - ymin) / h)))
    # Centre the cells in the box so both walls get the same slack.
    xs = xmin + 0.5 * ((xmax - xmin) - nx * h) + h * (np.arange(nx) + 0.5)
    ys = ymin + 0.5 * ((ymax - ymin) - ny * h) + h * (np.arange(ny) + 0.5)
    caps, sig, disc = _margins(
        obstacles, obstacle_sigmas, robot_radius, pose_sigma, options.k_sigma
    )
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X.ravel(), Y.ravel()], axis=1)
    flat = np.empty(len(pts))
    for lo in range(0, len(pts), 4096):  # chunks: cells x obstacles stays small
        flat[lo : lo + 4096] = clearance(
            pts[lo : lo + 4096], caps, sig, disc, (xmin, ymin, xmax, ymax)
        )
    gap = flat.reshape(ny, nx)
    return FreeGrid((xmin, ymin, xmax, ymax), h, xs, ys, gap > h * _SQRT2 / 2.0, gap)


def _offsets(connectivity: int):
    four = [(0, 1, 1.0), (1, 0, 1.0), (0, -1, 1.0), (-1, 0, 1.0)]
    diag = [(1, 1, _SQRT2), (1, -1, _SQRT2), (-1, 1, _SQRT2), (-1, -1, _SQRT2)]
    return four + (diag if connectivity == 8 else [])


def _graph(free: np.ndarray, h: float, connectivity: int) -> csr_matrix:
    ny, nx = free.shape
    index = np.arange(ny * nx).reshape(ny, nx)
    rows, cols, costs = [], [], []
    for dr, dc, c in _offsets(connectivity):
        r0, r1 = max(0, -dr), min(ny, ny - dr)
        c0, c1 = max(0, -dc), min(nx, nx - dc)
        a = free[r0:r1, c0:c1] & free[r0 + dr : r1 + dr, c0 + dc : c1 + dc]
        rows.append(index[r0:r1, c0:c1][a])
        cols.append(index[r0 + dr : r1 + dr, c0 + dc : c1 + dc][a])
        costs.append(np.full(int(a.sum()), c * h))
    return csr_matrix(
        (np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))),
        shape=(ny * nx, ny * nx),
    )


def grid_shortest_path(
    free: np.ndarray, start: Tuple[int, int], goals, h: float = 1.0, connectivity: int = 8
) -> Tuple[Optional[List[Tuple[int, int]]], float]:
    """Shortest path of free cells ``(row, col)`` from ``start`` to the nearest of ``goals``.

    Returns ``(cells, length)``, or ``(None, inf)`` when no goal is reachable. The start
    and every cell on the path are free; moves go to the 4 or 8 neighbours.
    """
    free = np.asarray(free, dtype=bool)
    ny, nx = free.shape
    goal_idx = np.array([r * nx + c for r, c in goals if free[r, c]], dtype=int)
    if not free[start] or len(goal_idx) == 0:
        return None, math.inf
    s = start[0] * nx + start[1]
    dist, pred = dijkstra(_graph(free, h, connectivity), indices=s, return_predecessors=True)
    best = goal_idx[np.argmin(dist[goal_idx])]
    if not np.isfinite(dist[best]):
        return None, math.inf
    path = [int(best)]
    while path[-1] != s:
        path.append(int(pred[path[-1]]))
    return [(i // nx, i % nx) for i in reversed(path)], float(dist[best])


def segment_clearance(p, q, obstacles, obstacle_sigmas, disc_radius: float, bounds) -> float:
    """Least clearance (m) of a disc of ``disc_radius`` swept from ``p`` to ``q``: exact.

    Obstacles grown by ``obstacle_sigmas`` (already scaled); walls of ``bounds``.
    """
    A, B, r = obstacle_arrays(obstacles)
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    gap = math.inf
    if len(r):
        d = _segment_segments_distance(p, q, A, B)
        gap = float(np.min(d - r - checked_sigmas(obstacle_sigmas, len(r))))
    xmin, ymin, xmax, ymax = bounds
    for pt in (p, q):  # the walls are convex: the extreme is at an end
        gap = min(gap, pt[0] - xmin, xmax - pt[0], pt[1] - ymin, ymax - pt[1])
    return gap - float(disc_radius)


def _join_start(grid: FreeGrid, start_xy, caps, sig, disc, reach: int):
    """Free cells near the start whose straight segment from it is safe, nearest first."""
    j = int(np.argmin(np.abs(grid.xs - start_xy[0])))
    i = int(np.argmin(np.abs(grid.ys - start_xy[1])))
    ny, nx = grid.free.shape
    candidates = []
    for r in range(max(0, i - reach), min(ny, i + reach + 1)):
        for c in range(max(0, j - reach), min(nx, j + reach + 1)):
            if grid.free[r, c]:
                d = float(np.hypot(grid.xs[c] - start_xy[0], grid.ys[r] - start_xy[1]))
                candidates.append((d, r, c))
    for d, r, c in sorted(candidates):
        if segment_clearance(start_xy, grid.centre((r, c)), caps, sig, disc, grid.bounds) > 0:
            return (r, c)
    return None


def commands_along(waypoints, heading: float, step: float, turn_tolerance: float = 1e-6) -> tuple:
    """(MOVE|TURN, amount) commands that drive from ``waypoints[0]`` with ``heading``
    through every way-point: per leg a TURN (wrapped) if needed, then MOVEs <= ``step``."""
    cmds = []
    phi = float(heading)
    W = np.asarray(waypoints, dtype=float)
    for a, b in zip(W[:-1], W[1:]):
        d = b - a
        length = float(np.hypot(d[0], d[1]))
        if length <= 0.0:
            continue
        turn = wrap_angle(math.atan2(d[1], d[0]) - phi)
        if abs(turn) > turn_tolerance:
            cmds.append((TURN, float(turn)))
            phi = wrap_angle(phi + turn)
        n = int(math.ceil(length / step - 1e-12))
        cmds.extend((MOVE, length / n) for _ in range(n))
    return tuple(cmds)


def _straight_runs(points: np.ndarray) -> np.ndarray:
    """Drop way-points in the middle of straight runs (same direction in and out)."""
    if len(points) <= 2:
        return points
    keep = [0]
    for k in range(1, len(points) - 1):
        u = points[k] - points[keep[-1]]
        v = points[k + 1] - points[k]
        if abs(u[0] * v[1] - u[1] * v[0]) > 1e-9 or float(u @ v) <= 0.0:
            keep.append(k)
    keep.append(len(points) - 1)
    return points[keep]


def plan_path(
    pose_in_own,
    waypoint_in_own,
    goal_radius: float,
    bounds,
    obstacles,
    obstacle_sigmas,
    robot_radius: float,
    pose_sigma: float = 0.0,
    options: PlanOptions = PlanOptions(),
    grid: Optional[FreeGrid] = None,
) -> Plan:
    """Plan from ``pose_in_own`` (x, y, phi) to within ``goal_radius`` of the way-point.

    REFUSED when the way-point is not finite, outside ``bounds`` or inside a known
    obstacle grown by the robot radius and both uncertainties (then no robot could stand
    there), or the start cannot join the grid safely; UNREACHABLE when no path of free
    cells reaches the goal disc. ``grid``: a :func:`free_grid` of the same arguments, to
    plan many times over one map.
    """
    pose = np.asarray(pose_in_own, dtype=float)
    w = np.asarray(waypoint_in_own, dtype=float)
    if w.shape != (2,) or not np.all(np.isfinite(w)) or not np.all(np.isfinite(pose)):
        return Plan(REFUSED, "way-point or pose not finite")
    if not (goal_radius > 0.0 and math.isfinite(goal_radius)):
        return Plan(REFUSED, "goal radius must be finite and > 0")
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    if not (xmin <= w[0] <= xmax and ymin <= w[1] <= ymax):
        return Plan(REFUSED, "way-point outside the arena")
    caps, sig, disc = _margins(
        obstacles, obstacle_sigmas, robot_radius, pose_sigma, options.k_sigma
    )
    if len(caps.radii):
        d = point_segments_distance(w[None, :], caps.starts, caps.ends)  # (n,)
        inside = np.flatnonzero(d - caps.radii - sig - disc <= 0.0)
        if len(inside):
            return Plan(REFUSED, f"way-point inside obstacle {int(inside[0])} (grown by margins)")
    if grid is None:
        grid = free_grid(bounds, caps, obstacle_sigmas, robot_radius, pose_sigma, options)
    start = _join_start(grid, pose[:2], caps, sig, disc, options.start_search_cells)
    if start is None:
        return Plan(REFUSED, "start not safe: no free cell joins it")
    X, Y = np.meshgrid(grid.xs, grid.ys)
    in_goal = np.hypot(X - w[0], Y - w[1]) <= goal_radius
    goals = list(zip(*np.nonzero(in_goal & grid.free)))
    cells, length = grid_shortest_path(
        grid.free, start, goals, grid.resolution, options.connectivity
    )
    if cells is None:
        return Plan(UNREACHABLE, "no free path to the goal")
    pts = np.array([pose[:2]] + [grid.centre(c) for c in cells])
    leg0 = float(np.hypot(*(pts[1] - pts[0])))
    pts = _straight_runs(pts)
    cmds = commands_along(pts, float(pose[2]), options.step, options.turn_tolerance)
    return Plan(REACHED, "", pts, cmds, length + leg0)
