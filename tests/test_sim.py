"""Simulator and geometry: determinism, motion and sensor statistics, collisions, sight,
visibility polygons against a brute-force reference, and how the shipped worlds behave."""

import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import Point

from maslam_robot.models import MOVE, NONE, TURN, wrap_angle
from maslam_robot.visibility import visibility_polygon
from maslam_robot import geometry
from maslam_robot.entries import DETECTED_LANDMARK as KIND_LANDMARK
from maslam_robot.entries import DETECTED_ROBOT as KIND_ROBOT
from maslam_testbed.sim import CONTACT_EPSILON, Detection, MotionOutcome, Simulator
from maslam_testbed.world import load_world, world_from_dict

WORLDS = Path(__file__).resolve().parents[1] / "config" / "worlds"


def make_world(
    robots,
    landmarks=(),
    bounds=(0.0, 0.0, 30.0, 20.0),
    forward=0.05,
    turn=0.02,
    sensor_range=6.0,
    sigma=0.05,
    radio=15.0,
):
    return world_from_dict(
        {
            "name": "t",
            "bounds": list(bounds),
            "noise": {
                "sensor": {"range": sensor_range, "sigma": sigma},
                "motion": {"forward": forward, "turn": turn},
            },
            "radio": {"range": radio},
            "robot_radius": 0.2,
            "landmarks": list(landmarks),
            "robots": [{"id": i, "start": list(xy), "heading": h} for i, xy, h in robots],
        }
    )


def circle(i, x, y, r, unique=False):
    return {"id": i, "circle": {"center": [x, y], "radius": r}, "unique": unique}


def segment(i, a, b, unique=False):
    return {"id": i, "segment": {"start": list(a), "end": list(b)}, "unique": unique}


def run_tiny(seed, rounds=40):
    sim = Simulator(load_world(WORLDS / "tiny.yaml"), seed)
    log = []
    for step in range(rounds):
        for rid in sim.robot_ids:
            log.append(sim.apply(rid, *sim.scripted_command(rid, step)))
            log.append(tuple(sim.detections(rid)))
            log.append(tuple(sim.neighbours(rid)))
    return sim, log


# --------------------------------------------------------------------------- determinism


def test_same_seed_same_run_bit_for_bit():
    sim_a, log_a = run_tiny(7)
    sim_b, log_b = run_tiny(7)
    assert log_a == log_b
    for rid in sim_a.robot_ids:
        assert np.array_equal(np.array(sim_a.path(rid)), np.array(sim_b.path(rid)))


def test_different_seeds_differ():
    sim_a, log_a = run_tiny(1)
    sim_b, log_b = run_tiny(2)
    assert log_a != log_b
    assert not np.array_equal(sim_a.pose(1), sim_b.pose(1))


def test_one_robots_extra_calls_do_not_change_another_robots_noise():
    world = make_world(
        [(1, (2.0, 2.0), 0.0), (2, (2.0, 18.0), 0.0)], landmarks=[circle(1, 6.0, 18.0, 0.3)]
    )
    quiet, busy = Simulator(world, 3), Simulator(world, 3)
    for _ in range(20):
        for _ in range(3):  # robot 1 senses and turns more often in `busy`
            busy.detections(1)
            busy.apply(1, TURN, 0.1)
        out_quiet = quiet.apply(2, MOVE, 0.5), quiet.detections(2)
        out_busy = busy.apply(2, MOVE, 0.5), busy.detections(2)
        assert out_quiet == out_busy


def test_noise_of_one_object_does_not_depend_on_what_else_is_visible():
    # Robot b drives 2 m north, where the wall (3) hides landmark 1; landmark 2 stays visible.
    world = make_world(
        [(1, (2.0, 10.0), math.pi / 2)],
        forward=0.0,
        landmarks=[
            circle(1, 6.0, 10.0, 0.3),
            circle(2, 2.0, 14.5, 0.3),
            segment(3, (4.0, 10.5), (4.0, 13.0)),
        ],
    )
    a, b = Simulator(world, 5), Simulator(world, 5)
    b.apply(1, MOVE, 2.0)  # motion stream only
    for _ in range(5):
        da = {d.id: d for d in a.detections(1)}
        db = {d.id: d for d in b.detections(1)}
        assert 1 in da and 1 not in db and 2 in da and 2 in db
        noise_a = np.array([da[2].dx, da[2].dy]) - ([2.0, 14.5] - a.pose(1)[:2])
        noise_b = np.array([db[2].dx, db[2].dy]) - ([2.0, 14.5] - b.pose(1)[:2])
        np.testing.assert_allclose(noise_a, noise_b, rtol=0, atol=1e-12)


