"""Tests of maslam_robot.visibility, coverage, safety and exploration against brute-force
references.

Pure numpy/shapely; no ROS. Run: PYTHONPATH=src/maslam_robot pytest tests/test_explore.py
"""

import math
import time

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from maslam_robot import models
from maslam_robot.coverage import (
    Coverage,
    PackedPieces,
    coverage_fraction,
    deserialise_pieces,
    seen_area,
    serialise_pieces,
    translate,
)
from maslam_robot.exploration import ExploreOptions, choose_command
from maslam_robot.geometry import obstacle_arrays
from maslam_robot.safety import free_distance, is_move_safe, position_sigma
from maslam_robot.visibility import (
    CIRCLE_SEGMENTS,
    obstacle_polygons,
    reaching,
    visibility_polygon,
    visibility_polygons,
)

# Polygonisation error bounds (module docstring of visibility): inscribed sensor disc,
# circumscribed obstacle arcs. Misclassified points must lie this close to the boundary.
_DISC_ERR = 1.0 - math.cos(math.pi / CIRCLE_SEGMENTS)
_ARC_ERR = 1.0 / math.cos(math.pi / CIRCLE_SEGMENTS) - 1.0


# ----------------------------------------------------------------- brute force


def _point_segment_distance(p, a, b):
    ab = b - a
    L2 = np.einsum("...j,...j->...", ab, ab)
    t = np.where(L2 > 0, np.einsum("...j,...j->...", p - a, ab) / np.where(L2 > 0, L2, 1.0), 0.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(p - (a + t[..., None] * ab), axis=-1)


def _cross(u, v):
    return u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]


def _segment_segment_distance(p1, p2, q1, q2):
    """Exact distance between segments p1-p2 and q1-q2 (broadcast over leading axes)."""
    d = np.minimum.reduce(
        [
            _point_segment_distance(p1, q1, q2),
            _point_segment_distance(p2, q1, q2),
            _point_segment_distance(q1, p1, p2),
            _point_segment_distance(q2, p1, p2),
        ]
    )
    r, s = p2 - p1, q2 - q1
    den = _cross(r, s)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(q1 - p1, s) / den
        u = _cross(q1 - p1, r) / den
    crossing = (den != 0) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    return np.where(crossing, 0.0, d)


def brute_visible(origin, sensor_range, obstacles, pts, bounds=None, grow=None):
    """Ray casting: p is visible if within range, in bounds and o->p misses every capsule."""
    A, B, r = obstacle_arrays(obstacles, grow)
    o = np.broadcast_to(np.asarray(origin, float), pts.shape)
    ok = np.linalg.norm(pts - o, axis=1) <= sensor_range
    if bounds is not None:
        ok &= (
            (pts[:, 0] >= bounds[0])
            & (pts[:, 0] <= bounds[2])
            & (pts[:, 1] >= bounds[1])
            & (pts[:, 1] <= bounds[3])
        )
    for a, b, rad in zip(A, B, r):
        d = _segment_segment_distance(
            o, pts, np.broadcast_to(a, pts.shape), np.broadcast_to(b, pts.shape)
        )
        ok &= d > rad if rad > 0 else d > 1e-12
    return ok


def check_against_brute(origin, sensor_range, obstacles, bounds=None, grow=None, n=4000, seed=0):
    rng = np.random.default_rng(seed)
    vis = visibility_polygon(origin, sensor_range, obstacles, bounds=bounds, grow=grow)
    assert vis.is_valid
    pts = np.asarray(origin) + rng.uniform(-1.1 * sensor_range, 1.1 * sensor_range, (n, 2))
    truth = brute_visible(origin, sensor_range, obstacles, pts, bounds, grow)
    got = shapely.contains_xy(vis, pts[:, 0], pts[:, 1]) if not vis.is_empty else np.zeros(n, bool)
    A, B, r = obstacle_arrays(obstacles, grow)
    tol = sensor_range * _DISC_ERR + (r.max() if len(r) else 0.0) * _ARC_ERR + 1e-9
    bad = got != truth
    if bad.any():
        dist = (
            shapely.distance(vis.boundary, shapely.points(pts[bad]))
            if not vis.is_empty
            else np.zeros(bad.sum())
        )
        assert dist.max() <= tol, (
            f"{bad.sum()} points misclassified, up to {dist.max():.4g} from the boundary"
        )
    # Polygonisation errs on the hidden side: what the polygon calls seen is seen.
    false_seen = got & ~truth
    if false_seen.any():
        dist = shapely.distance(vis.boundary, shapely.points(pts[false_seen]))
        assert dist.max() <= 1e-7
    return vis, truth


def random_obstacles(rng, n, spread=6.0, min_dist=0.0):
    obs = []
    while len(obs) < n:
        c = rng.uniform(-spread, spread, 2)
        kind = rng.integers(3)
        if kind == 0:
            ob = (c, float(rng.uniform(0.1, 1.0)), np.zeros(2))
        elif kind == 1:
            ob = (c, 0.0, rng.uniform(-1.5, 1.5, 2))
        else:
            ob = (c, float(rng.uniform(0.05, 0.5)), rng.uniform(-1.0, 1.0, 2))
        A, B, r = obstacle_arrays([ob])
        if _point_segment_distance(np.zeros(2), A[0], B[0]) - r[0] > min_dist:
            obs.append(ob)
    return obs


# ------------------------------------------------------------------ visibility


def test_visibility_no_obstacles_is_the_disc():
    vis = visibility_polygon((1.0, 2.0), 3.0, [])
    assert vis.area == pytest.approx(math.pi * 9.0, rel=2 * _DISC_ERR + 1e-3)
    assert vis.area <= math.pi * 9.0


def test_visibility_circle_shadow_tangents():
    # Circle radius 1 at distance 2: tangent half-angle asin(1/2) = 30 degrees.
    obs = [((2.0, 0.0), 1.0, (0.0, 0.0))]
    vis, _ = check_against_brute((0.0, 0.0), 5.0, obs, seed=1)
    for ang, seen in ((math.radians(31.0), True), (math.radians(29.0), False), (0.0, False)):
        p = shapely.Point(4.5 * math.cos(ang), 4.5 * math.sin(ang))
        assert vis.contains(p) is seen
    assert not vis.contains(shapely.Point(2.0, 0.0))  # the obstacle's own interior
    assert vis.contains(shapely.Point(0.9, 0.0))  # in front of it


