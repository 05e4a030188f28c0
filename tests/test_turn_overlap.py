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

from conftest import WORLDS, close_start_world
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
    seen = []  # every robot's detections, as handed to its turn
    assert loop.coverage is not None
    add_view = loop.coverage.add_view

    def counted(rid, polygon):
        views.append((loop.rounds_played, int(rid)))
        add_view(rid, polygon)

    loop.coverage.add_view = counted  # type: ignore[method-assign]

    def turn(rid, round_, detections, neighbours, bumped, meanwhile=None):
        seen.append((round_, rid, list(detections)))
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
    return loop, cores, views, seen


@pytest.mark.parametrize(
    "name, when",
    [("courtyard.yaml", w) for w in ("before", "after", "twice", "never")]
    # hidden ids and faults (misses, clutter, sizes: draws that depend on what is seen),
    # and a robot misidentified at one sighting (a count of turns)
    + [("courtyard_hidden.yaml", "after"), ("courtyard_misidentified.yaml", "before")]
    # robots that meet: the next robot's detections drawn again (with faults, and not)
    + [("courtyard_hidden.yaml:close", "after"), ("relay.yaml", "twice")],
)
def test_overlapped_true_coverage_is_the_plain_loops(name, when, tmp_path):
    if name.endswith(":close"):  # robot 2 starts 3 m from robot 1, in its sensor range
        world = load_world(close_start_world(name[: -len(":close")], tmp_path))
    else:
        world = load_world(WORLDS / name)
    plain, plain_cores, plain_views, plain_seen = play(world, None)
    loop, cores, views, seen = play(world, when)
    robots = [spec.id for spec in world.robots]
    # the next robot's detections drawn ahead: taken as drawn, or drawn again when the
    # robot before it moved within its range; either way the plain loop's, bit for bit
    assert seen == plain_seen
    assert loop.detection_truth == plain.detection_truth
    assert loop.sim.prepared_taken > 0
    assert (loop.sim.prepared_redrawn > 0) == (name.endswith(":close") or name == "relay.yaml")
    assert loop.sim.prepared_taken + loop.sim.prepared_redrawn == ROUNDS * (len(robots) - 1)
    assert plain.sim.prepared_taken == plain.sim.prepared_redrawn == 0
    assert views == plain_views  # one view per robot turn, in the same order
    assert len(views) == ROUNDS * len(robots)
    assert plain.coverage is not None and loop.coverage is not None
    assert loop.coverage.series == plain.coverage.series
    for rid in robots:
        assert np.array_equal(loop.coverage.seen[rid], plain.coverage.seen[rid])
        assert np.array_equal(loop.sim.pose(rid), plain.sim.pose(rid))
        assert np.array_equal(cores[rid].ekf.x, plain_cores[rid].ekf.x)
    assert plain.coverage.fraction(robots) > 0.05  # the robots saw something
