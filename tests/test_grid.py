"""Coverage grids (maslam_robot.grid) against brute force: every cell checked on its own,
the centre against the seen area by ray casting (even-odd over every ring, written here
from scratch) and the square against each obstacle by shapely's exact distance."""

import math

import numpy as np
import pytest
import shapely
from shapely.geometry import LineString, Point, Polygon, box

from conftest import WORLDS

from maslam_robot import entries, grid
from maslam_robot.geometry import obstacle_arrays

EDGE_TOL = 1e-9  # cells this close to a boundary may fall either way: not compared


def ray_cast_inside(x, y, rings) -> bool:
    """Even-odd rule: a ray from (x, y) towards +x crosses the rings' edges an odd
    number of times."""
    inside = False
    for ring in rings:
        for (x1, y1), (x2, y2) in zip(ring[:-1], ring[1:]):
            if (y1 > y) != (y2 > y):
                xc = x1 + (y - y1) * (x2 - x1) / (y2 - y1)
                if xc > x:
                    inside = not inside
    return inside


def rings_of(geom):
    out = []
    for poly in getattr(geom, "geoms", [geom]):
        if poly.is_empty:
            continue
        out.append(list(poly.exterior.coords))
        out.extend(list(r.coords) for r in poly.interiors)
    return out


def brute_force(spec, seen, obstacles):
    """(expected grid, mask of cells too close to a boundary to decide)."""
    rings = rings_of(seen) if seen is not None and not seen.is_empty else []
    boundary = seen.boundary if rings else None
    caps = obstacle_arrays(obstacles)
    axes = [
        Point(a) if np.allclose(a, b) else LineString([a, b])
        for a, b in zip(caps.starts, caps.ends)
    ]
    xe, ye = spec.column_edges(), spec.row_edges()
    expected = np.full((spec.height, spec.width), grid.UNKNOWN, dtype=np.int8)
    undecided = np.zeros((spec.height, spec.width), dtype=bool)
    for j in range(spec.height):
        for i in range(spec.width):
            cell = box(xe[i], ye[j], xe[i + 1], ye[j + 1])
            inner = box(
                xe[i] + EDGE_TOL, ye[j] + EDGE_TOL, xe[i + 1] - EDGE_TOL, ye[j + 1] - EDGE_TOL
            )
            outer = box(
                xe[i] - EDGE_TOL, ye[j] - EDGE_TOL, xe[i + 1] + EDGE_TOL, ye[j + 1] + EDGE_TOL
            )
            hit = False
            for axis, radius in zip(axes, caps.radii):
                # touching within rounding: the cell shrunk and grown a little disagree
                if (inner.distance(axis) <= radius) != (outer.distance(axis) <= radius):
                    undecided[j, i] = True
                hit |= cell.distance(axis) <= radius
            if hit:
                expected[j, i] = grid.OBSTACLE
                continue
            cx, cy = (xe[i] + xe[i + 1]) / 2, (ye[j] + ye[j + 1]) / 2
            if rings:
                if boundary.distance(Point(cx, cy)) <= EDGE_TOL:
                    undecided[j, i] = True
                if ray_cast_inside(cx, cy, rings):
                    expected[j, i] = grid.FREE
    return expected, undecided


def random_area(rng):
    """A union of random discs and boxes minus some random holes: a polygon with holes,
    or several."""
    parts = []
    for _ in range(rng.integers(1, 4)):
        c = rng.uniform(-3, 3, 2)
        if rng.random() < 0.5:
            parts.append(
                Point(c).buffer(rng.uniform(0.5, 2.5), quad_segs=int(rng.integers(2, 16)))
            )
        else:
            w, h = rng.uniform(0.3, 3.0, 2)
            parts.append(box(c[0] - w, c[1] - h, c[0] + w, c[1] + h))
    area = shapely.union_all(parts)
    for _ in range(rng.integers(0, 3)):
        c = rng.uniform(-3, 3, 2)
        area = area.difference(Point(c).buffer(rng.uniform(0.2, 1.0), quad_segs=4))
    return area


def random_obstacles(rng):
    out = []
    for _ in range(rng.integers(0, 6)):
        p = rng.uniform(-4, 4, 2)
        if rng.random() < 0.5:
            out.append((p, float(rng.uniform(0.05, 1.0)), (0.0, 0.0)))  # a circle
        else:  # a wall, sometimes fat
            h = rng.uniform(-2, 2, 2)
            out.append((p, float(rng.choice([0.0, rng.uniform(0.0, 0.3)])), tuple(h)))
    return out


@pytest.mark.parametrize("seed", range(12))
def test_rasterise_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    seen = random_area(rng)
    obstacles = random_obstacles(rng)
    resolution = float(rng.choice([0.1, 0.15, 0.2, 0.37]))
    spec = grid.grid_around((-5.3, -4.9, 5.1, 5.2), resolution)
    got = grid.rasterise(spec, seen, obstacles)
    expected, undecided = brute_force(spec, seen, obstacles)
    assert got.shape == (spec.height, spec.width) and got.dtype == np.int8
    assert undecided.mean() < 0.002  # the comparison covers nearly every cell
    diff = (got != expected) & ~undecided
    assert not diff.any(), np.argwhere(diff)[:5]
    # all three values occur in most cases: the test is not vacuous
    assert set(np.unique(expected)) <= {grid.UNKNOWN, grid.FREE, grid.OBSTACLE}