def test_visibility_segment_shadow_endpoints():
    obs = [((2.0, 0.0), 0.0, (0.0, 1.0))]  # segment x = 2, y in [-1, 1]
    vis, _ = check_against_brute((0.0, 0.0), 5.0, obs, seed=2)
    # Shadow bounded by the rays through the endpoints (slope 1/2).
    assert not vis.contains(shapely.Point(4.0, 1.9))
    assert vis.contains(shapely.Point(4.0, 2.1))
    assert vis.contains(shapely.Point(1.9, 0.0))
    assert not vis.contains(shapely.Point(2.1, 0.0))


def test_visibility_bounds_clip():
    bounds = (-1.0, -2.0, 2.0, 3.0)
    vis, _ = check_against_brute((0.0, 0.0), 4.0, [], bounds=bounds, seed=3)
    xmin, ymin, xmax, ymax = vis.bounds
    assert (
        xmin >= -1.0 - 1e-12
        and xmax <= 2.0 + 1e-12
        and ymin >= -2.0 - 1e-12
        and ymax <= 3.0 + 1e-12
    )
    assert vis.area == pytest.approx(
        15.0, abs=0.05
    )  # the box lies inside the disc but for corners
    check_against_brute(
        (0.5, 0.5), 4.0, random_obstacles(np.random.default_rng(3), 4, 3.0, 0.2), bounds=bounds
    )


def test_visibility_grow_matches_bigger_obstacles():
    obs = [((2.0, 0.5), 0.4, (0.0, 0.0)), ((-1.0, 2.0), 0.0, (0.8, 0.3))]
    grown = visibility_polygon((0.0, 0.0), 4.0, obs, grow=[0.3, 0.2])
    same = visibility_polygon(
        (0.0, 0.0), 4.0, [((2.0, 0.5), 0.7, (0.0, 0.0)), ((-1.0, 2.0), 0.2, (0.8, 0.3))]
    )
    assert grown.symmetric_difference(same).area < 1e-9
    check_against_brute((0.0, 0.0), 4.0, obs, grow=[0.3, 0.2], seed=4)
    check_against_brute((0.0, 0.0), 4.0, obs, grow=0.25, seed=5)
    assert grown.area < visibility_polygon((0.0, 0.0), 4.0, obs).area


def test_visibility_origin_inside_obstacle_sees_nothing():
    assert visibility_polygon((0.0, 0.0), 3.0, [((0.2, 0.0), 0.5, (0.0, 0.0))]).is_empty
    assert visibility_polygon((0.0, 0.0), 3.0, [((0.0, 0.4), 0.0, (1.0, 0.0))], grow=0.5).is_empty


def test_visibility_origin_on_segment_line_and_touching():
    # Segment pointing at the origin: zero-width shadow, only its own points hidden.
    vis, _ = check_against_brute((0.0, 0.0), 4.0, [((2.0, 0.0), 0.0, (1.0, 0.0))], seed=6)
    assert vis.area == pytest.approx(visibility_polygon((0, 0), 4.0, []).area, rel=1e-9)
    # Origin 1 mm from the surface of a circle: about half the disc hidden.
    vis, _ = check_against_brute((0.0, 0.0), 4.0, [((1.0, 0.0), 0.999, (0.0, 0.0))], seed=7)
    hidden = 2.0 * math.asin(0.999) / (2.0 * math.pi)  # cone of the tangents
    assert vis.area == pytest.approx((1.0 - hidden) * math.pi * 16, rel=0.01)


@pytest.mark.parametrize("seed", range(12))
def test_visibility_random_scenes_vs_brute_force(seed):
    rng = np.random.default_rng(100 + seed)
    obs = random_obstacles(rng, int(rng.integers(1, 9)), spread=5.0, min_dist=0.05)
    bounds = (-4.0, -3.0, 4.5, 5.0) if seed % 2 else None
    grow = rng.uniform(0.0, 0.3, len(obs)) if seed % 3 == 0 else None
    if grow is not None:  # keep the origin outside the grown obstacles
        A, B, r = obstacle_arrays(obs)
        grow = np.minimum(
            grow, np.maximum(0.0, _point_segment_distance(np.zeros(2), A, B) - r - 0.02)
        )
    check_against_brute(
        (0.0, 0.0), float(rng.uniform(2.0, 6.0)), obs, bounds=bounds, grow=grow, seed=seed
    )


def test_visibility_batch_and_coarse_arcs():
    rng = np.random.default_rng(42)
    obs = random_obstacles(rng, 8, spread=5.0, min_dist=0.3)
    origins = rng.uniform(-0.2, 0.2, (5, 2))
    batch = visibility_polygons(origins, 4.0, obs, bounds=(-5, -5, 5, 5), grow=0.1)
    for o, vis in zip(origins, batch):
        assert (
            vis.symmetric_difference(
                visibility_polygon(o, 4.0, obs, bounds=(-5, -5, 5, 5), grow=0.1)
            ).area
            < 1e-9
        )
    # Coarse arcs (fast predictions) still never call a hidden point seen.
    coarse = visibility_polygon((0.0, 0.0), 4.0, obs, grow=0.1, circle_segments=16)
    pts = rng.uniform(-4.0, 4.0, (4000, 2))
    inside = shapely.contains_xy(coarse, pts[:, 0], pts[:, 1])
    assert np.all(brute_visible((0.0, 0.0), 4.0, obs, pts[inside], grow=0.1))
    assert coarse.area <= visibility_polygon((0.0, 0.0), 4.0, obs, grow=0.1).area + 1e-9


