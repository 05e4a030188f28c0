"""Safe moves (the paper's tentativeMove, 3.4) with margins in standard deviations.

Pure numpy, in the robot's own frame. A MOVE is safe (:func:`is_move_safe`) when the
disc swept by the robot along the move, the move lengthened by the overshoot
(``overshoot_sigma * distance``), the disc radius the robot radius plus ``pose_sigma``
(the robot's own position uncertainty), touches no known obstacle grown by its
position uncertainty (``obstacle_sigmas``, m) and leaves no wall of ``bounds``
(known in the own frame). Callers scale every sigma by ``safety_sigmas``.
Obstacles are capsules (:mod:`maslam_robot.geometry`).
"""

from __future__ import annotations

import numpy as np

from .geometry import closest_points_on_segments, obstacle_arrays, point_segments_distance

__all__ = [
    "position_sigma",
    "checked_sigmas",
    "free_distance",
    "max_safe_distance",
    "is_move_safe",
    "clearance",
    "first_contact",
]


def position_sigma(cov) -> np.ndarray:
    """sqrt of the largest eigenvalue of 2x2 covariance(s): (2, 2) -> scalar, (n, 2, 2) -> (n,)."""
    C = np.asarray(cov, dtype=float)
    a, b, c = C[..., 0, 0], 0.5 * (C[..., 0, 1] + C[..., 1, 0]), C[..., 1, 1]
    lam = 0.5 * (a + c) + np.sqrt(0.25 * (a - c) ** 2 + b**2)
    return np.sqrt(np.maximum(lam, 0.0))


def checked_sigmas(obstacle_sigmas, n) -> np.ndarray:
    """Per-obstacle sigmas (m) as an (n,) array; None -> zeros; ValueError if not finite, >= 0."""
    if obstacle_sigmas is None:
        return np.zeros(n)
    s = np.broadcast_to(np.asarray(obstacle_sigmas, dtype=float), (n,)).copy()
    if np.any(~np.isfinite(s)) or np.any(s < 0.0):
        raise ValueError("obstacle sigmas must be finite and >= 0")
    return s


def free_distance(
    start_in_own, headings, clearance: float, obstacles, obstacle_sigmas, bounds=None
) -> np.ndarray:
    """How far a disc of radius ``clearance`` can travel from ``start_in_own`` along each heading.

    Distance until the disc first touches an obstacle grown by its sigma
    (``obstacle_sigmas``, m) or a wall of ``bounds``; 0 when it touches already,
    ``inf`` when nothing is in the way. Exact (ray against capsules and box).
    """
    p = np.asarray(start_in_own, dtype=float).reshape(-1)[:2]
    h = np.atleast_1d(np.asarray(headings, dtype=float))
    u = np.stack([np.cos(h), np.sin(h)], axis=-1)  # (m, 2)
    A, B, r = obstacle_arrays(obstacles)
    rho = r + checked_sigmas(obstacle_sigmas, len(r)) + float(clearance)  # (n,)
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
            ok = (
                seg[None, :]
                & (un != 0.0)
                & (t >= 0.0)
                & (proj >= 0.0)
                & (proj <= L[None, :])
                & (t < best)
            )
            best = np.where(ok, t, best)
        # Already touching: no move at all is free.
        d0 = point_segments_distance(p[None, :], A, B)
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


def max_safe_distance(
    pose_in_own,
    robot_radius: float,
    overshoot_sigma: float,
    obstacles,
    obstacle_sigmas,
    bounds=None,
    pose_sigma: float = 0.0,
    headings=None,
) -> np.ndarray:
    """Longest commanded move that :func:`is_move_safe`
    accepts, per heading (default: the pose's)."""
    pose = np.asarray(pose_in_own, dtype=float)
    hs = pose[2] if headings is None else headings
    free = free_distance(
        pose[:2], hs, float(robot_radius) + float(pose_sigma), obstacles, obstacle_sigmas, bounds
    )
    return free / (1.0 + float(overshoot_sigma))


def is_move_safe(
    pose_in_own,
    distance: float,
    robot_radius: float,
    overshoot_sigma: float,
    obstacles,
    obstacle_sigmas,
    bounds=None,
    pose_sigma: float = 0.0,
) -> bool:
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
    free = free_distance(
        pose[:2],
        pose[2],
        float(robot_radius) + float(pose_sigma),
        obstacles,
        obstacle_sigmas,
        bounds,
    )[0]
    length = float(distance) * (1.0 + float(overshoot_sigma))
    # free == 0 means touching at the start: then no move, not even 0, is safe.
    return bool(free > 0.0 and length <= free)


def clearance(points, obstacles, sigmas, disc_radius: float, bounds) -> np.ndarray:
    """Signed gap between discs (radius ``disc_radius``) at points and the obstacles
    (capsules) grown by ``sigmas``, and the walls of ``bounds``."""
    A, B, r = obstacle_arrays(obstacles)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    gap = np.full(len(pts), np.inf)
    if len(r):
        d = point_segments_distance(pts[:, None, :], A[None], B[None])
        gap = (d - (r + sigmas)[None, :]).min(axis=1)
    if bounds is not None:
        xmin, ymin, xmax, ymax = bounds
        wall = np.minimum.reduce(
            [pts[:, 0] - xmin, xmax - pts[:, 0], pts[:, 1] - ymin, ymax - pts[:, 1]]
        )
        gap = np.minimum(gap, wall)
    return gap - disc_radius


def first_contact(start_in_own, heading: float, disc_radius: float, obstacles, bounds=None):
    """What a disc of radius ``disc_radius`` moving from ``start_in_own`` along
    ``heading`` touches first, by the nominal geometry (no sigmas).

    ``obstacles``: capsules (point, radius, half_extent) or arrays. Returns
    ``(kind, index, distance)``: ``("obstacle", i, t)`` for obstacle i, ``("wall", w, t)``
    for a wall of ``bounds`` (w: 0 xmin, 1 ymin, 2 xmax, 3 ymax), or None when nothing is
    ever touched. ``t`` is 0 when the disc touches already.
    """
    A, B, r = obstacle_arrays(obstacles)
    best = None
    p0 = np.asarray(start_in_own, dtype=float).reshape(-1)[:2]
    u0 = np.array([np.cos(heading), np.sin(heading)])
    for i in range(len(r)):
        q = closest_points_on_segments(p0, A[i], B[i])
        if np.hypot(*(p0 - q)) <= r[i] + disc_radius and float(u0 @ (q - p0)) <= 0.0:
            continue  # touching it already, but moving away from it
        t = float(
            free_distance(
                start_in_own,
                heading,
                disc_radius,
                (A[i : i + 1], B[i : i + 1], r[i : i + 1]),
                None,
            )[0]
        )
        if np.isfinite(t) and (best is None or t < best[2]):
            best = ("obstacle", i, t)
    if bounds is not None:
        p = np.asarray(start_in_own, dtype=float).reshape(-1)[:2]
        u = np.array([np.cos(heading), np.sin(heading)])
        lo = np.array([bounds[0], bounds[1]], dtype=float) + disc_radius
        hi = np.array([bounds[2], bounds[3]], dtype=float) - disc_radius
        for axis in (0, 1):
            if u[axis] > 0.0:
                w, t = 2 + axis, (hi[axis] - p[axis]) / u[axis]
            elif u[axis] < 0.0:
                w, t = axis, (lo[axis] - p[axis]) / u[axis]
            else:
                continue
            t = max(float(t), 0.0)
            if best is None or t < best[2]:
                best = ("wall", w, t)
    return best
