"""The ``peers`` a run on one host gives each robot: the robots within radio range of its
start (``launcher.start_peers``), so that its clients of their ``get_map`` are made and
proven by the start-up handshake before round 0 (README "First contacts over DDS").

References: the neighbour lists the simulator hands out in round 0, and a brute-force
distance test over the world file's starts.
"""

import math

import pytest
import yaml

from conftest import WORLDS
from maslam_robot.ros.node import parse_peers
from maslam_testbed.ros.launcher import start_peers, write_params
from maslam_testbed.sim import Simulator
from maslam_testbed.world import in_radio_range, load_world

SHIPPED = sorted(p.stem for p in WORLDS.glob("*.yaml"))


def brute_force_neighbours(world, rid):
    me = world.robot_by_id(rid).start
    return [
        spec.id
        for spec in world.robots
        if spec.id != rid
        and math.hypot(spec.start[0] - me[0], spec.start[1] - me[1]) <= world.radio_range
    ]


@pytest.mark.parametrize("name", SHIPPED)
def test_start_neighbours_are_round_zeros_neighbour_lists(name):
    world = load_world(WORLDS / f"{name}.yaml")
    sim = Simulator(world, 0)
    for spec in world.robots:
        expected = brute_force_neighbours(world, spec.id)
        assert world.start_neighbours(spec.id) == expected
        assert sim.neighbours(spec.id) == expected  # what the testbed hands out in round 0


def test_the_range_rule_at_its_bound():
    positions = {1: (0.0, 0.0), 2: (3.0, 4.0), 3: (3.0, 4.0 + 1e-9), 4: (-1.0, 0.0, 2.0)}
    assert in_radio_range(positions, 1, 5.0) == [2, 4]  # exactly at the range: in
    assert in_radio_range(positions, 4, 1.0) == [1]  # headings are no part of it
    assert in_radio_range(positions, 2, 0.0) == []  # 1e-9 m apart: out of a zero range
    assert in_radio_range(positions, 2, 1e-8) == [3]
    assert in_radio_range({1: (0.0, 0.0)}, 1, 100.0) == []


def test_scale20_start_peers_are_symmetric_and_not_everyone():
    world = load_world(WORLDS / "scale20.yaml")
    counts = [len(world.start_neighbours(s.id)) for s in world.robots]
    assert min(counts) >= 1 and max(counts) <= 19  # neighbours along the edge, not all
    assert sum(counts) % 2 == 0  # the relation is symmetric
    for spec in world.robots:
        for other in world.start_neighbours(spec.id):
            assert spec.id in world.start_neighbours(other)


def test_parameter_files_carry_start_peers_and_an_override_wins(tmp_path):
    world = load_world(WORLDS / "scale20.yaml")
    pdir = write_params(tmp_path / "a", world, {}, 0, 5)
    robots = yaml.safe_load((pdir / "robots.yaml").read_text())
    for spec in world.robots:
        peers = robots[f"/robot{spec.id}/slam_robot"]["ros__parameters"]["peers"]
        assert isinstance(peers, str)
        assert parse_peers(peers, spec.id) == brute_force_neighbours(world, spec.id)
        assert peers == start_peers(world, spec.id)
    pdir = write_params(tmp_path / "b", world, {}, 0, 5, per_robot={3: {"peers": "1"}})
    robots = yaml.safe_load((pdir / "robots.yaml").read_text())
    assert robots["/robot3/slam_robot"]["ros__parameters"]["peers"] == "1"
    pdir = write_params(tmp_path / "c", world, {"peers": ""}, 0, 5)
    robots = yaml.safe_load((pdir / "robots.yaml").read_text())
    assert all(r["ros__parameters"]["peers"] == "" for r in robots.values())
