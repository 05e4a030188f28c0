"""``start_misses``: the tentative landmarks a robot starts in its first turn live through
that many turns without a detection (hidden ids; ``maslam_robot.association``, "Track
management"). The rule against a hand count of turns, the world key's way to every
filter, and the run it was made for: ``courtyard_hidden_no_compass`` seed 74, whose
robot 2 lost its start landmarks to single misses and stayed over-confident."""

import copy

import pytest
import yaml

from conftest import WORLDS
from maslam_robot.association import MATCHED, NEW, Associator, Decision
from maslam_testbed.montecarlo import run_montecarlo
from maslam_testbed.runner import make_cores
from maslam_testbed.world import WorldError, world_from_dict

SHAPE = (0.3, 0.0, 0.0)


def _book(a, round_, new=(), hit=()):
    decisions = [Decision(NEW, e) for e in new] + [Decision(MATCHED, e) for e in hit]
    a.record(decisions, [SHAPE] * len(decisions), round_)
    due = a.due_to_expire(round_)
    a.expire(due, round_)
    return set(due)


@pytest.mark.parametrize("start_misses", [0, 1, 2])
def test_first_turn_landmarks_live_through_start_misses_turns(start_misses):
    a = Associator(1, start_misses=start_misses)
    assert _book(a, 5, new=[1, 2]) == set()  # the robot's first turn is round 5
    assert a.first_round == 5
    assert _book(a, 6, new=[3], hit=[2]) == ({1} if start_misses == 0 else set())
    # 3, started after the first turn, expires at its first miss whatever start_misses
    gone = _book(a, 7)
    assert 3 in gone
    # 1 (last seen in round 5) and 2 (round 6): each may miss start_misses turns
    lived = {e: r for e, r in ((1, 5), (2, 6)) if e in a.tracks}
    for e, last in lived.items():
        assert 7 - last <= start_misses
    gone |= _book(a, 8)
    gone |= _book(a, 9)
    assert {1, 2} <= gone | ({1} if start_misses == 0 else set())
    expired_at = {e: r for e, r in a.expired}
    if start_misses:
        assert expired_at[1] == 5 + start_misses + 1 and expired_at[2] == 6 + start_misses + 1
    assert expired_at[3] == 7


def test_a_confirmed_first_turn_landmark_never_expires():
    a = Associator(1, start_misses=1)
    _book(a, 0, new=[1])
    _book(a, 1, hit=[1])
    _book(a, 2)  # one miss: it lives
    _book(a, 3, hit=[1])  # the third hit confirms it
    assert a.tracks[1].confirmed
    for r in range(4, 10):
        assert _book(a, r) == set()
    assert 1 in a.tracks


def test_the_world_key_reaches_every_filter_and_bad_values_are_refused():
    data = yaml.safe_load((WORLDS / "courtyard_hidden_no_compass.yaml").read_text())
    assert data["start_misses"] == 2  # shipped (the README's measurements)
    world = world_from_dict(copy.deepcopy(data))
    assert world.start_misses == 2
    for core in make_cores(world).values():
        assert core.config.start_misses == 2 and core.associator.start_misses == 2
    plain = {k: v for k, v in copy.deepcopy(data).items() if k != "start_misses"}
    assert world_from_dict(plain).start_misses == 0  # the default
    for value, why in ((0, "positive integer"), (-1, "positive integer"), ("two", "integer")):
        with pytest.raises(WorldError) as err:
            world_from_dict({**copy.deepcopy(data), "start_misses": value}, "test.yaml")
        assert err.value.field == "start_misses" and why in str(err.value)
    known = yaml.safe_load((WORLDS / "courtyard_no_compass.yaml").read_text())
    with pytest.raises(WorldError) as err:
        world_from_dict({**known, "start_misses": 2}, "test.yaml")
    assert err.value.field == "start_misses" and "hidden" in str(err.value)


@pytest.mark.scenario
def test_seed_74_keeps_its_start_and_its_consistency(tmp_path):
    """Robot 2 of seed 74 against the truth (one run: the 99.9 % bound of its landmarks'
    NEES per dof is about 2 at their 24 dof): with the shipped world's start_misses its
    landmarks' mean NEES per dof over the 100 rounds is about 1.1; with 0 (each start
    landmark expires at its first miss) about 5.7."""
    world = world_from_dict(
        yaml.safe_load((WORLDS / "courtyard_hidden_no_compass.yaml").read_text())
    )
    shipped = run_montecarlo(world, 1, 100, 74, tmp_path / "a", progress=False, plot=False)
    before = run_montecarlo(
        world, 1, 100, 74, tmp_path / "b", {"start_misses": 0}, progress=False, plot=False
    )
    assert shipped["summary"]["robot2/landmarks"]["mean_anees"] < 1.6
    assert shipped["summary"]["robot2/pose"]["mean_anees"] < 1.6
    assert before["summary"]["robot2/landmarks"]["mean_anees"] > 3.0