@pytest.mark.parametrize("seed", range(6))
def test_reaching_keeps_every_obstacle_within_range_of_some_origin(seed):
    # Brute force: an obstacle reaches when its capsule comes within the range of one of
    # the origins (all pairs); ``reaching`` may keep more (it bounds), never fewer.
    rng = np.random.default_rng(300 + seed)
    origins = rng.uniform(-3.0, 3.0, (int(rng.integers(1, 12)), 2))
    obs = random_obstacles(rng, 200, spread=25.0)
    A, B, r = obstacle_arrays(obs)
    radii = r + rng.uniform(0.0, 2.0, len(r))
    near = reaching(origins, 6.0, A, B, radii)
    pairs = _point_segment_distance(origins[:, None, :], A[None], B[None]) - radii[None]
    assert np.all(near[pairs.min(axis=0) < 6.0])
    assert 0 < near.sum() < len(r)  # some far enough to leave out, so the test tests
    # what it leaves out is farther than the range from every origin
    assert np.all(pairs[:, ~near] >= 6.0)


@pytest.mark.parametrize("seed", range(4))
def test_visibility_is_the_same_with_obstacles_out_of_reach(seed):
    # Obstacles that reach no sensor disc (some just beyond it) change nothing, to the
    # bit: the polygons are those computed without them.
    rng = np.random.default_rng(400 + seed)
    origins = rng.uniform(-1.0, 1.0, (6, 2))
    near_obs = random_obstacles(rng, 10, spread=5.0, min_dist=1.2)
    far_obs = []
    for k in range(40):  # circles whose near side lies 0.001-3 m beyond every disc
        u = np.array([math.cos(k), math.sin(k)])
        rad = float(rng.uniform(0.1, 1.0))
        gap = 1e-3 if k % 4 == 0 else float(rng.uniform(0.0, 3.0))
        far_obs.append((u * (4.0 + math.sqrt(2.0) + rad + gap), rad, np.zeros(2)))
    grow = rng.uniform(0.0, 0.2, (6, 50))
    grow[:, :10] = 0.0
    mixed = far_obs[:20] + near_obs + far_obs[20:]
    order = list(range(10, 30)) + list(range(10)) + list(range(30, 50))
    got = visibility_polygons(origins, 4.0, mixed, bounds=(-6, -6, 6, 6), grow=grow[:, order])
    grow_near = np.zeros((6, 10))
    want = visibility_polygons(origins, 4.0, near_obs, bounds=(-6, -6, 6, 6), grow=grow_near)
    for g, w in zip(got, want):
        assert shapely.equals_exact(g, w, tolerance=0.0)
    # ... and an obstacle that does reach one disc is kept: it hides something
    reach = [(origins[0] + (3.5, 0.0), 0.3, np.zeros(2))]
    alone = visibility_polygons(origins, 4.0, far_obs)
    with_it = visibility_polygons(origins, 4.0, far_obs + reach)
    assert with_it[0].area < alone[0].area - 0.1


def test_seen_area_keeps_a_far_obstacle_whose_uncertainty_reaches():
    # A post 5.5 m away (sensor range 4) known to 1 m (2 sigma: grown by 2 m) hides
    # part of the disc; at 0.1 m it hides nothing, and is left out.
    post = [((5.5, 0.0), 0.3, np.zeros(2))]
    disc = seen_area((0.0, 0.0), 4.0, [], [])
    uncertain = seen_area((0.0, 0.0), 4.0, post, [1.0])
    certain = seen_area((0.0, 0.0), 4.0, post, [0.1])
    assert uncertain.area < disc.area - 0.1
    assert shapely.equals_exact(certain, disc, tolerance=0.0)


# -------------------------------------------------------------------- coverage


def _box(x0, y0, x1, y1):
    return shapely.box(x0, y0, x1, y1)


def test_coverage_pieces_never_go_back_to_their_source():
    cov = Coverage(1)
    cov.add_view(1, _box(0, 0, 2, 2))
    cov.merge_received(2, _box(3, 0, 5, 2), version=7)
    cov.merge_received(3, _box(6, 0, 8, 2), version=4, sender_id=2)  # relayed by 2
    _, for2 = cov.pieces_for(2, -1)
    assert {s for s, _ in for2} == {1, 3}
    _, for3 = cov.pieces_for(3, -1)
    assert {s for s, _ in for3} == {1, 2}
    assert cov.received_version(2) == 7 and cov.received_version(3) == -1
    assert cov.from_source(2).area == pytest.approx(4.0)
    assert cov.own().area == pytest.approx(4.0)
    assert cov.area() == pytest.approx(12.0)
    # A copy of our own area coming back is ignored.
    assert not cov.merge_received(1, _box(10, 10, 12, 12), version=9, sender_id=2)
    assert cov.own().area == pytest.approx(4.0)


def test_coverage_only_sends_what_is_new():
    cov = Coverage(1, simplify_tolerance=0.0)
    cov.add_view(1, _box(0, 0, 2, 2))
    v1, pieces = cov.pieces_for(5, -1)
    assert len(pieces) == 1 and pieces[0][1].area == pytest.approx(4.0)
    assert cov.pieces_for(5, v1) == (v1, [])  # nothing new
    assert not cov.add_view(1, _box(0.5, 0.5, 1.5, 1.5))  # inside: nothing new, no version
    assert cov.version == v1
    cov.add_view(1, _box(1, 0, 3, 2))
    v2, pieces = cov.pieces_for(5, v1)
    assert v2 > v1 and len(pieces) == 1
    assert pieces[0][1].area == pytest.approx(2.0)  # only the new strip x in [2, 3]
    assert pieces[0][1].difference(_box(2, 0, 3, 2)).area < 1e-12
    # A requester with an old version gets everything since.
    _, pieces = cov.pieces_for(5, -1)
    assert pieces[0][1].area == pytest.approx(6.0)


def test_coverage_log_compaction_sends_a_superset():
    cov = Coverage(1, simplify_tolerance=0.0, max_chunks=4)
    versions = []
    for i in range(20):
        cov.add_view(1, _box(i, 0, i + 1, 1))
        versions.append(cov.version)
    assert len(cov._chunks[1]) <= 4
    for since in (-1, versions[3], versions[10], versions[18]):
        _, pieces = cov.pieces_for(7, since)
        new = _box(versions.index(since) + 1 if since >= 0 else 0, 0, 20, 1)
        assert pieces[0][1].contains(new.buffer(-1e-9))
    assert cov.pieces_for(7, versions[-1])[1] == []