def test_seed_must_be_non_negative_int():
    world = make_world([(1, (2.0, 2.0), 0.0)])
    for bad in (-1, 1.5, "3", None):
        with pytest.raises(ValueError, match="seed"):
            Simulator(world, bad)


# --------------------------------------------------------------------------- motion


def open_strip(forward=0.05, turn=0.02):
    return make_world(
        [(1, (1.0, 0.0), 0.0)], bounds=(0.0, -50.0, 1e5, 50.0), forward=forward, turn=turn
    )


def test_move_statistics_match_fractional_noise():
    sim = Simulator(open_strip(forward=0.1), 11)
    f, n = 2.0, 4000
    actual = np.array([sim.apply(1, MOVE, f).actual for _ in range(n)])
    steps = np.diff(np.array(sim.path(1))[:, 0])
    np.testing.assert_allclose(steps, actual, rtol=0, atol=1e-9)  # truth moved by `actual`
    s = 0.1 * f
    assert abs(actual.mean() - f) < 4.0 * s / math.sqrt(n)
    assert actual.std(ddof=1) == pytest.approx(s, rel=0.06)
    assert sim.collisions[1] == 0


def test_turn_statistics_match_fractional_noise():
    sim = Simulator(open_strip(turn=0.05), 12)
    theta, n = 1.2, 4000
    actual = np.array([sim.apply(1, TURN, theta).actual for _ in range(n)])
    headings = np.array(sim.path(1))[:, 2]
    dphi = np.array([wrap_angle(b - a) for a, b in zip(headings[:-1], headings[1:])])
    np.testing.assert_allclose(dphi, actual, atol=1e-9)
    s = 0.05 * theta
    assert abs(actual.mean() - theta) < 4.0 * s / math.sqrt(n)
    assert actual.std(ddof=1) == pytest.approx(s, rel=0.06)
    # turning in place: the position never changes
    assert np.all(np.array(sim.path(1))[:, :2] == [1.0, 0.0])


def test_moves_never_go_sideways():
    world = make_world([(1, (50.0, 50.0), 0.0)], bounds=(0.0, 0.0, 100.0, 100.0), forward=0.2)
    sim = Simulator(world, 4)
    rng = np.random.default_rng(0)
    for _ in range(200):
        sim.apply(1, TURN, float(rng.uniform(-3, 3)))
        before = sim.pose(1)
        out = sim.apply(1, MOVE, 0.5)
        after = sim.pose(1)
        d = after[:2] - before[:2]
        u = np.array([math.cos(before[2]), math.sin(before[2])])
        assert abs(d[0] * u[1] - d[1] * u[0]) < 1e-12  # lateral displacement
        assert d @ u == pytest.approx(out.actual, abs=1e-12)
        assert after[2] == before[2]  # a move never turns
    # heading exactly along +x: lateral displacement is exactly zero
    sim2 = Simulator(make_world([(1, (1.0, 3.0), 0.0)], forward=0.2), 0)
    sim2.apply(1, MOVE, 2.0)
    assert sim2.pose(1)[1] == 3.0


def test_none_command_does_nothing_but_consumes_one_draw():
    world = make_world([(1, (2.0, 2.0), 0.0)])
    a, b = Simulator(world, 9), Simulator(world, 9)
    out = a.apply(1, NONE, 0.0)
    assert out == MotionOutcome(commanded=0.0, actual=0.0, collided=False)
    np.testing.assert_array_equal(a.pose(1), [2.0, 2.0, 0.0])
    b.apply(1, TURN, 0.0)  # also one draw
    assert a.apply(1, MOVE, 1.0) == b.apply(1, MOVE, 1.0)
    assert len(a.path(1)) == 3