def test_rasterise_cases_are_not_trivial():
    """Across the random cases every kind of cell occurs many times."""
    counts = {grid.UNKNOWN: 0, grid.FREE: 0, grid.OBSTACLE: 0}
    for seed in range(12):
        rng = np.random.default_rng(seed)
        seen, obstacles = random_area(rng), random_obstacles(rng)
        spec = grid.grid_around((-5.3, -4.9, 5.1, 5.2), 0.2)
        for v, n in zip(*np.unique(grid.rasterise(spec, seen, obstacles), return_counts=True)):
            counts[int(v)] += int(n)
    assert min(counts.values()) > 1000, counts


def test_segment_box_distance_against_shapely():
    rng = np.random.default_rng(7)
    n = 4000
    a = rng.uniform(-2, 2, (n, 2))
    b = np.where(rng.random((n, 1)) < 0.2, a, rng.uniform(-2, 2, (n, 2)))  # some points
    b[:50, 1] = a[:50, 1]  # horizontal segments: parallel to two sides
    b[50:100, 0] = a[50:100, 0]  # vertical ones
    x0, y0 = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n)
    x1, y1 = x0 + rng.uniform(0, 1, n), y0 + rng.uniform(0, 1, n)
    got = grid.segment_box_distances(a, b, x0, y0, x1, y1)
    for k in range(n):
        axis = Point(a[k]) if np.array_equal(a[k], b[k]) else LineString([a[k], b[k]])
        assert got[k] == pytest.approx(box(x0[k], y0[k], x1[k], y1[k]).distance(axis), abs=1e-12)
    assert (got == 0).sum() > 200 and (got > 0).sum() > 2000  # both branches exercised


def test_grid_around_keeps_the_lattice_and_the_size_bound():
    small = grid.grid_around((0.05, 0.05, 1.0, 1.0), 0.2)
    big = grid.grid_around((-3.3, -2.1, 7.9, 4.4), 0.2)
    for spec in (small, big):  # cell corners on multiples of the resolution
        assert spec.origin_x / 0.2 == pytest.approx(round(spec.origin_x / 0.2), abs=1e-9)
        assert spec.origin_y / 0.2 == pytest.approx(round(spec.origin_y / 0.2), abs=1e-9)
    # the bigger grid's cells are the smaller's where they overlap
    di = (small.origin_x - big.origin_x) / 0.2
    assert di == pytest.approx(round(di), abs=1e-9)
    # one cell to spare on each side
    assert big.origin_x <= -3.3 - 0.2 + 1e-9 and big.origin_x + 0.2 * big.width >= 7.9 + 0.2
    coarse = grid.grid_around((0, 0, 1000, 1000), 0.2, max_cells=10_000)
    assert coarse.width * coarse.height <= 10_000 and coarse.resolution in (6.4, 12.8)
    assert coarse.origin_x + coarse.resolution * coarse.width >= 1000


def test_belief_grid_of_a_real_run_matches_brute_force():
    """What robots of the explored courtyard believe after 25 rounds: their coverage
    union and fused maps' landmarks, on 0.2 m cells; small enough to send every turn."""
    from maslam_testbed.runner import run_in_process
    from maslam_testbed.world import load_world

    world = load_world(WORLDS / "courtyard.yaml")
    _, cores = run_in_process(world, 0, 25)
    core = cores[1]
    M, seen = core.fused_map(), core.coverage.union()
    spec, cells = grid.belief_grid(M, seen, 0.2)
    assert spec.width * spec.height < 40_000  # < 40 kB a message (40 x 30 m world)
    caps = grid.map_obstacles(M)
    landmarks = np.isin(M.kinds, (entries.LANDMARK, entries.UNIQUE_LANDMARK))
    assert len(caps.radii) == landmarks.sum() > 0
    expected, undecided = brute_force(spec, seen, caps)
    assert not ((cells != expected) & ~undecided).any()
    assert (cells == grid.FREE).sum() * 0.04 == pytest.approx(seen.area, rel=0.05)
    assert (cells == grid.OBSTACLE).any()
    x0, y0, x1, y1 = seen.bounds  # every seen cell is inside the grid
    assert spec.origin_x < x0 and spec.origin_y < y0
    assert spec.origin_x + 0.2 * spec.width > x1 and spec.origin_y + 0.2 * spec.height > y1


