"""Explorers without a compass at any start heading (issue 11): the arena frame
(``maslam_robot/arena_frame.py``), where the walls are a rectangle, against references
written in the own frame with the walls as a turned polygon (shapely), a brute-force
march and Monte Carlo; and a short run of ``courtyard_no_compass_turned.yaml``."""

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
from shapely import affinity
from shapely.geometry import Point, Polygon

from maslam_robot.arena_frame import ArenaFrame, quarter_remainder
from maslam_robot.contact import blocked_move
from maslam_robot.coverage import seen_area
from maslam_robot.safety import first_contact
from maslam_testbed.runner import robot_parameters, run_in_process, turned_arena
from maslam_testbed.world import load_world

WORLDS = Path(__file__).resolve().parents[1] / "config" / "worlds"
BETA = 0.45
BOUNDS_A = (-3.0, -2.0, 9.0, 7.0)  # the walls in the arena frame


def walls_in_own(beta=BETA, bounds=BOUNDS_A) -> Polygon:
    """The arena as the own frame sees it: the rectangle of A turned by +beta."""
    return affinity.rotate(shapely.box(*bounds), beta, origin=(0, 0), use_radians=True)


def test_quarter_remainder():
    assert quarter_remainder(0.0) == 0.0 and quarter_remainder(-math.pi / 2) == 0.0
    assert quarter_remainder(math.pi) == 0.0
    for a in (0.4, 2.3, -1.9, 3.0, -0.7):
        r = quarter_remainder(a)
        assert abs(r) <= math.pi / 4 + 1e-12
        assert abs(math.sin(2.0 * (a - r))) < 1e-12  # a - r is a quarter turn


def test_turned_arena_is_the_world_rectangle():
    """The walls the runner tells an explorer, taken back to the world by the true start
    pose, are the world's bounds (corners to 1e-9)."""
    world = load_world(WORLDS / "courtyard_no_compass_turned.yaml")
    for spec in world.robots:
        beta, (x0, y0, x1, y1) = turned_arena(world, spec)
        assert beta != 0.0
        corners_a = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        world_xy = world.to_world_frame(spec.id, corners_a @ ArenaFrame(beta).R_out.T)
        xmin, ymin, xmax, ymax = world.bounds
        assert sorted(map(tuple, np.round(world_xy, 9))) == sorted(
            [(xmin, ymin), (xmin, ymax), (xmax, ymin), (xmax, ymax)]
        )
        p = robot_parameters(world, spec)
        assert p["arena_turn"] == beta and p["arena"] == [x0, y0, x1, y1]
    # scripted robots keep today's parameters (no walls), explorers at quarter turns too
    relay = load_world(WORLDS / "relay_no_compass.yaml")
    assert "arena_turn" not in robot_parameters(relay, relay.robots[0])
    square = load_world(WORLDS / "courtyard_no_compass.yaml")
    assert all("arena_turn" not in robot_parameters(square, s) for s in square.robots)


def test_seen_area_in_the_arena_frame_is_the_own_frame_one():
    """Seen in A and turned back = seen in the own frame without walls, cut by the turned
    walls (up to the arcs' polygonisation)."""
    A = ArenaFrame(BETA)
    obstacles = [
        (np.array([4.0, 2.0]), 0.5, np.zeros(2)),
        (np.array([1.0, 4.0]), 0.2, np.array([1.0, -0.6])),
    ]
    sigmas = [0.05, 0.1]
    walls = walls_in_own()
    for here in (np.array([2.0, 1.0]), np.array([6.5, 5.5]), np.array([-1.0, 0.5])):
        assert walls.contains(Point(here))
        ours = A.geometry_out(
            seen_area(A.points_in(here), 6.0, A.obstacles_in(obstacles), sigmas, BOUNDS_A)
        )
        ref = seen_area(here, 6.0, obstacles, sigmas, None).intersection(walls)
        assert ours.symmetric_difference(ref).area < 0.01 * ref.area
        assert ours.difference(walls.buffer(1e-6)).area < 1e-9  # never past a wall
        # and the unturned rectangle would be wrong by a lot
        wrong = seen_area(here, 6.0, obstacles, sigmas, BOUNDS_A)
        assert wrong.symmetric_difference(ref).area > 0.05 * ref.area