@pytest.mark.parametrize(
    "kind, amount, pattern",
    [
        (MOVE, -1.0, "move amount must be >= 0"),
        (TURN, float("nan"), "finite"),
        (7, 1.0, "command kind"),
    ],
)
def test_bad_commands_raise(kind, amount, pattern):
    sim = Simulator(make_world([(1, (2.0, 2.0), 0.0)]), 0)
    with pytest.raises(ValueError, match=pattern):
        sim.apply(1, kind, amount)
    with pytest.raises(ValueError, match="unknown robot id 5"):
        sim.pose(5)


# --------------------------------------------------------------------------- collisions


def test_move_into_circle_stops_at_contact_and_counts():
    world = make_world(
        [(1, (2.0, 5.0), 0.0)], landmarks=[circle(1, 6.0, 5.0, 0.5)], forward=0.0, turn=0.0
    )
    sim = Simulator(world, 0)
    out = sim.apply(1, MOVE, 10.0)
    assert out.collided and out.commanded == 10.0
    contact = 6.0 - 0.5 - 0.2 - 2.0
    assert out.actual == pytest.approx(contact - CONTACT_EPSILON, abs=1e-12)
    gap = np.linalg.norm(sim.pose(1)[:2] - [6.0, 5.0]) - 0.7
    assert 0.0 < gap <= 1.01 * CONTACT_EPSILON
    assert sim.collisions[1] == 1
    # pushing on: no progress, another collision; backing away is free
    assert abs(sim.apply(1, MOVE, 1.0).actual) < 1e-12 and sim.collisions[1] == 2
    sim.apply(1, TURN, math.pi)
    out = sim.apply(1, MOVE, 1.0)
    assert not out.collided and out.actual == 1.0 and sim.collisions[1] == 2


def test_move_short_of_obstacle_is_not_a_collision():
    world = make_world(
        [(1, (2.0, 5.0), 0.0)], landmarks=[circle(1, 6.0, 5.0, 0.5)], forward=0.0, turn=0.0
    )
    sim = Simulator(world, 0)
    out = sim.apply(1, MOVE, 3.2)
    assert not out.collided and out.actual == 3.2 and sim.collisions[1] == 0


def test_move_into_segment_wall_and_robot_collide():
    world = make_world(
        [(1, (2.0, 5.0), 0.0), (2, (2.0, 10.0), math.pi / 2), (3, (2.0, 14.0), 0.0)],
        landmarks=[segment(1, (8.0, 3.0), (8.0, 7.0))],
        forward=0.0,
        turn=0.0,
    )
    sim = Simulator(world, 0)
    out = sim.apply(1, MOVE, 20.0)  # segment at x = 8
    assert out.collided and sim.pose(1)[0] == pytest.approx(8.0 - 0.2 - CONTACT_EPSILON)
    out = sim.apply(2, MOVE, 20.0)  # robot 3 four metres ahead
    assert out.collided
    assert np.linalg.norm(sim.pose(2)[:2] - sim.pose(3)[:2]) == pytest.approx(0.4, abs=1e-5)
    out = sim.apply(3, MOVE, 100.0)  # the wall at x = 30
    assert out.collided and sim.pose(3)[0] == pytest.approx(30.0 - 0.2 - CONTACT_EPSILON)
    assert sim.collisions == {1: 1, 2: 1, 3: 1}


def test_collision_consumes_the_same_draws():
    blocked = make_world([(1, (2.0, 5.0), 0.0)], landmarks=[circle(1, 4.0, 5.0, 0.5)])
    free = make_world([(1, (2.0, 5.0), 0.0)], landmarks=[circle(1, 4.0, 15.0, 0.5)])
    a, b = Simulator(blocked, 21), Simulator(free, 21)
    assert a.apply(1, MOVE, 5.0).collided and not b.apply(1, MOVE, 5.0).collided
    assert a.apply(1, TURN, 1.0) == b.apply(1, TURN, 1.0)


def test_grazing_a_circle_sideways_is_free():
    world = make_world(
        [(1, (2.0, 5.0), 0.0)], landmarks=[circle(1, 6.0, 5.71, 0.5)], forward=0.0, turn=0.0
    )
    assert not Simulator(world, 0).apply(1, MOVE, 8.0).collided


# --------------------------------------------------------------------------- sensing


