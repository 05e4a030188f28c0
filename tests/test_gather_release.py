"""Releasing commitments (issue 16, robot parameter ``gather_release``).

Pure: "done" (enough arrivals in the state) only grows under merges, whatever their
order, and every strategy answers DONE then; the wire form carries arrivals and, without
any, is what it was. Whole runs of ``config/gather/test_gather.yaml`` (the real stack,
in-process) driven past the round the task is truly done: with release on, every robot
learns it is done and the robots leave the way-point (true positions) without collision;
with it off (the control, the paper's) they stay within the radius."""

import itertools

import numpy as np
import pytest

from conftest import TOP
from maslam_robot import gather
from maslam_robot.gather_robot import state_from_wire, state_to_wire
from maslam_testbed.runner import InProcessPeers, TurnLoop, make_cores
from maslam_testbed.world import load_world

GATHER = TOP / "config" / "gather"


def _task(tid=1, needed=2):
    return gather.GatherTask(tid, 1, (1.0, 2.0), needed, 1.5)


def test_done_is_monotone_under_merges_and_every_strategy_answers_done():
    rng = np.random.default_rng(11)
    base = gather.learn(gather.learn(gather.empty_state(), _task(), 1, 0), _task(), 2, 0)
    for _ in range(100):
        parts = []
        for _ in range(3):  # three robots' partial views of who arrived
            s = base
            for r in rng.choice([1, 2, 3], size=int(rng.integers(0, 3)), replace=False):
                s = gather.arrive(s, 1, int(r), int(rng.integers(0, 9)))
            parts.append(s)
        m = gather.merge_states
        whole = m(m(parts[0], parts[1]), parts[2])
        robots = {r for p in parts for (_, r) in p.arrived}
        assert gather.believes_done(whole, 1) == (len(robots) >= 2)  # brute force count
        for x, y, z in itertools.permutations(parts):
            assert m(m(x, y), z) == whole
            assert gather.believes_done(m(x, y), 1) <= gather.believes_done(whole, 1)
        for strategy in gather.STRATEGIES:
            action = gather.decide(strategy, 1, whole, 1, True)
            assert (action == gather.DONE) == gather.believes_done(whole, 1)


def test_arrivals_on_the_wire():
    s = gather.commit(gather.learn(gather.empty_state(), _task(), 1, 3), 1, 1, 3)
    assert "arrived" not in state_to_wire(s)  # without release: the wire of before
    s = gather.arrive(s, 1, 1, 9)
    assert state_to_wire(s)["arrived"] == [[1, 1, 9]]
    assert state_from_wire(state_to_wire(s)) == s
    bad = state_to_wire(s)
    bad["arrived"].append([4, 2, 1])
    with pytest.raises(ValueError, match="unknown task"):
        state_from_wire(bad)


def _run_past_done(seed, strategy, release, after=25, cap=150):
    """The in-process run of runner.run_in_process, not stopped when the task is done:
    ``after`` more rounds. Returns (world, loop, cores, round done)."""
    world = load_world(GATHER / "test_gather.yaml")
    cores = make_cores(world, {"gather_strategy": strategy, "gather_release": release})
    peers = InProcessPeers(cores)
    loop = TurnLoop(world, seed, track_coverage=False)
    loop.gather.post_fn = lambda rid, *task: cores[rid].gather.post(*task)

    def turn_fn(rid, round_, detections, neighbours, bumped):
        return cores[rid].take_turn(round_, detections, neighbours, peers, previous_bumped=bumped)

    done_at = None
    for r in range(cap):
        loop.play_round(r, turn_fn)
        if done_at is None and loop.gather.done:
            done_at = r
        if done_at is not None and r >= done_at + after:
            break
    return world, loop, cores, done_at


@pytest.mark.parametrize("seed, strategy", [(0, "go_straight"), (1, "recruit_first")])
def test_released_robots_leave_and_explore_the_control_stays(seed, strategy):
    spec = load_world(GATHER / "test_gather.yaml").tasks[0]
    for release in (False, True):
        world, loop, cores, done_at = _run_past_done(seed, strategy, release)
        assert done_at is not None, (seed, strategy, release)
        assert all(n == 0 for n in loop.sim.collisions.values())
        pos = np.array(loop.gather.positions)  # per round, true, world frame
        dist = np.hypot(*(pos - np.array(spec.waypoint)).transpose(2, 0, 1))  # (rounds, robots)
        ids = list(world.robot_ids)
        arrived = [rid for rid in ids if spec.id in cores[rid].gather.arrived]
        assert len(arrived) >= spec.robots_needed, (release, arrived)
        for rid in ids:
            agent, k = cores[rid].gather, ids.index(rid)
            assert (spec.id in agent.released) == release, (rid, release)
            if not release:  # the control: a robot that came stays within the radius
                if rid in arrived:
                    assert dist[agent.arrived[spec.id] :, k].max() <= spec.radius
                continue
            # Released after the task was truly done, its state showing enough arrived;
            # it explores again: it truly leaves the radius (the arena is 12 x 10 m, it
            # may come back by).
            assert agent.released[spec.id] > done_at
            assert gather.believes_done(agent.state, spec.id)
            assert dist[agent.released[spec.id] :, k].max() > spec.radius, rid
