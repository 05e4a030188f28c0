"""The DDS testbed computes a turn's true coverage while the robot takes that turn
(``TurnLoop.play_round(..., overlap=True)``): the same run as computing it first.

The loop's ``meanwhile`` is called here at the latest point a turn function can call it,
after the robot has decided (the robot's whole turn in between), at the earliest (before
it), twice, or never (a robot whose service was not ready: the loop calls it itself).
Each gives the same coverage series, the same seen points, the same robots' maps and the
same paths as the plain loop; and the view is added exactly once per turn. Over DDS the
testbed node uses this mode, and ``tests/test_run_dds.py`` compares its summaries with
in-process runs.
"""

import numpy as np
import pytest

from conftest import WORLDS
from maslam_testbed.runner import InProcessPeers, TurnLoop, make_cores
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario

ROUNDS = 12


def play(world, when):
    """``ROUNDS`` rounds in-process; ``when`` says where the turn function calls
    ``meanwhile``: None (the plain loop), "before", "after", "twice" or "never"."""
    cores = make_cores(world)
    peers = InProcessPeers(cores)
    loop = TurnLoop(world, 0)
    views = []
    assert loop.coverage is not None
    add_view = loop.coverage.add_view

    def counted(rid, polygon):
        views.append((loop.rounds_played, int(rid)))
        add_view(rid, polygon)

    loop.coverage.add_view = counted  # type: ignore[method-assign]

    def turn(rid, round_, detections, neighbours, bumped, meanwhile=None):
        if when in ("before", "twice"):
            meanwhile()
        command = cores[rid].take_turn(
            round_, detections, neighbours, peers, previous_bumped=bumped
        )
        if when in ("after", "twice"):
            meanwhile()
        return command

    for r in range(ROUNDS):
        if when is None:
            loop.play_round(r, lambda *a: turn(*a))
        else:
            loop.play_round(r, turn, overlap=True)
    return loop, cores, views


@pytest.mark.parametrize("when", ["before", "after", "twice", "never"])
def test_overlapped_true_coverage_is_the_plain_loops(when):
    world = load_world(WORLDS / "courtyard.yaml")
    plain, plain_cores, plain_views = play(world, None)
    loop, cores, views = play(world, when)
    robots = [spec.id for spec in world.robots]
    assert views == plain_views  # one view per robot turn, in the same order
    assert len(views) == ROUNDS * len(robots)
    assert plain.coverage is not None and loop.coverage is not None
    assert loop.coverage.series == plain.coverage.series
    for rid in robots:
        assert np.array_equal(loop.coverage.seen[rid], plain.coverage.seen[rid])
        assert np.array_equal(loop.sim.pose(rid), plain.sim.pose(rid))
        assert np.array_equal(cores[rid].ekf.x, plain_cores[rid].ekf.x)
    assert plain.coverage.fraction(robots) > 0.05  # the robots saw something
