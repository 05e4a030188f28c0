"""Closed-loop routes (maslam_robot.route, issue 10): the follower's rule, the world keys,
the parameters, and what a route is for: the true path stays near the way-points where an
open-loop script of the same moves drifts away."""

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from maslam_robot.models import MOVE, NONE, TURN, wrap_angle
from maslam_robot.params import config_from_params, route_from_params, route_to_params
from maslam_robot.route import RouteOptions, route_command
from maslam_testbed.cli import run_in_process_cmd
from maslam_testbed.runner import robot_parameters, run_in_process
from maslam_testbed.world import world_from_dict

from test_world import assert_world_error, base

WORLDS = Path(__file__).resolve().parents[1] / "config" / "worlds"
SQUARE = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)]


# --------------------------------------------------------------------------- the rule


def test_moves_towards_the_way_point_in_steps_of_at_most_step():
    kind, amount, index = route_command((0.0, 0.0, 0.0), SQUARE[1:], 0, False)
    assert (kind, index) == (MOVE, 0) and amount == pytest.approx(5.0)
    kind, amount, _ = route_command((7.0, 0.0, 0.0), SQUARE[1:], 0, False)
    assert kind == MOVE and amount == pytest.approx(3.0)  # the rest, not a full step


def test_turns_by_the_wrapped_bearing_difference():
    # heading pi - 0.1, way-point straight ahead at bearing -pi + 0.1: 0.2 across the wrap
    kind, amount, _ = route_command((0.0, 0.0, math.pi - 0.1), [(-10.0, -1.0034)], 0, False)
    assert kind == TURN and amount == pytest.approx(0.2, abs=1e-3)
    # behind: a turn of about pi
    kind, amount, _ = route_command((0.0, 0.0, 0.0), [(-10.0, 0.01)], 0, False)
    assert kind == TURN and abs(amount) == pytest.approx(math.pi, abs=2e-3)
    # within the tolerance the robot drives on
    tol = RouteOptions().turn_tolerance
    kind, _, _ = route_command((0.0, 0.0, 0.9 * tol), [(10.0, 0.0)], 0, False)
    assert kind == MOVE


def test_reached_way_points_advance_and_repeat_wraps():
    opts = RouteOptions(reach=1.0)
    # within reach of way-point 1: head for 2
    kind, amount, index = route_command((10.5, 0.0, math.pi / 2), SQUARE, 1, True, opts)
    assert index == 2 and kind == MOVE and amount == pytest.approx(5.0)
    # at the last one: without repeat the route is done, with it way-point 0 is next
    assert route_command((10.0, 10.0, 0.0), SQUARE, 2, False, opts)[::2] == (NONE, 3)
    kind, amount, index = route_command((10.0, 10.0, 0.0), SQUARE, 2, True, opts)
    assert index == 0 and kind == TURN
    assert amount == pytest.approx(-3 * math.pi / 4)
    # every way-point within reach: nowhere to go, and no endless loop
    assert route_command((0.0, 0.0, 0.0), [(0.1, 0.0), (0.0, 0.2)], 0, True)[0] == NONE


def test_bad_options_are_refused():
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="route step"):
            RouteOptions(step=bad)


# --------------------------------------------------------------------------- world and params


def route_world():
    data = base()
    data["robots"][0]["route"] = [[15.0, 8.0], [18.0, 5.0]]
    data["robots"][0]["repeat"] = True
    return data


def test_route_loads_and_reaches_the_robot_in_its_own_frame(tmp_path):
    world = world_from_dict(route_world(), tmp_path / "w.yaml")
    spec = world.robot_by_id(2)
    assert spec.route == ((15.0, 8.0), (18.0, 5.0)) and spec.repeat and not spec.explores
    p = robot_parameters(world, spec)
    assert p["route"] == [0.0, 3.0, 3.0, 0.0]  # minus the start (15, 5)
    config = config_from_params(p)
    assert config.route == ((0.0, 3.0), (3.0, 0.0)) and config.commands is None
    assert not config.explores
    # a robot without a route keeps the default and explores as before
    assert "route" not in robot_parameters(world, world.robot_by_id(1))
    assert route_from_params(route_to_params(None)) is None


@pytest.mark.parametrize(
    "flat", [[1.0, 2.0, 3.0], [1.0, math.nan], [math.inf, 0.0]], ids=["odd", "nan", "inf"]
)
def test_bad_route_parameter_is_refused(flat):
    with pytest.raises(ValueError, match="route must be finite pairs"):
        route_from_params(flat)


def test_route_with_commands_is_refused(tmp_path):
    data = route_world()
    data["robots"][0]["commands"] = [["move", 1.0]]
    assert_world_error(tmp_path, data, "robots[0].route", "either commands or a route")


