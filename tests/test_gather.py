"""Gathering task (maslam_robot.gather) and its stand-in simulation (gather_sim).

References: world-frame truth for frame changes; every ordering of random merges for the
semilattice laws; shapely distances for the grown-obstacle refusals; brute-force
enumeration for the managers' assignments; the true positions for the sim's outcome."""

import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import LineString, Point

from maslam_robot import gather
from maslam_robot.gather import EXPLORE, GO, RECRUIT, WAIT, GatherTask, TaskRefused
from maslam_testbed.gather_sim import GatherConfig, run_gather
from maslam_testbed.world import load_world

TOP = Path(__file__).resolve().parents[1]
BOUNDS = (-2.0, -3.0, 18.0, 12.0)  # the arena in robot 1's frame
IDS = (1, 2, 3)


def _task(**kw):
    base = dict(task_id=7, frame=1, waypoint=(5.0, 4.0), robots_needed=2, radius=1.5)
    base.update(kw)
    return GatherTask(**base)


def test_valid_task_is_accepted():
    assert gather.check_task(_task(), IDS, BOUNDS) == _task()
    assert gather.validate_task(_task(), IDS, BOUNDS) == ""


@pytest.mark.parametrize(
    "change, words",
    [
        (dict(waypoint=(math.nan, 1.0)), "finite"),
        (dict(waypoint=(1.0, math.inf)), "finite"),
        (dict(radius=0.0), "radius"),
        (dict(radius=-1.0), "radius"),
        (dict(radius=math.inf), "radius"),
        (dict(robots_needed=0), "robots needed"),
        (dict(robots_needed=4), "exceeds the team"),
        (dict(task_id=0), "task id"),
        (dict(frame=9), "unknown robot 9"),
        (dict(waypoint=(18.5, 1.0)), "outside the arena"),
        (dict(waypoint=(1.0, -3.0)), "outside the arena"),
    ],
)
def test_bad_tasks_are_refused_with_a_reason(change, words):
    reason = gather.validate_task(_task(**change), IDS, BOUNDS)
    assert words in reason
    with pytest.raises(TaskRefused):
        gather.check_task(_task(**change), IDS, BOUNDS)


def test_waypoint_in_a_grown_obstacle_is_refused_exactly_at_the_margin():
    wall = (np.array([5.0, 4.0]), 0.0, np.array([2.0, 0.0]))  # y = 4, x in [3, 7]
    post = (np.array([10.0, 2.0]), 0.5, np.zeros(2))
    obstacles, sigmas = [wall, post], np.array([0.1, 0.05])
    robot_r, pose_sigma, k = 0.2, 0.03, 2.0
    rng = np.random.default_rng(3)
    shapes = [LineString([(3.0, 4.0), (7.0, 4.0)]), Point(10.0, 2.0)]
    radii = [0.0, 0.5]
    for p in rng.uniform([2.0, 1.0], [12.0, 6.0], size=(300, 2)):
        gaps = [
            s.distance(Point(*p)) - r - k * sg - robot_r - k * pose_sigma
            for s, r, sg in zip(shapes, radii, sigmas)
        ]
        reason = gather.validate_task(
            _task(waypoint=tuple(p)), IDS, BOUNDS, obstacles, sigmas, robot_r, pose_sigma, k
        )
        if min(gaps) <= 0.0:
            assert f"inside known obstacle {int(np.argmin(gaps))}" in reason
        else:
            assert reason == ""


def test_frames_differ_by_the_origins_and_unknown_frames_wait():
    rng = np.random.default_rng(1)
    starts = {i: rng.uniform(0, 20, size=2) for i in IDS}
    w_world = rng.uniform(0, 20, size=2)
    task = _task(frame=1, waypoint=tuple(w_world - starts[1]))
    for b in IDS:
        o_b_in_1 = starts[b] - starts[1]  # b's origin in robot 1's frame
        assert np.allclose(gather.move_to_frame(task.waypoint, o_b_in_1), w_world - starts[b])
    # Robot 3 knows no origin yet: it waits; then with robot 1's origin in its frame it places.
    assert gather.place_task(task, 3, {}) is None
    assert gather.place_task(task, 3, {2: starts[2] - starts[3]}) is None
    placed = gather.place_task(task, 3, {1: starts[1] - starts[3]})
    assert np.allclose(placed, w_world - starts[3])
    assert np.allclose(gather.place_task(task, 1, {}), task.waypoint)
    state = gather.learn(gather.empty_state(), task, 3, 0)
    assert gather.decide("go_straight", 3, state, task.task_id, placed=False) == WAIT


