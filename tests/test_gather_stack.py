"""The gathering task on the real stack (issue 16): robot cores, map exchange, testbed.

Against the truth: who told whom (a relay two meetings away, with the way-point placed in
the receiver's frame within the chi-square bound of its estimated origin), refusals,
and whole runs that must end with the required robots truly within the radius and no
collision."""

import dataclasses
import math

import numpy as np
import pytest

from conftest import TOP, WORLDS
from maslam_robot import entries, gather
from maslam_robot.gather_robot import state_from_wire, state_to_wire
from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.world import TaskSpec, WorldError, load_world, world_from_dict

GATHER = TOP / "config" / "gather"
CHI2_2DOF_999 = 13.815510557964274


def test_relay_two_meetings_away_and_placed_through_the_relayed_origin():
    world = load_world(WORLDS / "relay.yaml")
    task = TaskSpec(1, 1, 0, (20.0, 12.0), 3, 2.0)
    # Radio 8 m: robot 2 passes 5 m from each of the others, which stay >= 13.7 m apart.
    world = dataclasses.replace(world, tasks=(task,), radio_range=8.0)
    loop, cores = run_in_process(world, 0, 40, overrides={"gather_strategy": "recruit_first"})
    g2, g3 = cores[2].gather, cores[3].gather
    assert g2.learned_from == {1: 1}
    assert g3.learned_from == {1: 2}  # from robot 2, never from robot 1
    learned3 = g3.state.learned[(1, 3)]
    # Robots 1 and 3 were never in radio range up to then (true positions, every round).
    pos = np.array(loop.gather.positions)  # (rounds, robots, 2)
    gap = np.hypot(*(pos[: learned3 + 1, 0] - pos[: learned3 + 1, 2]).T)
    assert gap.min() > world.radio_range
    # Placed in robot 3's frame through its estimate of robot 1's origin: p3 = p1 + O1^3.
    M = cores[3].fused_map()
    i = M.index()[entries.origin_id(1)]
    sl = entries.entry_slice(i)
    w3 = g3.waypoint_in_own(1)
    truth = np.array(task.waypoint) - np.asarray(world.robot_by_id(3).start)
    err = w3 - truth
    assert float(err @ np.linalg.solve(M.P[sl, sl], err)) < CHI2_2DOF_999


def test_posted_tasks_refused_with_a_reason_and_nothing_changes():
    world = load_world(GATHER / "test_gather.yaml")
    world = dataclasses.replace(world, tasks=())
    _, cores = run_in_process(world, 0, 4)
    core = cores[1]
    start = np.asarray(world.robot_by_id(1).start)
    # The post at (6, 1) in the world (landmark 4, r = 0.3): does robot 1 know it?
    M = core.fused_map()
    assert 4 in M.ids.tolist()
    before = core.gather.state
    cases = {
        "inside known obstacle": (6.0, 1.0),
        "outside the arena": (-1.0, 5.0),
        "finite": (math.nan, 2.0),
    }
    for words, (x, y) in cases.items():
        wx, wy = x - start[0], y - start[1]
        reason = core.gather.post(1, wx, wy, 2, 1.0)
        assert words in reason, reason
    assert "exceeds the team" in core.gather.post(1, 2.0, 0.5, 3, 1.0)
    assert "radius" in core.gather.post(1, 2.0, 0.5, 2, 0.0)
    assert core.gather.state is before and not core.gather.active
    assert core.gather.post(1, 4.0 - start[0], 3.0 - start[1], 2, 1.0) == ""
    assert "already known" in core.gather.post(1, 1.0, 1.0, 2, 1.0)


def test_a_request_tells_the_responder_the_requesters_task():
    """The gathering state a map request carries reaches the responder, as a reply's
    reaches the requester (the request's check dropped it before: only replies spread a
    task, and a responder learned nothing from being asked)."""
    world = dataclasses.replace(load_world(GATHER / "test_gather.yaml"), tasks=())
    _, cores = run_in_process(world, 0, 4)
    asker, responder = cores[1], cores[2]
    start = np.asarray(world.robot_by_id(1).start)
    assert asker.gather.post(1, 4.0 - start[0], 3.0 - start[1], 2, 1.0) == ""
    assert not responder.gather.active
    asker.neighbours, responder.neighbours = (2,), (1,)
    request = asker.exchange._request(2, {})
    assert request.gather  # the asker's state, with the task
    reply = responder.handle_request(request)
    assert responder.gather.active and responder.gather.learned_from == {1: 1}
    assert reply.gather  # and the responder now passes it on
    assert responder.gather.messages_received == 1


@pytest.mark.parametrize(
    "task, field, words",
    [
        ({"waypoint": [6.0, 1.1]}, "tasks[0].waypoint", "inside landmark 4"),
        ({"waypoint": [13.0, 1.0]}, "tasks[0].waypoint", "outside bounds"),
        ({"robot": 7}, "tasks[0].robot", "unknown robot"),
        ({"robots_needed": 3}, "tasks[0].robots_needed", "exceeds the team"),
        ({"radius": math.inf}, "tasks[0].radius", "finite"),
    ],
)
def test_world_file_tasks_checked_by_the_loader(task, field, words):
    import yaml

    data = yaml.safe_load((GATHER / "test_gather.yaml").read_text())
    data["tasks"][0].update(task)
    with pytest.raises(WorldError) as err:
        world_from_dict(data, "test_gather.yaml")
    assert field in str(err.value) and words in str(err.value)