def ids(dets, kind=KIND_LANDMARK):
    return [d.id for d in dets if d.kind == kind]


def test_line_of_sight_blocked_by_circle():
    target = circle(1, 8.0, 5.0, 0.3)
    blocked = make_world([(1, (2.0, 5.0), 0.0)], landmarks=[target, circle(2, 5.0, 5.2, 0.5)])
    clear = make_world([(1, (2.0, 5.0), 0.0)], landmarks=[target, circle(2, 5.0, 6.0, 0.5)])
    assert ids(Simulator(blocked, 0).detections(1)) == [2]
    assert ids(Simulator(clear, 0).detections(1)) == [1, 2]


def test_line_of_sight_blocked_by_segment():
    target = circle(1, 8.0, 5.0, 0.3)
    blocked = make_world(
        [(1, (2.0, 5.0), 0.0)], landmarks=[target, segment(2, (5.0, 3.0), (5.0, 7.0))]
    )
    clear = make_world(
        [(1, (2.0, 5.0), 0.0)], landmarks=[target, segment(2, (5.0, 5.5), (5.0, 7.0))]
    )
    assert ids(Simulator(blocked, 0).detections(1)) == [2]
    assert ids(Simulator(clear, 0).detections(1)) == [1, 2]


def test_landmarks_block_robots_but_robots_block_nothing():
    world = make_world(
        [(1, (2.0, 5.0), 0.0), (2, (4.0, 5.0), 0.0), (3, (2.0, 9.0), 0.0)],
        landmarks=[circle(1, 6.0, 5.0, 0.3), segment(2, (1.0, 7.0), (3.0, 7.0))],
    )
    dets = Simulator(world, 0).detections(1)
    assert ids(dets) == [1, 2]  # landmark 1 seen past robot 2; the segment sees its own point
    assert ids(dets, KIND_ROBOT) == [2]  # robot 3 hidden behind the segment


def test_sensor_range_cut_off():
    world = make_world(
        [(1, (2.0, 10.0), 0.0)], landmarks=[circle(1, 7.99, 10.0, 0.3), circle(2, 2.0, 16.01, 0.3)]
    )
    assert ids(Simulator(world, 0).detections(1)) == [1]
    world = make_world([(1, (2.0, 10.0), 0.0), (2, (8.01, 10.0), 0.0), (3, (2.0, 4.01), 0.0)])
    assert ids(Simulator(world, 0).detections(1), KIND_ROBOT) == [3]


def test_per_robot_sensor_override_is_used(tmp_path):
    data = {
        "name": "o",
        "bounds": [0, 0, 30, 20],
        "noise": {
            "sensor": {"range": 6.0, "sigma": 0.05},
            "motion": {"forward": 0.0, "turn": 0.0},
        },
        "radio": {"range": 15.0},
        "robot_radius": 0.2,
        "landmarks": [circle(1, 10.0, 10.0, 0.3)],
        "robots": [
            {"id": 1, "start": [2.0, 10.0], "heading": 0.0, "sensor": {"range": 9.0}},
            {"id": 2, "start": [18.0, 10.0], "heading": 0.0},
        ],
    }
    sim = Simulator(world_from_dict(data), 0)
    assert ids(sim.detections(1)) == [1] and ids(sim.detections(2)) == []


def test_detection_fields_and_order():
    world = make_world(
        [(1, (5.0, 5.0), 0.0), (3, (5.0, 8.0), 0.0), (2, (8.0, 5.0), 0.0)],
        landmarks=[segment(4, (3.0, 2.0), (7.0, 2.0), unique=True), circle(2, 2.0, 5.0, 0.4)],
    )
    dets = Simulator(world, 0).detections(1)
    assert [(d.kind, d.id) for d in dets] == [
        (KIND_LANDMARK, 2),
        (KIND_LANDMARK, 4),
        (KIND_ROBOT, 2),
        (KIND_ROBOT, 3),
    ]
    seg = dets[1]
    assert isinstance(seg, Detection) and seg.unique and seg.radius == 0.0
    assert (seg.half_extent_x, seg.half_extent_y) == (2.0, 0.0)
    assert (seg.dx, seg.dy) == pytest.approx((0.0, -3.0), abs=0.3)
    assert dets[0].radius == 0.4 and not dets[0].unique
    assert dets[2].radius == 0.2 and (dets[2].dx, dets[2].dy) == pytest.approx((3.0, 0.0), abs=0.3)


