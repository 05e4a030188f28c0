"""Path planner (maslam_robot.planner) against brute force: BFS and Floyd-Warshall shortest
paths on small grids, free cells against shapely distances, plans sampled densely
against the grown margins, commands replayed to the goal, refusals and unreachable goals."""

import math
from collections import deque

import numpy as np
import pytest
from shapely.geometry import LineString, Point

from maslam_robot.models import MOVE, TURN
from maslam_robot.planner import (
    REACHED,
    REFUSED,
    UNREACHABLE,
    PlanOptions,
    free_grid,
    grid_shortest_path,
    plan_path,
)

BOUNDS = (0.0, 0.0, 10.0, 8.0)


def _bfs(free, start, goals):
    """Steps of the shortest 4-connected path (plain BFS), or None."""
    ny, nx = free.shape
    seen = {start: 0}
    queue = deque([start])
    goals = set(goals)
    while queue:
        cell = queue.popleft()
        if cell in goals:
            return seen[cell]
        r, c = cell
        for nr, nc in ((r + 1, c), (r - 1, c), (r, c + 1), (r, c - 1)):
            if 0 <= nr < ny and 0 <= nc < nx and free[nr, nc] and (nr, nc) not in seen:
                seen[(nr, nc)] = seen[cell] + 1
                queue.append((nr, nc))
    return None


def _floyd(free):
    """All-pairs 8-connected shortest lengths by Floyd-Warshall (cells flattened)."""
    ny, nx = free.shape
    n = ny * nx
    D = np.full((n, n), np.inf)
    np.fill_diagonal(D, 0.0)
    for r in range(ny):
        for c in range(nx):
            if not free[r, c]:
                continue
            for dr in (-1, 0, 1):
                for dc in (-1, 0, 1):
                    nr, nc = r + dr, c + dc
                    if (dr or dc) and 0 <= nr < ny and 0 <= nc < nx and free[nr, nc]:
                        D[r * nx + c, nr * nx + nc] = math.hypot(dr, dc)
    for k in range(n):
        D = np.minimum(D, D[:, k : k + 1] + D[k : k + 1, :])
    return D


def _check_path(free, cells, start, connectivity):
    assert cells[0] == start
    for (r0, c0), (r1, c1) in zip(cells[:-1], cells[1:]):
        step = (abs(r1 - r0), abs(c1 - c0))
        assert step in ((0, 1), (1, 0)) + (((1, 1),) if connectivity == 8 else ())
    assert all(free[c] for c in cells)


@pytest.mark.parametrize("seed", range(40))
def test_grid_search_matches_bfs_and_floyd(seed):
    rng = np.random.default_rng(seed)
    ny, nx = rng.integers(3, 8, size=2)
    free = rng.random((ny, nx)) > 0.3
    cells = list(zip(*np.nonzero(free)))
    if len(cells) < 2:
        pytest.skip("too few free cells")
    start = cells[rng.integers(len(cells))]
    goals = [cells[i] for i in rng.choice(len(cells), size=min(3, len(cells)), replace=False)]
    path4, length4 = grid_shortest_path(free, start, goals, 1.0, connectivity=4)
    steps = _bfs(free, start, goals)
    if steps is None:
        assert path4 is None and length4 == math.inf
    else:
        assert length4 == pytest.approx(steps)
        assert len(path4) == steps + 1 and path4[-1] in goals
        _check_path(free, path4, start, 4)
    D = _floyd(free)
    best = min(D[start[0] * nx + start[1], g[0] * nx + g[1]] for g in goals)
    path8, length8 = grid_shortest_path(free, start, goals, 0.5, connectivity=8)
    if not np.isfinite(best):
        assert path8 is None
    else:
        assert length8 == pytest.approx(0.5 * best)
        _check_path(free, path8, start, 8)
        walked = sum(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(path8, path8[1:]))
        assert 0.5 * walked == pytest.approx(length8)


def _random_obstacles(rng, n=6):
    obstacles = []
    for _ in range(n):
        p = rng.uniform([1.0, 1.0], [9.0, 7.0])
        if rng.random() < 0.5:
            obstacles.append((p, float(rng.uniform(0.2, 0.8)), np.zeros(2)))
        else:
            obstacles.append((p, 0.0, rng.uniform(-1.5, 1.5, size=2)))
    return obstacles


def _shape(obstacle):
    p, r, h = obstacle
    if np.any(h):
        return LineString([p - h, p + h]), r
    return Point(p), r


def _margin_gaps(points, obstacles, sigmas, disc, walls=True):
    """Clearance by shapely: distance to each capsule axis minus its grown radius."""
    gaps = []
    for x, y in points:
        g = min(x - BOUNDS[0], BOUNDS[2] - x, y - BOUNDS[1], BOUNDS[3] - y) if walls else np.inf
        for (geom, r), s in zip(map(_shape, obstacles), sigmas):
            g = min(g, geom.distance(Point(x, y)) - r - s)
        gaps.append(g - disc)
    return np.array(gaps)