def test_state_on_the_wire_round_trips_and_bad_input_is_refused():
    rng = np.random.default_rng(3)
    s = gather.empty_state()
    for tid in (1, 2):
        t = gather.GatherTask(tid, 1 + tid, (float(rng.normal()), 2.5), 2, 1.5)
        s = gather.learn(s, t, 1, int(rng.integers(0, 9)))
        s = gather.commit(s, tid, 2, 4)
    s = gather.assign_roles(s, 1, 1, 3, {1: 2.0, 3: 5.0}, 7)
    s = gather.report_goodness(s, 3, 7, 0.125)
    assert state_from_wire(state_to_wire(s)) == s
    bad = state_to_wire(s)
    bad["learned"].append([9, 1, 0])  # a task nobody defined
    with pytest.raises(ValueError, match="unknown task"):
        state_from_wire(bad)
    bad = state_to_wire(s)
    bad["tasks"][0][2] = math.nan
    with pytest.raises(ValueError, match="finite"):
        state_from_wire(bad)


def test_gathering_completes_without_collisions_over_20_seeds():
    world = load_world(GATHER / "test_gather.yaml")
    spec = world.tasks[0]
    for seed in range(20):
        strategy = gather.STRATEGIES[seed % 3]
        loop, cores = run_in_process(world, seed, 150, overrides={"gather_strategy": strategy})
        results = {rid: core_result(c) for rid, c in cores.items()}
        summary = build_summary(world, seed, 150, "in-process", 0.0, loop, results)
        (task,) = summary["gather"]
        assert task["done"] is not None, (seed, strategy)
        assert all(r["collisions"] == 0 for r in summary["robots"]), (seed, strategy)
        # The robots stay where they stopped: the last true positions are within the radius.
        near = [
            math.hypot(*(loop.sim.pose(r)[:2] - np.array(spec.waypoint))) <= spec.radius
            for r in world.robot_ids
        ]
        assert sum(near) >= spec.robots_needed, (seed, strategy)
        assert task["posted"] == spec.round and task["strategy"] == strategy
        assert set(task["learned"]) == {"1", "2"} and task["known"] is not None
        assert task["messages"] > 0 and task["bytes"] > 0


def test_a_way_point_someone_stands_on_is_still_driven_to():
    """A robot parked on the way-point makes the planner refuse the point itself; the
    driver then aims for the goal disc's free cell nearest to it, and gets there."""
    from maslam_robot.gather_robot import PLAN_RESOLUTION
    from maslam_robot.models import TURN
    from maslam_robot.planner import REFUSED, PlanOptions, plan_path
    from maslam_robot.safety import position_sigma

    world = dataclasses.replace(load_world(GATHER / "test_gather.yaml"), tasks=())
    _, cores = run_in_process(world, 0, 3)
    agent = cores[1].gather
    pose, P_pose, obstacles, covs = agent._margins()
    goal = pose[:2] + np.array([3.0, 0.5])
    parked = obstacles + [(goal.copy(), 0.2, np.zeros(2))]
    covs = np.concatenate([covs, 0.0025 * np.eye(2)[None]])
    cfg = cores[1].config
    sig = np.array([float(position_sigma(c)) for c in covs])
    opts = PlanOptions(resolution=PLAN_RESOLUTION, k_sigma=cfg.safety_sigmas)
    alone = plan_path(
        pose, goal, 1.5, cfg.arena_in_own, parked, sig, cfg.robot_radius,
        float(position_sigma(P_pose[:2, :2])), opts,
    )  # fmt: skip
    assert alone.status == REFUSED
    x = pose.copy()
    for _ in range(20):  # drive the commands without noise until inside the disc
        if math.hypot(*(x[:2] - goal)) <= 1.5:
            break
        cmd = agent._follow(x, P_pose, parked, covs, goal, 1.5)
        assert cmd is not None
        kind, amount = cmd
        if kind == TURN:
            x[2] += amount
        else:
            x[:2] += amount * np.array([math.cos(x[2]), math.sin(x[2])])
    assert math.hypot(*(x[:2] - goal)) <= 1.5


def test_a_robot_at_a_narrow_gap_keeps_its_way_instead_of_turning_back_and_forth():
    """The gather bench's slow run (courtyard with a 5 m radio, go_straight, seed 12): robot
    3 heads for a way-point behind post 19. Planning afresh every turn, it flipped between
    the two sides of the post, because a turn grows the heading's share of its pose sigma
    and a move with landmarks in view shrinks it, opening and closing the gap: it hovered
    for about 145 rounds and the task was done after 205. Keeping last turn's path vertex
    while the straight way there stays safe (gather_robot._kept_target), it was done after
    78. Every kept step is still checked under that turn's margins: no collision."""
    from maslam_testbed.gather_bench import run_one

    world = dataclasses.replace(load_world(WORLDS / "courtyard.yaml"), radio_range=5.0)
    run = run_one(world, "go_straight", 12, 5, 300)
    assert run["collisions"] == 0
    assert run["done"] is not None and run["done"] < 120, run["done"]