def test_detection_noise_matches_sigma():
    world = make_world([(1, (2.0, 5.0), 0.0)], landmarks=[circle(1, 5.0, 7.0, 0.3)], sigma=0.2)
    sim = Simulator(world, 13)
    n = 3000
    z = np.array([[d.dx, d.dy] for _ in range(n) for d in sim.detections(1)])
    assert z.shape == (n, 2)
    err = z - [3.0, 2.0]
    assert np.all(np.abs(err.mean(axis=0)) < 4.0 * 0.2 / math.sqrt(n))
    np.testing.assert_allclose(err.std(axis=0, ddof=1), 0.2, rtol=0.06)
    assert abs(np.corrcoef(err.T)[0, 1]) < 0.06


def test_neighbours_by_radio_range():
    world = make_world(
        [
            (1, (2.0, 2.0), 0.0),
            (2, (12.0, 2.0), 0.0),
            (3, (2.0, 18.1), 0.0),
            (4, (17.0, 2.0), 0.0),
        ],
        bounds=(0, 0, 40, 20),
    )
    sim = Simulator(world, 0)
    assert sim.neighbours(1) == [2, 4]  # robot 3 is 16.1 m away; robot 4 exactly 15 m
    assert sim.neighbours(3) == []
    assert sim.neighbours(2) == [1, 4]


# --------------------------------------------------------------------------- geometry


def test_point_and_segment_distances():
    assert geometry.point_segment_distance([0, 1], [-1, 0], [1, 0]) == 1.0
    assert geometry.point_segment_distance([3, 0], [-1, 0], [1, 0]) == 2.0
    assert geometry.point_segment_distance([3, 4], [0, 0], [0, 0]) == 5.0
    assert geometry.segment_segment_distance([0, 0], [2, 2], [0, 2], [2, 0]) == 0.0
    assert geometry.segment_segment_distance([0, 0], [1, 0], [0, 1], [1, 1]) == 1.0
    assert geometry.segment_intersects_circle([0, 0], [4, 0], [2, 0.4], 0.5)
    assert not geometry.segment_intersects_circle([0, 0], [4, 0], [2, 0.6], 0.5)


def test_line_of_sight_skip_and_grow():
    obstacles = [((5.0, 0.0), 0.5, (0.0, 0.0)), ((5.0, 3.0), 0.0, (0.0, 1.0))]
    assert not geometry.line_of_sight([0, 0], [10, 0], obstacles)
    assert geometry.line_of_sight([0, 0], [10, 0], obstacles, skip=[0])
    assert geometry.line_of_sight([0, 1.0], [10, 1.0], obstacles)
    assert not geometry.line_of_sight([0, 1.0], [10, 1.0], obstacles, grow=0.6)
    assert not geometry.line_of_sight([0, 2.5], [10, 2.5], obstacles)  # the segment


def random_capsules(rng, n, lo=1.0, hi=19.0):
    out = []
    for _ in range(n):
        point = rng.uniform(lo, hi, 2)
        if rng.random() < 0.5:
            out.append((point, float(rng.uniform(0.2, 1.5)), (0.0, 0.0)))
        else:
            r = 0.0 if rng.random() < 0.6 else float(rng.uniform(0.1, 0.5))
            out.append((point, r, rng.uniform(-3, 3, 2)))
    return out


def test_swept_disc_contact_against_sampling():
    rng = np.random.default_rng(1)
    rho = 0.2
    hits = 0
    for _ in range(1000):
        cap = random_capsules(rng, 1)[0]
        start, ends, radii = geometry.obstacle_arrays([cap])
        p = rng.uniform(0, 20, 2)
        if geometry.point_segment_distance(p, start[0], ends[0]) <= radii[0] + rho:
            continue
        u = rng.normal(size=2)
        u /= np.linalg.norm(u)
        t = geometry.swept_disc_contact_distance(p, u, rho, [cap])
        ts = np.linspace(0.0, min(t, 40.0), 2000)
        dist = geometry.point_segments_distance(p + ts[:, None] * u, start[0], ends[0])
        assert dist.min() >= radii[0] + rho - 1e-9  # no overlap before contact
        if math.isfinite(t):
            at = geometry.point_segment_distance(p + t * u, start[0], ends[0])
            assert at == pytest.approx(radii[0] + rho, abs=1e-9)  # touching at contact
            hits += 1
    assert hits > 50