def test_a_lean_robots_grid_is_drawn_from_its_cells():
    """Lean sharing's coverage is cells (coverage_grid, 0.25 m): its grid, written from
    the cells (belief_grid_of_cells), is brute force's of their union at 0.25 m cell for
    cell (no centre on a side: nothing undecided but obstacle contacts within rounding)
    and belief_grid's of that union; a grid too large for that resolution falls back to
    rasterising the union on its coarser cells."""
    import dataclasses

    from maslam_testbed.runner import run_in_process
    from maslam_testbed.world import load_world

    world = dataclasses.replace(load_world(WORLDS / "courtyard.yaml"), sharing="lean")
    _, cores = run_in_process(world, 0, 12)
    core = cores[2]
    cov, M = core.coverage, core.fused_map()
    cells, union = cov.seen_cells(), cov.union()
    assert cov.cell == 0.25 and len(cells) > 1000
    spec, drawn = grid.belief_grid_of_cells(M, cells, cov.cell, cov.union)
    assert spec == grid.belief_grid(M, union, 0.25)[0]
    np.testing.assert_array_equal(drawn, grid.belief_grid(M, union, 0.25)[1])
    expected, undecided = brute_force(spec, union, grid.map_obstacles(M))
    assert not (undecided & (expected != grid.OBSTACLE) & (drawn != grid.OBSTACLE)).any()
    assert not ((drawn != expected) & ~undecided).any()
    assert (drawn == grid.FREE).any() and (drawn == grid.OBSTACLE).any()
    assert np.count_nonzero(drawn != grid.UNKNOWN) >= len(cells)  # every seen cell drawn
    coarse, drawn = grid.belief_grid_of_cells(M, cells, cov.cell, cov.union, max_cells=1000)
    assert coarse.resolution == 1.0  # 0.25 doubled twice
    np.testing.assert_array_equal(drawn, grid.rasterise(coarse, union, grid.map_obstacles(M)))
    with pytest.raises(ValueError, match="union"):
        grid.belief_grid_of_cells(M, cells, cov.cell, None, max_cells=1000)


def test_true_coverage_cells_become_the_grid():
    """The testbed's grid: its measured cells as they are (seen or not), obstacles from
    the true landmarks, unknown elsewhere."""
    from maslam_testbed.runner import TurnLoop
    from maslam_testbed.world import load_world

    world = load_world(WORLDS / "courtyard.yaml")
    loop = TurnLoop(world, 0)
    tc = loop.coverage
    tc.add_view(1, loop.sim.true_visibility(1))
    tc.add_view(2, loop.sim.true_visibility(2))
    seen = tc.seen[1] | tc.seen[2]
    spec = grid.grid_of_bounds(world.bounds, tc.resolution)
    cells = grid.rasterise_cells(spec, tc.points, seen, world.obstacles)
    assert spec.origin_x == world.bounds[0] and spec.width == round(40 / tc.resolution)
    i = np.rint((tc.points[:, 0] - spec.origin_x) / tc.resolution - 0.5).astype(int)
    j = np.rint((tc.points[:, 1] - spec.origin_y) / tc.resolution - 0.5).astype(int)
    at_points = cells[j, i]
    # a measured cell is what it measured, unless an obstacle meets its square
    assert np.all((at_points == grid.FREE) == (seen & (at_points != grid.OBSTACLE)))
    assert np.all(at_points[~seen] != grid.FREE)
    # cells the testbed does not measure lie inside obstacles: all marked as such
    unmeasured = np.ones(cells.shape, bool)
    unmeasured[j, i] = False
    assert np.all(cells[unmeasured] == grid.OBSTACLE)
    # the obstacle cells, by brute force on a window around one landmark
    lm = world.landmarks[0]
    p, r, h = lm.obstacle
    axis = Point(p) if not np.any(h) else LineString([np.subtract(p, h), np.add(p, h)])
    xe, ye = spec.column_edges(), spec.row_edges()
    ic = int((p[0] - spec.origin_x) / tc.resolution)
    jc = int((p[1] - spec.origin_y) / tc.resolution)
    reach = int(math.ceil((r + np.hypot(*h)) / tc.resolution)) + 2
    for jj in range(max(jc - reach, 0), min(jc + reach, spec.height)):
        for ii in range(max(ic - reach, 0), min(ic + reach, spec.width)):
            d = box(xe[ii], ye[jj], xe[ii + 1], ye[jj + 1]).distance(axis)
            if d <= r:
                assert cells[jj, ii] == grid.OBSTACLE
    with pytest.raises(ValueError):  # points off the cells' centres
        grid.rasterise_cells(spec, tc.points + 0.03, seen)


def test_polygon_with_hole_and_multipolygon():
    """Hand-made: a square ring and a separate square, 1 m cells."""
    ring = Polygon([(0, 0), (6, 0), (6, 6), (0, 6)], [[(2, 2), (4, 2), (4, 4), (2, 4)]])
    other = box(8, 0, 10, 2)
    spec = grid.GridSpec(1.0, 0.0, 0.0, 10, 6)
    cells = grid.rasterise(spec, shapely.union_all([ring, other]), [((9.5, 5.5), 0.0, (0.0, 0.0))])
    expected = np.full((6, 10), grid.UNKNOWN, dtype=np.int8)
    expected[:, :6] = grid.FREE
    expected[2:4, 2:4] = grid.UNKNOWN  # the hole
    expected[0:2, 8:10] = grid.FREE
    expected[5, 9] = grid.OBSTACLE  # a point obstacle inside one cell
    np.testing.assert_array_equal(cells, expected)