def test_coverage_union_cached_and_simplified():
    cov = Coverage(1, simplify_tolerance=0.02)
    disc = shapely.Point(0, 0).buffer(3.0, quad_segs=256)  # 1024 vertices
    cov.add_view(1, disc)
    assert shapely.get_num_coordinates(cov.own()) < 200
    assert cov.union() is cov.union()
    u = cov.union()
    cov.add_view(2, _box(5, 5, 6, 6))
    assert cov.union() is not u and cov.area() == pytest.approx(u.area + 1.0)


def test_coverage_size_bounded_by_perimeter():
    cov = Coverage(1)
    for k in range(200):  # a robot driving back and forth over the same strip
        x = (k % 20) * 0.5
        cov.add_view(1, shapely.Point(x, 0.0).buffer(2.0, quad_segs=16))
    assert cov.n_coordinates() < 2000


def test_translate_moves_by_the_origin():
    piece_in_sender = _box(0, 0, 1, 2)
    piece_in_own = translate(piece_in_sender, (3.0, -1.0))
    assert piece_in_own.equals(_box(3, -1, 4, 1))


def test_serialise_round_trip():
    holed = shapely.Polygon([(0, 0), (4, 0), (4, 4), (0, 4)], [[(1, 1), (2, 1), (2, 2), (1, 2)]])
    multi = shapely.MultiPolygon([_box(10, 0, 11, 1), _box(12, 0, 13, 2)])
    pieces = [(1, holed), (4, multi), (2, shapely.Polygon())]
    packed = serialise_pieces(pieces)
    assert packed.coords.dtype == np.float64 and packed.coords.ndim == 1
    assert list(packed.source_ids) == [1, 4, 4]
    assert len(packed.polygon_offsets) == 4 and packed.ring_offsets[-1] == len(packed.coords) // 2
    back = dict(deserialise_pieces(packed))
    assert set(back) == {1, 4}
    assert back[1].equals(holed) and back[4].equals(multi)
    # Through plain lists (what a ROS message holds).
    again = PackedPieces(
        *(
            list(map(float, a)) if a is packed.coords else list(map(int, a))
            for a in (
                packed.source_ids,
                packed.polygon_offsets,
                packed.ring_offsets,
                packed.coords,
            )
        )
    )
    assert dict(deserialise_pieces(again))[4].equals(multi)
    assert deserialise_pieces(serialise_pieces([])) == []


def test_deserialise_rejects_corrupt_arrays():
    packed = serialise_pieces([(1, _box(0, 0, 1, 1))])
    with pytest.raises(ValueError, match="inconsistent"):
        deserialise_pieces(
            PackedPieces(
                packed.source_ids, packed.polygon_offsets, packed.ring_offsets, packed.coords[:-2]
            )
        )
    with pytest.raises(ValueError, match="inconsistent"):
        deserialise_pieces(
            PackedPieces(
                np.array([1, 2]), packed.polygon_offsets, packed.ring_offsets, packed.coords
            )
        )


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(1, 5), st.floats(-10, 10), st.floats(-10, 10), st.floats(0.1, 3)),
        min_size=1,
        max_size=6,
    )
)
def test_serialise_round_trip_hypothesis(discs):
    pieces = {}
    for s, x, y, rad in discs:
        g = shapely.Point(x, y).buffer(rad, quad_segs=4)
        pieces[s] = g if s not in pieces else pieces[s].union(g)
    back = dict(deserialise_pieces(serialise_pieces(list(pieces.items()))))
    assert set(back) == set(pieces)
    for s, g in pieces.items():
        assert back[s].symmetric_difference(g).area < 1e-9


def test_coverage_exchange_between_two_robots():
    # Robot 2's origin is at (5, 0) in robot 1's frame.
    c1, c2 = Coverage(1), Coverage(2)
    c1.add_view(1, shapely.Point(0, 0).buffer(2.0))
    c2.add_view(2, shapely.Point(0, 0).buffer(2.0))  # at its own origin
    v, pieces = c2.pieces_for(1, c1.received_version(2))
    for source, piece_in_sender in pieces:
        c1.merge_received(source, translate(piece_in_sender, (5.0, 0.0)), v, sender_id=2)
    assert c1.from_source(2).centroid.x == pytest.approx(5.0, abs=1e-6)
    v, pieces = c1.pieces_for(2, c2.received_version(1))
    assert [s for s, _ in pieces] == [1]  # 2's own area is not sent back
    for source, piece_in_sender in pieces:
        c2.merge_received(source, translate(piece_in_sender, (-5.0, 0.0)), v, sender_id=1)
    assert c2.area() == pytest.approx(c1.area(), rel=1e-6)
    assert c1.pieces_for(2, c2.received_version(1))[1] == []  # up to date


# ------------------------------------------------------------------- seen area


def test_position_sigma():
    C = np.array([[4.0, 0.0], [0.0, 1.0]])
    assert position_sigma(C) == pytest.approx(2.0)
    R = np.array([[math.cos(0.3), -math.sin(0.3)], [math.sin(0.3), math.cos(0.3)]])
    Cs = np.stack([R @ C @ R.T, np.diag([0.25, 0.09])])
    assert position_sigma(Cs) == pytest.approx([2.0, 0.5])


def test_seen_area_never_behind_a_displaced_obstacle():
    """Obstacles grown by 2 sigma: wherever the true obstacle is within 2 sigma, what
    the robot counts as seen really was visible."""
    rng = np.random.default_rng(11)
    for trial in range(20):
        est = random_obstacles(rng, 4, spread=4.0, min_dist=0.8)
        sig = rng.uniform(0.02, 0.2, len(est))
        seen = seen_area((0.0, 0.0), 4.0, est, sig, bounds=(-5, -5, 5, 5))
        true = []
        for (p, rad, h), s in zip(est, sig):
            d = rng.normal(size=2)
            true.append((p + 2.0 * s * rng.uniform() * d / np.linalg.norm(d), rad, h))
        pts = rng.uniform(-4.0, 4.0, (3000, 2))
        inside = shapely.contains_xy(seen, pts[:, 0], pts[:, 1])
        assert np.all(brute_visible((0.0, 0.0), 4.0, true, pts[inside], bounds=(-5, -5, 5, 5)))