def _random_state(rng):
    s = gather.empty_state()
    for _ in range(rng.integers(0, 8)):
        t = int(rng.integers(1, 3))
        r = int(rng.integers(1, 4))
        rnd = int(rng.integers(0, 5))
        kind = rng.integers(0, 5)
        if kind == 0:  # same ids may come with different contents: the merge must agree
            task = _task(task_id=t, robots_needed=int(rng.integers(1, 3)))
            s = gather.learn(s, task, r, rnd)
        elif kind == 1:
            s = gather.commit(s, t, r, rnd)
        elif kind == 2:
            role = (rnd, str(rng.choice([GO, RECRUIT, EXPLORE])), int(rng.integers(1, 4)))
            s = gather.merge_states(s, gather.GatherState(roles={(t, r): role}))
        elif kind == 3:
            s = gather.report_goodness(s, r, rnd, float(rng.integers(0, 3)))
        else:
            s = gather.arrive(s, t, r, rnd)
    return s


def test_merge_is_commutative_associative_and_idempotent():
    rng = np.random.default_rng(5)
    for _ in range(200):
        a, b, c = (_random_state(rng) for _ in range(3))
        m = gather.merge_states
        assert m(a, b) == m(b, a)
        assert m(m(a, b), c) == m(a, m(b, c))
        assert m(a, a) == a
        assert m(m(a, b), b) == m(a, b)
        # any order of meetings gives the same state
        first = m(m(a, b), c)
        for x, y, z in itertools.permutations((a, b, c)):
            assert m(m(x, y), z) == first


def test_relay_task_reaches_a_robot_two_meetings_away_in_its_own_frame():
    starts = {1: np.array([2.0, 2.0]), 2: np.array([12.0, 3.0]), 3: np.array([25.0, 9.0])}
    w_world = np.array([14.0, 8.0])
    task = _task(frame=1, waypoint=tuple(w_world - starts[1]), robots_needed=3)
    states = {i: gather.empty_state() for i in IDS}
    origins = {i: {} for i in IDS}  # robot -> {other: other's origin in robot's frame}
    states[1] = gather.learn(states[1], task, 1, 0)

    def meet(a, b, rnd):
        merged = gather.merge_states(states[a], states[b])
        for x, y in ((a, b), (b, a)):
            origins[x][y] = starts[y] - starts[x]  # by sight
            for k, o in origins[y].items():  # relayed: O_k^x = O_k^y + O_y^x
                if k != x:
                    origins[x].setdefault(k, o + origins[x][y])
        for x in (a, b):
            if task.task_id in merged.tasks:
                merged = gather.learn(merged, task, x, rnd)
        states[a] = states[b] = merged

    meet(2, 3, 1)  # before robot 2 knows: nothing to pass on
    assert task.task_id not in states[3].tasks
    meet(1, 2, 2)
    meet(2, 3, 3)
    assert states[3].learned[(task.task_id, 3)] == 3
    assert states[3].learned[(task.task_id, 2)] == 2
    placed = gather.place_task(states[3].tasks[task.task_id], 3, origins[3])
    assert np.allclose(placed, w_world - starts[3])


def test_goodness_and_rank():
    P = np.array([[0.04, 0.01, 0.0], [0.01, 0.09, 0.0], [0.0, 0.0, 5.0]])
    assert gather.goodness(P) == pytest.approx(0.13)  # heading variance does not count
    with pytest.raises(ValueError):
        gather.goodness(np.full((2, 2), np.nan))
    ranked = sorted([(3, 0.1), (1, 0.2), (2, 0.1)], key=lambda rv: gather.rank_key(*rv))
    assert [r for r, _ in ranked] == [2, 3, 1]


