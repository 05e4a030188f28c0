"""The outposts world (issue 16's "robots rarely meet" case of ``bench --section gather``).

The layout's claims against the true geometry (shapely): every room is reachable, the
robots start in different rooms (a wall between every two starts), more than three radio
ranges apart. Then two whole gathering runs on the real stack (in-process, the
benchmark's own task for that seed, about 10 s each): done, with the required robots
truly within the radius at the end, no collision, and every robot but the poster told by
one that already knew, while the two were truly within radio range (true positions)."""

import dataclasses
import itertools
import math

import numpy as np
import pytest
import shapely

from conftest import WORLDS
from maslam_testbed.gather_bench import waypoint_for
from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.world import TaskSpec, load_world

OUTPOSTS = WORLDS / "outposts.yaml"


def _obstacles(world):
    shapes = []
    for lm in world.landmarks:
        if lm.shape == "circle":
            shapes.append(shapely.Point(lm.center).buffer(lm.radius))
        else:
            shapes.append(shapely.LineString([lm.start, lm.end]))
    return shapes


def test_outposts_rooms_connected_and_robots_start_apart():
    world = load_world(OUTPOSTS)
    assert len(world.robots) == 3
    obstacles = _obstacles(world)
    arena = shapely.box(*world.bounds)
    # Free space for a robot's centre: one piece, so every room is reachable.
    free = arena.difference(shapely.unary_union(obstacles).buffer(world.robot_radius))
    assert free.geom_type == "Polygon", free.geom_type
    walls = shapely.unary_union([s for s in obstacles if s.geom_type == "LineString"])
    for a, b in itertools.combinations(world.robots, 2):
        assert math.dist(a.start, b.start) > 3 * world.radio_range
        # A wall between every two starts: different rooms, no line of sight.
        assert shapely.LineString([a.start, b.start]).intersects(walls)


def _run(seed, strategy, max_rounds=300):
    world = load_world(OUTPOSTS)
    w = waypoint_for(world, seed)  # the benchmark's way-point for this seed
    task = TaskSpec(1, 1, 5, (float(w[0]), float(w[1])), 2, 2.0)
    world = dataclasses.replace(world, tasks=(task,))
    loop, cores = run_in_process(
        world, seed, max_rounds, overrides={"gather_strategy": strategy}, track_coverage=False
    )
    results = {rid: core_result(c) for rid, c in cores.items()}
    summary = build_summary(world, seed, max_rounds, "in-process", 0.0, loop, results)
    return world, task, loop, cores, summary


@pytest.mark.parametrize("seed, strategy", [(0, "go_straight"), (1, "recruit_first")])
def test_outposts_gathering_completes_told_only_at_meetings_no_collision(seed, strategy):
    world, task, loop, cores, summary = _run(seed, strategy)
    (t,) = summary["gather"]
    assert t["done"] is not None, t
    assert all(r["collisions"] == 0 for r in summary["robots"])
    pos = np.array(loop.gather.positions)  # per round (robots, 2), true, world frame
    near = np.hypot(*(pos[-1] - np.array(task.waypoint)).T) <= task.radius
    assert near.sum() >= task.robots_needed
    ids = list(world.robot_ids)
    learned = {int(r): v for r, v in t["learned"].items()}
    assert learned[task.robot] == task.round and len(learned) >= task.robots_needed
    for rid, rnd in learned.items():
        if rid == task.robot:
            continue
        # Told by a robot that knew it already, truly within radio range then.
        teller = cores[rid].gather.learned_from[task.id]
        assert learned[teller] <= rnd, (rid, teller)
        a, b = ids.index(rid), ids.index(teller)
        gap = np.hypot(*(pos[rnd - 1 : rnd + 1, a] - pos[rnd - 1 : rnd + 1, b]).T)
        assert gap.min() <= world.radio_range, (rid, teller, rnd, gap)