def test_seen_area_growth_capped_at_the_robot():
    # Estimated 0.1 m from a circle with sigma 0.5: growth capped, still sees half.
    seen = seen_area((0.0, 0.0), 3.0, [((1.1, 0.0), 1.0, (0.0, 0.0))], [0.5], None)
    assert 0.4 * math.pi * 9 < seen.area < 0.55 * math.pi * 9


# ------------------------------------------------------------------ safe moves


def brute_move_safe(
    pose, distance, robot_radius, s_f, obstacles, sigmas, bounds, pose_sigma=0.0, n=400
):
    """Sample the swept disc: points along the lengthened path, disc radius inflated."""
    x, y, phi = pose
    L = distance * (1.0 + s_f)
    t = np.linspace(0.0, L, n)
    path = np.stack([x + t * math.cos(phi), y + t * math.sin(phi)], axis=-1)
    rad = robot_radius + pose_sigma
    A, B, r = obstacle_arrays(obstacles)
    gap = np.inf
    for a, b, rr, s in zip(A, B, r, sigmas):
        gap = min(gap, float((_point_segment_distance(path, a, b) - rr - s - rad).min()))
    if bounds is not None:
        xmin, ymin, xmax, ymax = bounds
        gap = min(
            gap,
            float(
                np.min(
                    [path[:, 0] - xmin, xmax - path[:, 0], path[:, 1] - ymin, ymax - path[:, 1]]
                )
                - rad
            ),
        )
    return gap, L / (n - 1)


def test_is_move_safe_vs_brute_force_swept_disc():
    """Each sample's answer against the sampled swept disc: unsafe where a sample touches,
    safe where every sample clears by more than the sample spacing (the true gap is at
    most half a spacing below the sampled one); both answers occur."""
    rng = np.random.default_rng(21)
    bounds = (-6.0, -6.0, 6.0, 6.0)
    answers = {True: 0, False: 0}
    undecided = 0
    for k in range(400):
        obs = random_obstacles(rng, 5, spread=5.0)
        sig = rng.uniform(0.0, 0.2, len(obs))
        pose = (*rng.uniform(-4, 4, 2), rng.uniform(-math.pi, math.pi))
        d = float(rng.uniform(0.0, 3.0))
        ps = float(rng.uniform(0.0, 0.2))
        safe = is_move_safe(pose, d, 0.3, 0.05, obs, sig, bounds, pose_sigma=ps)
        gap, h = brute_move_safe(pose, d, 0.3, 0.05, obs, sig, bounds, ps)
        if gap < -1e-9:
            expected = False  # a sampled position of the disc touches something
        elif gap > h:
            expected = True  # clear even between samples
        else:
            undecided += 1  # within a sample spacing of touching: either answer is right
            continue
        assert safe == expected, (k, safe, gap, h)
        answers[expected] += 1
    print(f"\nsafe {answers[True]}, unsafe {answers[False]}, undecided {undecided}")
    assert answers[True] >= 50 and answers[False] >= 50, answers
    assert undecided <= 20, undecided


def test_free_distance_exact_cases():
    # Disc radius 0.5 towards a circle radius 1 centred 5 m ahead: touches at 3.5.
    obs = [((5.0, 0.0), 1.0, (0.0, 0.0))]
    assert free_distance((0, 0), 0.0, 0.5, obs, [0.0])[0] == pytest.approx(3.5)
    assert free_distance((0, 0), 0.0, 0.5, obs, [0.25])[0] == pytest.approx(3.25)
    assert free_distance((0, 0), math.pi, 0.5, obs, [0.0])[0] == math.inf
    # Wall segment x = 2 crossing the path: side of the capsule.
    wall = [((2.0, 0.0), 0.0, (0.0, 3.0))]
    assert free_distance((0, 0), 0.0, 0.3, wall, [0.0])[0] == pytest.approx(1.7)
    # Walls of the bounds.
    assert free_distance((0, 0), [0.0, math.pi / 2], 0.3, [], [], (-1, -1, 4, 2)) == pytest.approx(
        [3.7, 1.7]
    )
    # Already touching: zero in every direction.
    assert np.all(
        free_distance((0, 0), [0.0, 2.0], 0.5, [((0.7, 0.0), 0.3, (0.0, 0.0))], [0.0]) == 0.0
    )


def test_is_move_safe_overshoot_and_sigmas():
    obs = [((3.0, 0.0), 0.5, (0.0, 0.0))]  # surface at 2.5; robot radius 0.3 -> 2.2 free
    pose = (0.0, 0.0, 0.0)
    assert is_move_safe(pose, 2.1, 0.3, 0.0, obs, [0.0])
    assert not is_move_safe(pose, 2.1, 0.3, 0.1, obs, [0.0])  # 2.31 with one std overshoot
    assert not is_move_safe(pose, 2.1, 0.3, 0.0, obs, [0.2])  # obstacle one std closer
    assert not is_move_safe(pose, 2.1, 0.3, 0.0, obs, [0.0], pose_sigma=0.2)
    assert is_move_safe((0.0, 0.0, math.pi), 5.0, 0.3, 0.1, obs, [0.2], (-9, -1, 9, 1))
    assert not is_move_safe((0.0, 0.0, math.pi / 2), 0.8, 0.3, 0.0, [], [], (-9, -1, 9, 1))


# -------------------------------------------------------------------- commands

MOTION = models.MotionNoise(forward=0.05, turn=0.05)
P0 = np.diag([0.01, 0.01, 0.001])


def test_choose_command_keeps_heading_when_equal():
    # Open world, nothing seen: every heading adds the same area -> keep heading.
    for phi in (0.0, 1.0, -2.5):
        kind, amount = choose_command(
            (0.0, 0.0, phi),
            P0,
            [],
            None,
            shapely.Polygon(),
            ExploreOptions(3.0, 0.3, MOTION, (-20, -20, 20, 20), keep_heading_bonus=0.0),
        )
        assert kind == models.MOVE and amount == pytest.approx(1.0)