@pytest.mark.parametrize("needed", [1, 2, 3, 4])
@pytest.mark.parametrize("already", [0, 1, 2])
def test_manager_assignment_by_enumeration(needed, already):
    task = _task(robots_needed=needed)
    state = gather.learn(gather.empty_state(), task, 1, 0)
    for r in range(10, 10 + already):  # robots elsewhere already committed
        state = gather.commit(state, task.task_id, r, 0)
    dist = {1: 8.0, 2: 3.0}
    out = gather.assign_roles(state, task.task_id, 1, 2, dist, 4)
    roles = {r: out.roles[(task.task_id, r)][1] for r in (1, 2)}
    assert all(out.roles[(task.task_id, r)][2] == 1 for r in (1, 2))  # the manager assigned
    missing = needed - already
    gos = [r for r in (1, 2) if roles[r] == GO]
    if missing <= 0:
        assert set(roles.values()) == {EXPLORE}
    elif missing == 1:
        assert gos == [2]  # the nearer one goes, the other keeps the message moving
    elif missing == 2:
        assert sorted(gos) == [1, 2]
    else:
        assert gos == [2] and roles[1] == RECRUIT
    assert gather.committed_count(out, task.task_id) == already + len(gos)
    assert gather.committed_count(out, task.task_id) <= max(needed, already)


def test_strategies_decide_as_documented():
    task = _task(robots_needed=2)
    s = gather.learn(gather.empty_state(), task, 1, 0)
    tid = task.task_id
    # go_straight: the first to learn commits and goes at once.
    action, s_go = gather.step_commitment("go_straight", 1, s, tid, True, 0)
    assert action == GO and (tid, 1) in s_go.committed
    # recruit_first: commits, but recruits while the count is short.
    action, s_rf = gather.step_commitment("recruit_first", 1, s, tid, True, 0)
    assert action == RECRUIT and (tid, 1) in s_rf.committed
    s_rf2 = gather.learn(s_rf, task, 2, 1)
    action, s_rf2 = gather.step_commitment("recruit_first", 2, s_rf2, tid, True, 1)
    assert action == GO and gather.knows_enough(s_rf2, tid)
    assert gather.decide("recruit_first", 1, s_rf2, tid, True) == GO
    # once enough are committed, a newcomer passes the message on instead
    s3 = gather.learn(s_rf2, task, 3, 2)
    for strategy in gather.STRATEGIES:
        assert gather.decide(strategy, 3, s3, tid, True) == EXPLORE
    # managed: unassigned and not completing -> recruit (no commitment); completing -> go
    action, s_m = gather.step_commitment("managed", 1, s, tid, True, 0)
    assert action == RECRUIT and (tid, 1) not in s_m.committed
    one = gather.learn(gather.empty_state(), _task(robots_needed=1), 1, 0)
    assert gather.step_commitment("managed", 1, one, tid, True, 0)[0] == GO
    assert gather.decide("managed", 2, s, tid, True) == EXPLORE  # does not know the task
    with pytest.raises(ValueError):
        gather.decide("vote", 1, s, tid, True)


@pytest.mark.parametrize("strategy", gather.STRATEGIES)
def test_sim_gathering_completes_without_collisions_over_20_seeds(strategy):
    world = load_world(TOP / "config/worlds/tiny.yaml")
    config = GatherConfig(strategy=strategy, robots_needed=2, radius=2.0, max_rounds=300)
    for seed in range(20):
        out = run_gather(world, config, seed)
        assert out["collisions"] == 0
        assert out["done"] is not None and out["known"] is not None
        assert len(out["committed"]) >= 2
        assert out["learned"][str(world.robots[0].id)] == 0  # the poster, at the post
        # the other robot can only learn at a meeting, which costs two messages
        assert out["messages"] >= 2


def test_sim_done_round_is_the_first_with_enough_robots_truly_near():
    world = load_world(TOP / "config/worlds/courtyard.yaml")
    config = GatherConfig(strategy="go_straight", robots_needed=2, radius=2.0)
    short = GatherConfig(strategy="go_straight", robots_needed=2, radius=2.0, max_rounds=1)
    out = run_gather(world, config, 4)
    assert out["done"] is not None and out["done"] > 0
    # the same run stopped earlier is the same run so far: not done after one round
    assert run_gather(world, short, 4)["done"] is None
    cut = GatherConfig(**{**config.__dict__, "max_rounds": out["done"]})
    assert run_gather(world, cut, 4)["done"] is None
    cut = GatherConfig(**{**config.__dict__, "max_rounds": out["done"] + 1})
    assert run_gather(world, cut, 4)["done"] == out["done"]
