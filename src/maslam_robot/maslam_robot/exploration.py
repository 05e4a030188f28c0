"""Exploration of MASLAM robots: the greedy next command (the paper's FindAll, 3.4).

Pure numpy/shapely, in the robot's own frame; the robot core calls
:func:`choose_command` once per turn with its fused map, its coverage
(:mod:`maslam_robot.coverage`) and :class:`ExploreOptions`.

Model
-----
Greedy: for candidate headings, the new area the seen area
(:func:`maslam_robot.coverage.seen_areas`) at the end of a safe move
(:mod:`maslam_robot.safety`) would add to the coverage, minus a penalty proportional
to the turn (a turn costs heading error and a round). MOVE when the current heading
wins, else TURN towards the winner (the next turn then MOVEs). With nothing new nearby:
down a grid distance field towards the nearest uncovered region reachable through free
space (:func:`frontier_field`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np
import shapely
from shapely.geometry import Polygon

from . import models
from .coverage import seen_areas
from .coverage_grid import GridCoverage
from .geometry import obstacle_arrays
from .safety import checked_sigmas, clearance, free_distance, position_sigma
from .visibility import polygonal

__all__ = ["ExploreOptions", "choose_command", "frontier_field", "FrontierField"]


@dataclass(frozen=True)
class ExploreOptions:
    """How a FindAll robot explores: its geometry, its noise and the greedy rule's knobs.

    All lengths in m, angles in rad, in the robot's own frame.

    sensor_range, robot_radius : m.  motion : the robot's fractional motion noise.
    bounds : (xmin, ymin, xmax, ymax) walls, or None.
    step : longest move, m.  n_headings : candidate headings, evenly spaced from phi.
    keep_heading_bonus : penalty of turning, as a fraction of ``2 * sensor_range * step``
        (the area a step into unseen land adds) per pi radians of turn.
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
    safety_sigmas : margins in standard deviations (pose, overshoot, obstacles); the
        paper's tentativeMove uses 1.
    """

    sensor_range: float
    robot_radius: float
    motion: models.MotionNoise
    bounds: Optional[Tuple[float, float, float, float]] = None
    step: float = 1.0
    n_headings: int = 16
    keep_heading_bonus: float = 0.25
    seen_n_sigma: float = 2.0
    min_step: Optional[float] = None
    min_gain: Optional[float] = None
    frontier_cells: int = 64
    candidate_circle_segments: int = 16
    fallback_turn: float = math.pi / 2
    escape: bool = True
    safety_sigmas: float = 1.0

    def __post_init__(self):
        if not (
            self.step > 0.0
            and self.n_headings >= 1
            and self.sensor_range > 0.0
            and self.robot_radius >= 0.0
        ):
            raise ValueError("need step > 0, n_headings >= 1, sensor_range > 0, robot_radius >= 0")


def choose_command(
    pose,
    P_pose,
    obstacles,
    obstacle_covs,
    coverage_union,
    options: ExploreOptions,
    rng: Optional[np.random.Generator] = None,
    info: Optional[dict] = None,
) -> Tuple[int, float]:
    """Next command of a FindAll robot: ``(models.MOVE, metres)`` or ``(models.TURN, radians)``.

    Parameters (all in the own frame)
    ----------
    pose : (3,) estimated (x, y, phi).  P_pose : (3, 3) its covariance.
    obstacles : known obstacles, (point, radius, half_extent) each, estimated.
    obstacle_covs : (n, 2, 2) covariances of the obstacles' points, or None.
    coverage_union : geometry already seen (e.g. ``Coverage.union()``).
    options : :class:`ExploreOptions`.
    rng : only to break exact ties and pick the fallback turn's sign; None: deterministic.
    info : optional dict, filled with diagnostics (gains, scores, reason).

    Every MOVE returned is safe by :func:`~maslam_robot.safety.is_move_safe` with
    ``overshoot_sigma = safety_sigmas * motion.forward`` and ``pose_sigma`` =
    ``safety_sigmas`` :func:`~maslam_robot.safety.position_sigma` of ``P_pose[:2, :2]``,
    except escape moves (see :class:`ExploreOptions`).
    """
    o = options
    sensor_range, robot_radius, bounds, step = o.sensor_range, o.robot_radius, o.bounds, o.step
    n_headings, safety_sigmas = o.n_headings, o.safety_sigmas
    pose = np.asarray(pose, dtype=float).reshape(3)
    x, y, phi = pose
    A, B, r = obstacle_arrays(obstacles)
    n_obs = len(r)
    if obstacle_covs is None or n_obs == 0:
        sig = np.zeros(n_obs)
    else:
        sig = position_sigma(np.asarray(obstacle_covs, dtype=float).reshape(n_obs, 2, 2))
    pose_sigma = safety_sigmas * float(position_sigma(np.asarray(P_pose, dtype=float)[:2, :2]))
    s_f = safety_sigmas * float(o.motion.forward)
    sig_seen = sig
    sig = safety_sigmas * sig  # margins of the safety checks below
    a_ref = 2.0 * sensor_range * step
    min_step = 0.1 * step if o.min_step is None else float(o.min_step)
    min_gain = 0.1 * a_ref if o.min_gain is None else float(o.min_gain)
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
        if o.escape and free.max() <= 0.0:
            # Inflated robot touches something already: get out along the nominal geometry.
            nominal_free = free_distance(
                (x, y), headings, robot_radius, caps, np.zeros(n_obs), bounds
            )
            d_esc = np.minimum(step, nominal_free / (1.0 + s_f) * (1.0 - 1e-9))
            ends = np.array([x, y]) + d_esc[:, None] * u
            gain = (
                clearance(ends, caps, sig, robot_radius + pose_sigma, bounds)
                - clearance([(x, y)], caps, sig, robot_radius + pose_sigma, bounds)[0]
            )
            ok = (d_esc >= min_step) & (gain > 0.0)
            if np.any(ok):
                g = np.where(ok, gain, -np.inf)
                i = 0 if ok[0] and g[0] >= 0.9 * g.max() else int(np.argmax(g))
                info["reason"] = "escape"
                return turn_or_move(i, d_esc[i])
        info["reason"] = "nothing safe"
        return models.TURN, signed(float(o.fallback_turn))

    # New area the seen area at each safe end point would add.
    idx = np.flatnonzero(safe)
    ends = np.array([x, y]) + dist[idx, None] * u[idx]
    # Predictions only: coarser arcs (still circumscribed, so never over-optimistic).
    views = seen_areas(
        ends,
        sensor_range,
        caps,
        sig_seen,
        bounds,
        n_sigma=o.seen_n_sigma,
        circle_segments=o.candidate_circle_segments,
    )
    grid = coverage_union if isinstance(coverage_union, GridCoverage) else None
    cov = polygonal(coverage_union) if coverage_union is not None and grid is None else Polygon()
    views_arr = np.array(views, dtype=object)
    if grid is not None:  # sharing lean: the seen cells (coverage_grid.py)
        new_area = grid.uncovered_areas(views)
    elif cov.is_empty:
        new_area = shapely.area(views_arr)
    else:
        # The coverage clipped around each view: differences with far fewer vertices.
        # (intersection with a box, not clip_by_rect: GEOS's clip can emit 3-point rings)
        boxes = shapely.box(
            ends[:, 0] - sensor_range,
            ends[:, 1] - sensor_range,
            ends[:, 0] + sensor_range,
            ends[:, 1] + sensor_range,
        )
        near_cov = shapely.intersection(cov, boxes)
        new_area = shapely.area(shapely.difference(views_arr, near_cov))
    gain = np.full(n_headings, -np.inf)
    gain[idx] = new_area
    penalty = o.keep_heading_bonus * a_ref * np.abs(dphi) / math.pi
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
        field = frontier_field(
            coverage_union,
            caps,
            sig,
            bounds,
            robot_radius + pose_sigma,
            o.seen_n_sigma * sig_seen,
            max_cells=o.frontier_cells,
        )
    if field is None:
        info["reason"] = "explored"
        return models.TURN, signed(float(o.fallback_turn))
    d_end = np.where(safe, field.distance_at(np.array([x, y]) + dist[:, None] * u), np.inf)
    info.update(frontier_distances=d_end)
    if not np.isfinite(d_end).any():
        info["reason"] = "frontier unreachable"
        return models.TURN, signed(float(o.fallback_turn))
    best = d_end.min()
    i = (
        0 if d_end[0] <= best + field.cell else int(np.argmin(d_end))
    )  # keep heading if about as good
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


def frontier_field(
    coverage_union,
    obstacles,
    obstacle_sigmas,
    bounds,
    robot_radius: float,
    seen_grow=0.0,
    max_cells: int = 64,
) -> Optional[FrontierField]:
    """Distance field to the frontier on a grid over ``bounds`` (own frame); None if all is
    covered.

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
    nx, ny = (
        max(1, int(math.ceil((xmax - xmin) / cell))),
        max(1, int(math.ceil((ymax - ymin) / cell))),
    )
    cx = xmin + (np.arange(nx) + 0.5) * cell
    cy = ymin + (np.arange(ny) + 0.5) * cell
    A, B, r = obstacle_arrays(obstacles)
    sig = checked_sigmas(obstacle_sigmas, len(r))
    free = np.ones((ny, nx), dtype=bool)
    free[:, (cx - xmin <= robot_radius) | (xmax - cx <= robot_radius)] = False
    free[(cy - ymin <= robot_radius) | (ymax - cy <= robot_radius), :] = False
    seen_grow = np.broadcast_to(np.asarray(seen_grow, dtype=float), r.shape)
    blocked, unseeable = _raster_capsules(
        cx, cy, A, B, [r + sig + robot_radius, r + seen_grow + 0.5 * cell]
    )
    free &= ~blocked
    target = free & ~unseeable
    target = target.ravel()
    X, Y = np.meshgrid(cx, cy)
    pts = np.stack([X.ravel(), Y.ravel()], axis=-1)
    if isinstance(coverage_union, GridCoverage) and target.any():  # sharing lean: cells
        idx = np.flatnonzero(target)
        eps = 0.15 * cell
        unc = np.ones(len(idx), dtype=bool)
        for dx, dy in ((eps, eps), (-eps, eps)):
            unc &= ~coverage_union.covers_xy(pts[idx, 0] + dx, pts[idx, 1] + dy)
        target[idx] = unc
    cov = (
        polygonal(coverage_union)
        if coverage_union is not None and not isinstance(coverage_union, GridCoverage)
        else Polygon()
    )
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