def test_choose_command_prefers_unexplored_area():
    seen_left = shapely.box(-20, -20, 0.5, 20)  # everything west of x = 0.5 seen
    bounds = (-20, -20, 20, 20)
    kind, amount = choose_command(
        (0.0, 0.0, math.pi), P0, [], None, seen_left, ExploreOptions(3.0, 0.3, MOTION, bounds)
    )
    assert kind == models.TURN and abs(abs(amount) - math.pi) < 0.2  # turn around to the east
    kind, amount = choose_command(
        (0.0, 0.0, 0.0), P0, [], None, seen_left, ExploreOptions(3.0, 0.3, MOTION, bounds)
    )
    assert (kind, amount) == (models.MOVE, pytest.approx(1.0))
    # Heading north: east is better, but the turn costs; with a big bonus it keeps going.
    info = {}
    kind, amount = choose_command(
        (0.0, 0.0, math.pi / 2),
        P0,
        [],
        None,
        seen_left,
        ExploreOptions(3.0, 0.3, MOTION, bounds),
        info=info,
    )
    assert kind == models.TURN and -math.pi / 2 - 1e-9 <= amount < 0.0
    kind, _ = choose_command(
        (0.0, 0.0, math.pi / 2),
        P0,
        [],
        None,
        seen_left,
        ExploreOptions(3.0, 0.3, MOTION, bounds, keep_heading_bonus=5.0),
    )
    assert kind == models.MOVE


def test_choose_command_turns_when_straight_is_unsafe():
    wall_ahead = [((0.8, 0.0), 0.0, (0.0, 2.0))]
    kind, amount = choose_command(
        (0.0, 0.0, 0.0),
        P0,
        wall_ahead,
        np.zeros((1, 2, 2)),
        shapely.Polygon(),
        ExploreOptions(3.0, 0.3, MOTION, (-10, -10, 10, 10)),
    )
    assert kind == models.TURN and amount != 0.0
    # Short of the wall and keen to keep the heading: the move is shortened instead.
    kind, amount = choose_command(
        (-0.2, 0.0, 0.0),
        P0,
        wall_ahead,
        np.zeros((1, 2, 2)),
        shapely.Polygon(),
        ExploreOptions(3.0, 0.3, MOTION, (-10, -10, 10, 10), keep_heading_bonus=20.0),
    )
    sigma = math.sqrt(0.01)
    assert kind == models.MOVE and amount == pytest.approx(
        (1.0 - 0.3 - sigma) / (1.0 + MOTION.forward), rel=1e-6
    )
    assert is_move_safe(
        (-0.2, 0.0, 0.0), amount, 0.3, MOTION.forward, wall_ahead, [0.0], pose_sigma=sigma
    )
    assert not is_move_safe(
        (-0.2, 0.0, 0.0), amount * 1.001, 0.3, MOTION.forward, wall_ahead, [0.0], pose_sigma=sigma
    )


def test_choose_command_nothing_safe_turns_quarter():
    # Boxed in by four walls 0.55 m away (free, but no move of 0.1 m is safe).
    walls = [
        ((0.55, 0), 0.0, (0, 1)),
        ((-0.55, 0), 0.0, (0, 1)),
        ((0, 0.55), 0.0, (1, 0)),
        ((0, -0.55), 0.0, (1, 0)),
    ]
    info = {}
    kind, amount = choose_command(
        (0.0, 0.0, 0.3),
        np.zeros((3, 3)),
        walls,
        None,
        shapely.Polygon(),
        ExploreOptions(3.0, 0.5, MOTION, None),
        info=info,
    )
    assert (kind, amount) == (models.TURN, pytest.approx(math.pi / 2)) and info[
        "reason"
    ] == "nothing safe"


def test_choose_command_escapes_when_uncertainty_touches_a_wall():
    # Pose sigma 1 m, 0.9 m from the west wall: every move violates the rule.
    P = np.diag([1.0, 1.0, 0.01])
    info = {}
    kind, amount = choose_command(
        (-9.1, 0.0, 0.0),
        P,
        [],
        None,
        shapely.Polygon(),
        ExploreOptions(3.0, 0.3, MOTION, (-10, -10, 10, 10)),
        info=info,
    )
    assert info["reason"] == "escape" and kind == models.MOVE and amount > 0.0
    assert is_move_safe((-9.1, 0.0, 0.0), amount, 0.3, MOTION.forward, [], [], (-10, -10, 10, 10))


def test_choose_command_heads_for_the_frontier_when_all_nearby_is_seen():
    bounds = (-10, -10, 10, 10)
    seen = shapely.box(-10, -10, 10, 10).difference(
        shapely.box(7, 7, 10, 10)
    )  # only the NE corner unseen
    pose = np.array([-6.0, -6.0, math.pi])  # facing away, far from it
    info = {}
    kind, amount = choose_command(
        pose, P0, [], None, seen, ExploreOptions(3.0, 0.3, MOTION, bounds), info=info
    )
    assert info["reason"] == "frontier" and kind == models.TURN
    pose = models.turn_pose(pose, amount)
    assert abs(models.wrap_angle(pose[2] - math.pi / 4)) < 0.4
    kind, amount = choose_command(
        pose, P0, [], None, seen, ExploreOptions(3.0, 0.3, MOTION, bounds), info=info
    )
    assert kind == models.MOVE
    # Everything seen: turn in place.
    kind, amount = choose_command(
        pose,
        P0,
        [],
        None,
        shapely.box(-10, -10, 10, 10),
        ExploreOptions(3.0, 0.3, MOTION, bounds),
        info=info,
    )
    assert info["reason"] == "explored" and kind == models.TURN