def test_way_point_on_a_landmark_or_outside_is_refused(tmp_path):
    data = route_world()
    data["robots"][0]["route"][1] = [5.0, 5.1]  # on the circle of landmark 1
    assert_world_error(tmp_path, data, "robots[0].route[1]", "overlaps landmark 1")
    data["robots"][0]["route"][1] = [25.0, 5.0]
    assert_world_error(tmp_path, data, "robots[0].route[1]", "not inside bounds")
    data["robots"][0]["route"] = []
    assert_world_error(tmp_path, data, "robots[0].route", "at least one way-point")


def test_route_step_needs_a_route_and_must_be_positive(tmp_path):
    data = base()
    data["robots"][0]["route_step"] = 2.0
    assert_world_error(tmp_path, data, "robots[0].route_step", "needs a route")
    data = route_world()
    data["robots"][0]["route_step"] = 0.0
    assert_world_error(tmp_path, data, "robots[0].route_step", "must be > 0")


# --------------------------------------------------------------------------- what it is for


def turnaround_errors(world, seed, rounds, targets):
    """Distances of the true position from the nearest target at every stop where the robot
    turned (its turnarounds), robot 1."""
    out = []

    def on_round(r, loop, cores):
        pose = loop.sim.pose(1)
        if abs(wrap_angle(pose[2] - on_round.heading)) > 2.0:  # a turnaround, not a fix
            out.append(min(float(np.hypot(*(pose[:2] - t))) for t in targets))
        on_round.heading = pose[2]

    on_round.heading = float(world.robot_by_id(1).heading)
    run_in_process(world, seed, rounds, on_round=on_round, track_coverage=False)
    return out


def single_robot_world(tmp_path, name, **robot):
    """shuttle_pair_route with robot 1 alone, heading east, driving ``robot``'s keys."""
    data = yaml.safe_load((WORLDS / "shuttle_pair_route.yaml").read_text())
    data["robots"] = [{"id": 1, "start": [7.0, 15.0], "heading": 0.0, "repeat": True, **robot}]
    return world_from_dict(data, tmp_path / name)


def test_route_keeps_the_turnarounds_where_an_open_loop_script_drifts_away(tmp_path):
    """Robot 1 of shuttle_pair_route alone, on its route and on the same legs as an
    open-loop script: after 200 rounds the closed loop's true turnarounds are still within
    a few position sigmas (about 0.5 m after 10 m unseen) of the way-points; the script's
    drift like a random walk (about 0.35 m per 12 m leg, so about 2 m after 25 legs)."""
    targets = [np.array([19.0, 15.0]), np.array([7.0, 15.0])]
    closed_world = single_robot_world(tmp_path, "closed.yaml", route=[[19.0, 15.0], [7.0, 15.0]])
    leg = [["move", 5.0], ["move", 5.0], ["move", 2.0]]
    script = leg + [["turn", math.pi]] + leg + [["turn", -math.pi]]
    open_world = single_robot_world(tmp_path, "open.yaml", commands=script)
    closed, opened = [], []
    for seed in range(4):
        closed += turnaround_errors(closed_world, seed, 200, targets)[-10:]
        opened += turnaround_errors(open_world, seed, 200, targets)[-10:]
    assert len(closed) == len(opened) == 40
    # A way-point within reach (1.5 m by the estimate) is reached, so a turnaround may come
    # that far short of it. Measured: means 0.08-0.56 m, max 1.49 m; open loop 2.4-4.7 m.
    assert max(closed) < RouteOptions().reach + 0.5, closed
    assert np.mean(opened) > 5.0 * np.mean(closed), (np.mean(opened), np.mean(closed))


# --------------------------------------------------------------------------- safe_scripts


def test_safe_scripts_cut_the_moves_that_would_hit_and_count_them(tmp_path):
    """corridor.yaml's open-loop laps run into walls and posts; with ``safe_scripts: true``
    every scripted move first passes exploration's safety check (maslam_robot.safety, the
    same margins): a move it refuses is cut to the longest safe one and counted, and no
    contact happens. Off (the world as shipped) nothing is counted and the laps do hit."""
    data = yaml.safe_load((WORLDS / "corridor.yaml").read_text())
    hits, refused = {}, {}
    for safe in (False, True):
        data["safe_scripts"] = safe
        world = world_from_dict(data, tmp_path / f"corridor_{safe}.yaml")
        hits[safe] = refused[safe] = 0
        for seed in (0, 1, 2):
            out = run_in_process_cmd(
                world, seed, 300, tmp_path / f"{safe}{seed}", {}, progress=False
            )
            (robot,) = out["robots"]
            hits[safe] += robot["collisions"]
            refused[safe] += robot.get("moves_refused", 0)
            assert ("moves_refused" in robot) == safe
            assert math.isfinite(robot["nees"]["pose"])
    assert hits[False] > 0 and refused[False] == 0, (hits, refused)
    assert hits[True] == 0 and refused[True] > 0, (hits, refused)