def test_first_wall_contact_matches_a_march_against_the_turned_walls():
    A = ArenaFrame(BETA)
    walls = walls_in_own()
    rng = np.random.default_rng(4)
    radius = 0.3
    for _ in range(30):
        here = np.array([rng.uniform(-1, 6), rng.uniform(-1, 6)])
        if walls.exterior.distance(Point(here)) <= radius or not walls.contains(Point(here)):
            continue
        heading = rng.uniform(-math.pi, math.pi)
        kind, _, t = first_contact(A.points_in(here), heading - BETA, radius, [], BOUNDS_A)
        assert kind == "wall"
        u = np.array([math.cos(heading), math.sin(heading)])

        def clear(s):  # the disc is inside the (convex) arena, off every wall
            q = Point(here + s * u)
            return walls.contains(q) and walls.exterior.distance(q) > radius

        lo, hi = 0.0, 40.0  # bisection on the first touch
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if clear(mid) else (lo, mid)
        assert t == pytest.approx(lo, abs=1e-6)


def test_blocked_move_in_the_arena_frame_has_the_own_frame_moments():
    """A bump against a post (no walls: the sampled model is equivariant there), sampled
    in A and turned back, against the same sampled in the own frame: moments agree to
    their Monte Carlo error, and a frame turned the wrong way is far off."""
    A = ArenaFrame(BETA)
    mean_s = np.array([0.0, 0.0, 0.3, 1.6, 0.6])
    S = np.diag([0.02, 0.01, 0.01, 0.01, 0.02]) ** 2 * 25
    S[0, 3] = S[3, 0] = 0.3 * math.sqrt(S[0, 0] * S[3, 3])
    he = np.array([[0.0, 0.3]])
    args = dict(robot_radius=0.2, commanded=1.0, forward_sigma=0.05, bounds=None)
    kw = dict(samples=200000, floor=1e-3)
    ref = blocked_move(mean_s, S, [0.3], he, rng=np.random.default_rng(1), **args, **kw)
    m_a, S_a = A.state_in(mean_s, S, 1)
    got_a = blocked_move(
        m_a, S_a, [0.3], A.points_in(he), rng=np.random.default_rng(2), **args, **kw
    )
    got = A.blocked_move_out(got_a, 1)
    assert ref.explained and got.explained and ref.p_bump == pytest.approx(got.p_bump, abs=0.01)
    sd = np.sqrt(np.diag(ref.cov_s))
    assert np.all(np.abs(got.mean_s - ref.mean_s) < 0.05 * sd + 1e-9)
    np.testing.assert_allclose(got.cov_s, ref.cov_s, atol=0.05 * np.outer(sd, sd).max())
    np.testing.assert_allclose(got.mean_xy, ref.mean_xy, atol=2e-3)
    np.testing.assert_allclose(got.J, ref.J, atol=0.05)
    np.testing.assert_allclose(got.Q, ref.Q, atol=0.1 * np.abs(ref.Q).max())
    wrong = ArenaFrame(-BETA).blocked_move_out(got_a, 1)
    assert np.abs(wrong.mean_xy - ref.mean_xy).max() > 0.1


@pytest.mark.scenario
def test_explorers_at_arbitrary_headings_explore_safely():
    """courtyard_no_compass_turned (start headings 0.4, 2.3, -1.9 rad), 40 rounds: no
    collision, the true coverage grows, every true pose stays inside the walls, and each
    robot's own seen area, taken to the world by its true start pose, lies inside the
    arena and inside what its sensor truly saw (but for a sliver of the pose error)."""
    world = load_world(WORLDS / "courtyard_no_compass_turned.yaml")
    loop, cores = run_in_process(world, 0, 40)
    assert sum(loop.sim.collisions.values()) == 0
    truth = loop.coverage
    series = [s["world"] for s in truth.series]
    assert len(series) == 40 and series[-1] > series[20] > series[5] > 0.0
    assert truth.world_fraction() > 0.4
    arena = shapely.box(*world.bounds)
    inner = shapely.box(*world.bounds).buffer(-world.robot_radius + 1e-9)
    for rid, core in cores.items():
        assert all(inner.contains(Point(p[:2])) for p in loop.sim.path(rid))
        start, theta = world.frame_of(rid)
        own = affinity.translate(
            affinity.rotate(core.coverage.own(), theta, origin=(0, 0), use_radians=True),
            *start,
        )
        assert own.area > 50.0
        assert own.difference(arena.buffer(0.3)).area < 1e-3 * own.area, rid
        # the free-area cells inside it (a little in from its edge) were truly seen
        core_own = own.buffer(-0.3)
        cells = shapely.contains_xy(core_own, truth.points[:, 0], truth.points[:, 1])
        assert cells.sum() > 1000
        assert truth.seen[rid][cells].mean() > 0.99, rid