def test_swept_disc_walls_and_discs():
    t = geometry.swept_disc_contact_distance([1, 1], [1, 1], 0.5, bounds=(0, 0, 4, 10))
    assert t == pytest.approx(math.sqrt(2) * 2.5)
    t = geometry.swept_disc_contact_distance([0, 0], [1, 0], 0.2, other_discs=[((3, 0.1), 0.2)])
    assert t == pytest.approx(3 - math.sqrt(0.16 - 0.01))
    assert (
        geometry.swept_disc_contact_distance([0, 0], [-1, 0], 0.2, other_discs=[((3, 0), 0.2)])
        == math.inf
    )


def brute_force_check(origin, sensor_range, obstacles, bounds, grow=None, n=1500, seed=0):
    # the shared (robot-side) construction, against the testbed's own line of sight
    vis = visibility_polygon(origin, sensor_range, obstacles, bounds=bounds, grow=grow)
    starts, ends, radii = geometry.obstacle_arrays(obstacles, grow)
    rng = np.random.default_rng(seed)
    pts = origin + rng.uniform(-sensor_range, sensor_range, size=(n, 2))
    boundary = vis.boundary
    disc_sliver = sensor_range * (1.0 - math.cos(math.pi / 64)) + 2e-3
    checked = 0
    for p in pts:
        inside_bounds = bounds[0] <= p[0] <= bounds[2] and bounds[1] <= p[1] <= bounds[3]
        ref = (
            inside_bounds
            and np.linalg.norm(p - origin) <= sensor_range
            and geometry.line_of_sight(origin, p, obstacles, grow=grow)
        )
        got = vis.contains(Point(p))
        if got and not ref:  # never claims hidden area as seen, beyond float noise
            assert boundary.distance(Point(p)) < 2e-3, (p, ref, got)
        if ref and not got:  # may hide a sliver: the sensor disc is an inscribed 64-gon
            assert boundary.distance(Point(p)) < disc_sliver, (p, ref, got)
        checked += 1
    return vis, checked


def test_visibility_polygon_matches_brute_force():
    rng = np.random.default_rng(42)
    bounds = (0.0, 0.0, 20.0, 20.0)
    for trial in range(6):
        obstacles = random_capsules(rng, 6)
        origin = rng.uniform(2, 18, 2)
        starts, ends, radii = geometry.obstacle_arrays(obstacles)
        keep = [
            ob
            for ob, a, b, r in zip(obstacles, starts, ends, radii)
            if geometry.point_segment_distance(origin, a, b) > r + 0.3
        ]
        vis, _ = brute_force_check(origin, 7.0, keep, bounds, seed=trial)
        assert 0.0 < vis.area <= math.pi * 49.0


def test_visibility_polygon_with_grow_matches_brute_force():
    obstacles = [
        ((6.0, 5.0), 0.5, (0.0, 0.0)),
        ((5.0, 9.0), 0.0, (1.5, 0.5)),
        ((2.0, 8.0), 0.0, (0.0, 1.0)),
    ]
    grow = [0.3, 0.4, 0.0]
    vis_grown, _ = brute_force_check((3.0, 5.0), 6.0, obstacles, (0, 0, 12, 12), grow=grow)
    vis, _ = brute_force_check((3.0, 5.0), 6.0, obstacles, (0, 0, 12, 12))
    assert vis_grown.area < vis.area
    assert vis_grown.difference(vis).area < 1e-6  # growing only hides more