def test_choose_command_breaks_exact_ties_by_documented_preference():
    """Open world, keep_heading_bonus 0, four headings; a patch of coverage seen only
    from the end of the move straight ahead. The other three headings add exactly the
    same area (the same view, translated): with rng=None the preference order (current
    heading, then small turns, counter-clockwise first) picks the left turn over the
    right turn and the turn around; rngs pick among all three."""
    opts = ExploreOptions(3.0, 0.3, MOTION, None, n_headings=4, keep_heading_bonus=0.0)
    for phi in (0.0, 1.0, -2.5):
        ahead = np.array([math.cos(phi), math.sin(phi)])
        patch = shapely.Point(*(3.7 * ahead)).buffer(0.2)  # in the view 1 m ahead only
        info = {}
        kind, amount = choose_command((0.0, 0.0, phi), P0, [], None, patch, opts, info=info)
        turns = np.array([models.wrap_angle(h - phi) for h in info["headings"]])
        assert turns == pytest.approx([0.0, math.pi / 2, -math.pi / 2, math.pi])
        scores = info["scores"]
        assert np.all(np.isfinite(scores)), scores
        # the three tied headings, by the tie rule of choose_command; ahead strictly less
        top = scores.max()
        tied = np.flatnonzero(scores >= top - 1e-9 * 2.0 * opts.sensor_range * opts.step)
        assert list(tied) == [1, 2, 3] and scores[0] < top - 0.01, scores
        assert (kind, amount) == (models.TURN, pytest.approx(math.pi / 2))
        picks = set()
        for seed in range(30):
            kind_r, amount_r = choose_command(
                (0.0, 0.0, phi), P0, [], None, patch, opts, rng=np.random.default_rng(seed)
            )
            assert kind_r == models.TURN
            picks.add(round(amount_r, 9))
        assert picks == {round(math.pi / 2, 9), round(-math.pi / 2, 9), round(math.pi, 9)}
    # Nothing seen at all: every one of 16 headings ties; rng=None keeps the heading.
    info = {}
    opts16 = ExploreOptions(3.0, 0.3, MOTION, None, keep_heading_bonus=0.0)
    choice = choose_command((0.0, 0.0, 0.4), P0, [], None, shapely.Polygon(), opts16, info=info)
    assert np.ptp(info["scores"]) <= 1e-9 * 2.0 * opts16.sensor_range * opts16.step
    assert choice == (models.MOVE, pytest.approx(opts16.step))
    picks16 = {
        choose_command(
            (0.0, 0.0, 0.4), P0, [], None, shapely.Polygon(), opts16, rng=np.random.default_rng(s)
        )[0]
        for s in range(10)
    }
    assert models.TURN in picks16  # an rng may break the tie away from the current heading


def _random_scene(rng):
    half = float(rng.uniform(4.0, 12.0))
    bounds = (-half, -half, half, half)
    obs = random_obstacles(rng, int(rng.integers(0, 31)), spread=half)
    covs = np.array([np.diag(rng.uniform(0.0, 0.05, 2)) for _ in obs]).reshape(len(obs), 2, 2)
    pose = np.array([*rng.uniform(-half, half, 2), rng.uniform(-math.pi, math.pi)])
    p_sig = rng.uniform(0.0, 0.3)
    P = np.diag([p_sig**2, (0.5 * p_sig) ** 2, 0.01])
    seen = shapely.union_all(
        [
            shapely.Point(*rng.uniform(-half, half, 2)).buffer(rng.uniform(1.0, 4.0))
            for _ in range(int(rng.integers(0, 6)))
        ]
    )
    return pose, P, obs, covs, seen, bounds


def test_choose_command_never_unsafe_random_scenes():
    rng = np.random.default_rng(2024)
    motion = models.MotionNoise(forward=0.1, turn=0.05)
    n_moves = 0
    for _ in range(200):
        pose, P, obs, covs, seen, bounds = _random_scene(rng)
        sig = position_sigma(covs) if len(obs) else []
        info = {}
        kind, amount = choose_command(
            pose, P, obs, covs, seen, ExploreOptions(3.0, 0.3, motion, bounds), info=info
        )
        assert kind in (models.MOVE, models.TURN)
        if kind == models.TURN:
            assert -math.pi - 1e-12 < amount <= math.pi + 1e-12 and amount != 0.0
            # After the turn, the robot (same place, new heading) usually moves: check that move.
            pose = models.turn_pose(pose, amount)
            kind, amount = choose_command(
                pose, P, obs, covs, seen, ExploreOptions(3.0, 0.3, motion, bounds), info=info
            )
            if kind == models.TURN:
                continue
        n_moves += 1
        assert 0.0 < amount <= 1.0
        if info["reason"] == "escape":  # only allowed when the start already violates the rule
            assert not is_move_safe(
                pose,
                0.0,
                0.3,
                motion.forward,
                obs,
                sig,
                bounds,
                pose_sigma=position_sigma(P[:2, :2]),
            )
            assert is_move_safe(pose, amount, 0.3, motion.forward, obs, np.zeros(len(obs)), bounds)
        else:
            assert is_move_safe(
                pose,
                amount,
                0.3,
                motion.forward,
                obs,
                sig,
                bounds,
                pose_sigma=position_sigma(P[:2, :2]),
            )
            gap, h = brute_move_safe(
                pose, amount, 0.3, motion.forward, obs, sig, bounds, position_sigma(P[:2, :2])
            )
            assert gap >= -1e-9
    assert n_moves > 120


def test_exploration_run_covers_the_room():
    """Closed loop with exact poses: one robot explores a cluttered room."""
    rng = np.random.default_rng(8)
    bounds = (-6.0, -6.0, 6.0, 6.0)
    obs = random_obstacles(rng, 10, spread=5.0, min_dist=1.0)
    cov = Coverage(1)
    pose = np.array([0.0, 0.0, 0.0])
    P = np.diag([1e-4, 1e-4, 1e-4])
    for _ in range(60):
        cov.add_view(1, seen_area(pose[:2], 3.0, obs, np.zeros(len(obs)), bounds))
        kind, amount = choose_command(
            pose, P, obs, None, cov.union(), ExploreOptions(3.0, 0.3, MOTION, bounds)
        )
        if kind == models.MOVE:
            assert is_move_safe(pose, amount, 0.3, MOTION.forward, obs, np.zeros(len(obs)), bounds)
            pose = models.move_pose(pose, amount)
        else:
            pose = models.turn_pose(pose, amount)
    free = shapely.box(*bounds).difference(shapely.union_all(obstacle_polygons(obs)))
    assert coverage_fraction(cov.union(), free) > 0.85