@pytest.mark.parametrize("seed", range(4))
def test_free_cells_match_shapely_clearance(seed):
    rng = np.random.default_rng(100 + seed)
    obstacles = _random_obstacles(rng)
    sigmas = rng.uniform(0.0, 0.2, size=len(obstacles))
    options = PlanOptions(resolution=0.4, k_sigma=2.0)
    grid = free_grid(BOUNDS, obstacles, sigmas, 0.2, 0.05, options)
    X, Y = np.meshgrid(grid.xs, grid.ys)
    gaps = _margin_gaps(zip(X.ravel(), Y.ravel()), obstacles, 2.0 * sigmas, 0.2 + 2.0 * 0.05)
    expected = gaps.reshape(grid.free.shape) > 0.4 * math.sqrt(2) / 2
    assert np.array_equal(grid.free, expected)
    assert 0 < grid.free.sum() < grid.free.size


def _replay(pose, commands):
    x, y, phi = pose
    pts = [(x, y)]
    for kind, amount in commands:
        if kind == TURN:
            phi += amount
        else:
            x, y = x + amount * math.cos(phi), y + amount * math.sin(phi)
            pts.append((x, y))
    return np.array(pts)


def _dense(points, spacing=0.01):
    out = [points[0]]
    for a, b in zip(points[:-1], points[1:]):
        n = max(1, int(math.ceil(np.hypot(*(b - a)) / spacing)))
        out.extend(a + (b - a) * t for t in np.linspace(0, 1, n + 1)[1:])
    return np.array(out)


@pytest.mark.parametrize("seed", range(8))
def test_plans_keep_the_margins_and_reach_the_goal(seed):
    rng = np.random.default_rng(200 + seed)
    obstacles = _random_obstacles(rng)
    sigmas = rng.uniform(0.0, 0.1, size=len(obstacles))
    k, robot_r, pose_sigma = 1.5, 0.2, 0.05
    options = PlanOptions(resolution=0.25, step=0.7, k_sigma=k)
    disc = robot_r + k * pose_sigma
    reached = 0
    for _ in range(6):
        pts = rng.uniform([0.5, 0.5], [9.5, 7.5], size=(2, 2))
        gaps = _margin_gaps(pts, obstacles, k * sigmas, disc)
        goal_gap = _margin_gaps(pts[1:], obstacles, k * sigmas, disc, walls=False)[0]
        pose = (*pts[0], float(rng.uniform(-math.pi, math.pi)))
        plan = plan_path(
            pose, pts[1], 0.6, BOUNDS, obstacles, sigmas, robot_r, pose_sigma, options
        )
        if goal_gap <= 0.0:  # the goal point is inside an obstacle's grown margin
            assert plan.status == REFUSED and "inside obstacle" in plan.reason
            continue
        assert plan.status != REFUSED or gaps[0] <= 0.0  # else only a start in the margin
        if gaps[0] <= 0.0:
            continue  # a start in the margin may or may not join the grid
        if plan.status != REACHED:
            assert plan.status == UNREACHABLE
            continue
        reached += 1
        dense = _dense(plan.waypoints)
        assert _margin_gaps(dense, obstacles, k * sigmas, disc).min() > 0.0
        assert np.hypot(*(plan.waypoints[-1] - pts[1])) <= 0.6
        replayed = _replay(pose, plan.commands)
        assert np.allclose(replayed[-1], plan.waypoints[-1], atol=1e-9)
        assert all(a <= 0.7 + 1e-12 for kind, a in plan.commands if kind == MOVE)
        walked = np.sum(np.hypot(*np.diff(replayed, axis=0).T))
        assert walked == pytest.approx(plan.length)
    assert reached >= 1


def test_refusals_and_unreachable():
    wall = [(np.array([5.0, 4.0]), 0.1, np.array([0.0, 4.0]))]  # floor to ceiling at x = 5
    args = (BOUNDS, wall, None, 0.2)
    assert plan_path((1.0, 1.0, 0.0), (9.0, 4.0), 0.5, *args).status == UNREACHABLE
    refused = plan_path((1.0, 1.0, 0.0), (5.05, 4.0), 0.5, *args)
    assert refused.status == REFUSED and "inside obstacle 0" in refused.reason
    for goal in ((11.0, 4.0), (3.0, -0.1)):
        out = plan_path((1.0, 1.0, 0.0), goal, 0.5, *args)
        assert out.status == REFUSED and "outside the arena" in out.reason
    assert plan_path((1.0, 1.0, 0.0), (math.nan, 1.0), 0.5, *args).status == REFUSED
    assert plan_path((1.0, 1.0, 0.0), (3.0, 3.0), 0.0, *args).status == REFUSED
    # The same goal on the start's side is reached, around nothing: straight line length.
    plan = plan_path((1.0, 1.0, 0.0), (4.0, 5.0), 0.3, *args)
    assert plan.status == REACHED and plan.length <= 5.0 + 0.3 + 0.25 * math.sqrt(2)