def test_true_visibility_is_the_visibility_polygon_at_the_true_pose():
    sim = Simulator(load_world(WORLDS / "tiny.yaml"), 0)
    for step in range(10):
        for rid in sim.robot_ids:
            sim.apply(rid, *sim.scripted_command(rid, step))
    vis = sim.true_visibility(1)
    ref = visibility_polygon(sim.pose(1)[:2], 6.0, sim.world.obstacles, bounds=sim.world.bounds)
    assert vis.symmetric_difference(ref).area < 1e-9
    assert sim.world.bounds_polygon().contains(vis)
    # every detected segment's point lies on the visible region's edge; for a detected
    # circle (whose centre is inside the obstacle) the near side of its surface is visible
    here = sim.pose(1)[:2]
    detected = [d for d in sim.detections(1) if d.kind == KIND_LANDMARK]
    assert detected
    for d in detected:
        landmark = sim.world.landmark_by_id(d.id)
        point = landmark.point
        if landmark.shape == "circle":
            towards = (here - point) / np.linalg.norm(here - point)
            point = point + (landmark.radius + 1e-3) * towards
        assert vis.buffer(1e-6).contains(Point(point))


# --------------------------------------------------------------------------- shipped worlds


def run(world_name, seed, rounds, sense=False):
    sim = Simulator(load_world(WORLDS / f"{world_name}.yaml"), seed)
    return sim, sim.run_scripted(rounds, sense=sense)


@pytest.mark.parametrize(
    "name, rounds",
    [
        ("tiny", 100),
        ("loop", 500),
        ("courtyard_scripted", 300),
        ("relay", 300),
        ("unique_landmark", 300),
    ],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shipped_scripted_worlds_never_collide(name, rounds, seed):
    sim, _ = run(name, seed, rounds)
    assert sim.collisions == {rid: 0 for rid in sim.robot_ids}


def test_loop_world_closes_the_loop():
    sim, log = run("loop", 0, 160, sense=True)
    seen_first = set(log[0][1][0])
    lap = 76
    later = set().union(*(set(log[k][1][0]) for k in range(lap, lap + 5)))
    assert seen_first and seen_first & later  # back at the start, the first landmarks again
    assert set().union(*(set(entry[1][0]) for entry in log)) == {
        lm.id for lm in sim.world.landmarks
    }
    assert np.linalg.norm(sim.path(1)[lap][:2] - sim.start(1)[:2]) < 1.5


def test_courtyard_scripted_pairs_meet_early():
    first = {}
    sim, log = run("courtyard_scripted", 0, 50, sense=True)
    for step, entry in enumerate(log):
        for rid, (_, robots) in entry.items():
            for other in robots:
                first.setdefault(frozenset((rid, other)), step)
    assert set(first) == {frozenset(p) for p in [(1, 2), (1, 3), (2, 3)]}
    # The world exists for consistency after contact: every pair must have met within
    # the first half of these 50 rounds (measured: steps 12, 19, 20).
    assert max(first.values()) <= 25
    # ... and at a step where the truth puts them within sensor range of each other
    # (an independent check of the detection: true positions, not the sensor model).
    world = load_world(WORLDS / "courtyard_scripted.yaml")
    for pair, step in first.items():
        a, b = sorted(pair)
        # the log is taken after every robot moved in that step: poses step + 1
        pa, pb = (np.asarray(sim.path(r)[step + 1][:2]) for r in (a, b))
        reach = max(world.robot_by_id(r).sensor.range for r in (a, b))
        assert np.linalg.norm(pa - pb) <= reach


def test_relay_world_meets_in_order_and_never_links_1_and_3():
    for seed in (0, 1):
        sim, log = run("relay", seed, 300, sense=True)
        first = {}
        seen = {rid: set() for rid in sim.robot_ids}
        for step, entry in enumerate(log):
            for rid, (landmarks, robots) in entry.items():
                seen[rid] |= set(landmarks)
                for other in robots:
                    first.setdefault(frozenset((rid, other)), step)
        assert first[frozenset((1, 2))] < first[frozenset((2, 3))]
        assert frozenset((1, 3)) not in first
        unique = {lm.id for lm in sim.world.landmarks if lm.unique}
        assert not (seen[1] & seen[3] & unique)
        assert not (seen[1] & seen[3])


def test_unique_landmark_world_links_only_through_the_landmark():
    sim, log = run("unique_landmark", 0, 150, sense=True)
    seen = {rid: set() for rid in sim.robot_ids}
    for entry in log:
        for rid, (landmarks, robots) in entry.items():
            assert robots == []
            seen[rid] |= set(landmarks)
    shared = seen[1] & seen[2]
    assert shared == {7} and sim.world.landmark_by_id(7).unique