def test_coverage_fraction():
    free = shapely.box(0, 0, 10, 10)
    assert coverage_fraction(shapely.box(0, 0, 5, 10), free) == pytest.approx(0.5)
    assert coverage_fraction(shapely.box(-5, -5, 20, 20), free) == pytest.approx(1.0)
    assert coverage_fraction(shapely.Polygon(), free) == 0.0
    assert coverage_fraction(free, shapely.Polygon()) == 0.0


def test_choose_command_thirty_turns_among_thirty_obstacles():
    """30 turns among ~30 obstacles, 16 headings (the load of every robot's turn): every
    MOVE is safe by the rule and the coverage grows. The time per call is printed, not
    asserted."""
    rng = np.random.default_rng(3)
    bounds = (-10.0, -10.0, 10.0, 10.0)
    obs = random_obstacles(rng, 30, spread=9.0, min_dist=1.5)
    covs = np.stack([np.eye(2) * 0.01] * 30)
    sig = position_sigma(covs)
    pose_sigma = float(position_sigma(P0[:2, :2]))
    cov = Coverage(1)
    pose = np.array([0.0, 0.0, 0.3])
    times = []
    moves = 0
    for _ in range(30):
        cov.add_view(1, seen_area(pose[:2], 3.0, obs, sig, bounds))
        t0 = time.perf_counter()
        kind, amount = choose_command(
            pose, P0, obs, covs, cov.union(), ExploreOptions(3.0, 0.3, MOTION, bounds)
        )
        times.append(time.perf_counter() - t0)
        if kind == models.MOVE:
            assert is_move_safe(
                pose, amount, 0.3, MOTION.forward, obs, sig, bounds, pose_sigma=pose_sigma
            ), (pose, amount)
            moves += 1
        pose = (
            models.move_pose(pose, amount)
            if kind == models.MOVE
            else models.turn_pose(pose, amount)
        )
    first = seen_area(np.zeros(2), 3.0, obs, sig, bounds).area
    print(f"\nchoose_command median {1e3 * np.median(times):.1f} ms; {moves} moves")
    assert moves >= 10 and cov.union().area > 2.0 * first


def test_obstacle_arrays_of_tuples_equal_the_checked_loop_bit_for_bit():
    """A list of well-formed obstacle tuples is converted all at once: the same arrays,
    bit for bit, as obstacle by obstacle (written out here); a bad one anywhere still
    gets the loop's refusal naming it."""

    def one_by_one(obstacles):
        starts = np.array([np.asarray(p, float) - np.asarray(h, float) for p, _, h in obstacles])
        ends = np.array([np.asarray(p, float) + np.asarray(h, float) for p, _, h in obstacles])
        return starts, ends, np.array([float(r) for _, r, _ in obstacles])

    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 60):
        obs = random_obstacles(rng, n, spread=30.0)
        obs[0] = ([1, 2], 0.25, (0.5, -0.5))  # lists, tuples and ints are obstacles too
        for got, want in zip(obstacle_arrays(obs), one_by_one(obs)):
            assert got.dtype == want.dtype and got.shape == want.shape
            np.testing.assert_array_equal(got, want)
        grown = obstacle_arrays(obs, grow=0.1)
        np.testing.assert_array_equal(grown.radii, one_by_one(obs)[2] + 0.1)
    good = random_obstacles(rng, 3)
    for bad, match in (
        ((np.array([np.nan, 0.0]), 0.1, np.zeros(2)), "obstacle 2 point must be finite"),
        ((np.zeros(2), -0.1, np.zeros(2)), "obstacle 2 radius must be finite and >= 0"),
        ((np.zeros(3), 0.1, np.zeros(2)), "obstacle 2 point must be a 2-vector"),
        ((np.zeros(2), 0.1, np.array([np.inf, 0.0])), "obstacle 2 half_extent must be finite"),
        ((np.zeros(2), 0.1), "obstacle 2 must be"),
    ):
        with pytest.raises(ValueError, match=match):
            obstacle_arrays(good[:2] + [bad] + good[2:])


def test_a_cores_obstacles_are_its_fused_maps_landmarks():
    """RobotCore._obstacles against the map read entry by entry: every landmark (plain
    or unique) and nothing else, its point, radius and half extent, its 2 x 2 block."""
    from maslam_testbed.runner import run_in_process
    from maslam_testbed.world import load_world

    from conftest import WORLDS
    from maslam_robot import entries

    _, cores = run_in_process(load_world(WORLDS / "courtyard.yaml"), 0, 15)
    for core in cores.values():
        M = core.fused_map()
        obstacles, covs = core._obstacles(M)
        want = [
            (i, e) for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist()))
            if k in (entries.LANDMARK, entries.UNIQUE_LANDMARK)
        ]  # fmt: skip
        assert len(want) == len(obstacles) == len(covs) > 0
        for (i, _), (p, r, h), c in zip(want, obstacles, covs):
            s = entries.entry_slice(i)
            np.testing.assert_array_equal(p, M.x[s])
            assert isinstance(r, float) and r == M.shapes[i, 0]
            np.testing.assert_array_equal(h, M.shapes[i, 1:3])
            np.testing.assert_array_equal(c, M.P[s, s])
        obstacles[0][0][0] += 1.0  # an obstacle's arrays are its own
        assert M.x[entries.entry_slice(want[0][0])][0] != obstacles[0][0][0]


def test_position_sigma_of_many_blocks_is_each_blocks_bit_for_bit():
    """(n, 2, 2) at once gives each block's own value (the turn's obstacle sigmas)."""
    rng = np.random.default_rng(0)
    for n in (0, 1, 3, 17, 200):
        A = rng.normal(size=(n, 2, 2)) * rng.choice([1e-6, 1.0, 1e3], size=(n, 1, 1))
        C = A @ A.transpose(0, 2, 1)
        assert position_sigma(C).tolist() == [float(position_sigma(c)) for c in C]
