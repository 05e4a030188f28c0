"""Worlds without a compass (issue 11, slices 1-2): the loader's rules, the frames (a
robot's frame is its start pose), the refusal of what is not built (sharing), and a
CI-sized consistency run of the single-robot range-bearing filter."""

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from maslam_robot.core import RobotConfig
from maslam_robot.models import MotionNoise
from maslam_testbed.runner import core_result, build_summary, run_in_process
from maslam_testbed.world import WorldError, load_world, world_from_dict

WORLDS = Path(__file__).resolve().parents[1] / "config" / "worlds"

RB = {"range": 6.0, "model": "range_bearing", "sigma_range": 0.05, "sigma_bearing": 0.01}


def loop_world(angle: float, compass: bool, sensor=RB) -> dict:
    """loop.yaml with the whole layout turned by ``angle`` about (15, 15)."""
    w = yaml.safe_load((WORLDS / "loop.yaml").read_text())
    c, s = math.cos(angle), math.sin(angle)

    def rot(p):
        x, y = p[0] - 15.0, p[1] - 15.0
        return [15.0 + c * x - s * y, 15.0 + s * x + c * y]

    for lm in w["landmarks"]:
        if "circle" in lm:
            lm["circle"]["center"] = rot(lm["circle"]["center"])
        else:
            lm["segment"] = {k: rot(v) for k, v in lm["segment"].items()}
    robot = w["robots"][0]
    robot["start"] = rot(robot["start"])
    robot["heading"] = float(robot["heading"]) + angle
    w["bounds"] = [-5.0, -5.0, 35.0, 35.0]
    w["compass"] = compass
    w["noise"]["sensor"] = dict(sensor)
    return w


def world_error(data, field):
    with pytest.raises(WorldError) as info:
        world_from_dict(data, "w.yaml")
    assert info.value.field == field, str(info.value)
    assert str(info.value).startswith(f"w.yaml: {field}: ")
    return str(info.value)


def test_loader_refuses_what_cannot_be():
    w = loop_world(0.0, False, {"range": 6.0, "sigma": 0.05})
    assert "needs compass: true" in world_error(w, "noise.sensor.model")
    w = loop_world(0.0, False, {"range": 6.0, "sigma": 0.05, "model": "dxdy_world"})
    assert "needs compass: true" in world_error(w, "noise.sensor.model")
    w = loop_world(0.0, False)
    w["robots"][0]["sensor"] = {"model": "dxdy_world", "sigma": 0.05}
    world_error(w, "robots[0].sensor.model")
    w["robots"][0]["sensor"] = {"model": "dxdy_robot"}
    assert "missing" in world_error(w, "robots[0].sensor.sigma")
    w = loop_world(0.0, False, {**RB, "sigma": 0.05})
    assert "not a parameter" in world_error(w, "noise.sensor.sigma")
    w = loop_world(0.0, False, {"range": 6.0, "model": "range_bearing", "sigma_range": 0.05})
    world_error(w, "noise.sensor.sigma_bearing")
    w = loop_world(0.0, False, {**RB, "model": "sonar"})
    world_error(w, "noise.sensor.model")
    w = loop_world(0.0, "no")
    world_error(w, "compass")
    w = loop_world(0.3, False)
    del w["robots"][0]["commands"], w["robots"][0]["repeat"]
    assert world_from_dict(w).robots[0].commands is None  # an explorer at any heading


def test_loader_takes_the_modes_and_per_robot_overrides():
    w = loop_world(0.0, False)
    w["robots"][0]["sensor"] = {"sigma_bearing": 0.02}
    world = world_from_dict(w)
    assert not world.compass
    s = world.robots[0].sensor
    assert (s.model, s.sigma_range, s.sigma_bearing, s.range) == ("range_bearing", 0.05, 0.02, 6)
    w["robots"][0]["sensor"] = {"model": "dxdy_robot", "sigma": 0.04}
    s = world_from_dict(w).robots[0].sensor
    assert (s.model, s.sigma, s.sigma_bearing) == ("dxdy_robot", 0.04, 0.0)
    assert world_from_dict(loop_world(0.0, True, {"range": 6, "sigma": 0.05})).compass


def test_a_robot_config_without_a_compass_needs_a_robot_frame_sensor():
    with pytest.raises(ValueError, match="needs compass"):
        RobotConfig(1, 0.0, MotionNoise(0.05, 0.02), 0.05, compass=False, fusion="none")


@pytest.mark.parametrize("sensor", [RB, {"range": 6.0, "model": "dxdy_robot", "sigma": 0.05}])
def test_a_robot_frame_is_its_start_pose(sensor):
    """The loop turned by 0.6 rad without a compass gives, in the robot's own frame,
    the estimates of the unturned loop with a compass (start heading 0, so its frame is
    the same start pose): same noise draws (robot-frame sensing), same truth in the own
    frame, so the same state, errors and NEES, to rounding."""
    a = world_from_dict(loop_world(0.6, False, sensor))
    b = world_from_dict(loop_world(0.0, True, sensor))
    rounds = 80
    out = {}
    for name, world in (("turned", a), ("compass", b)):
        loop, cores = run_in_process(world, 3, rounds, {"fusion": "none"}, track_coverage=False)
        res = {rid: core_result(c) for rid, c in cores.items()}
        out[name] = (cores[1].ekf, build_summary(world, 3, rounds, "x", 0.0, loop, res))
    (ea, sa), (eb, sb) = out["turned"], out["compass"]
    assert ea.ids.tolist() == eb.ids.tolist() and ea.n > 30
    np.testing.assert_allclose(ea.x, eb.x, atol=1e-8)
    np.testing.assert_allclose(ea.P, eb.P, atol=1e-10)
    ra, rb = sa["robots"][0], sb["robots"][0]
    assert ra["landmark_rmse"] == pytest.approx(rb["landmark_rmse"], abs=1e-8)
    for key in ("pose", "landmarks"):
        assert ra["nees"][key] == pytest.approx(rb["nees"][key], rel=1e-6)
    assert ra["pose_error"]["heading"] == pytest.approx(rb["pose_error"]["heading"], abs=1e-9)
    assert ra["landmark_rmse"] < 0.2  # and the estimate is right, not just equal


def test_shipped_no_compass_world_loads():
    world = load_world(WORLDS / "loop_no_compass.yaml")
    assert not world.compass and world.robots[0].sensor.model == "range_bearing"
    assert world.robots[0].heading == pytest.approx(0.6)
    copy.deepcopy(world)


@pytest.mark.scenario
def test_single_robot_range_bearing_without_a_compass_is_consistent(tmp_path):
    """CI-sized Monte Carlo of loop_no_compass.yaml (10 runs x 150 rounds; the README's
    figures are 50 x 300): pose, landmark and NIS ANEES inside the two-sided 95 % bounds
    on >= 90 % of the steps, judged against the truth in the robot's start frame."""
    from maslam_testbed.montecarlo import run_montecarlo

    world = load_world(WORLDS / "loop_no_compass.yaml")
    result = run_montecarlo(
        world, 10, 150, 0, tmp_path, {"fusion": "none"}, progress=False, plot=False
    )
    for key in ("robot1/pose", "robot1/landmarks", "robot1/nis"):
        s = result["summary"][key]
        assert s["verdict"] == "consistent", (key, s)
    assert result["checks"]["not_psd"] == result["checks"]["nonfinite"] == 0


def test_first_estimates_is_a_world_option_that_reaches_every_filter():
    """``first_estimates: true`` in a world file is the robots' FEJ parameter: the run
    equals the one given it as an override (``montecarlo --first-estimates``), to the
    bit, and differs from the plain filter's; the loader refuses it where no filter has a
    first estimate (dxdy_world) and a non-boolean value."""
    w = loop_world(0.3, False)
    assert not world_from_dict(w).first_estimates  # the default: off
    w["first_estimates"] = "yes"
    world_error(w, "first_estimates")
    w = loop_world(0.0, True, {"range": 6, "sigma": 0.05})
    w["first_estimates"] = True
    assert "robot-frame sensor model" in world_error(w, "first_estimates")
    w["robots"][0]["sensor"] = {"model": "dxdy_robot", "sigma": 0.05}  # one is enough
    assert world_from_dict(w).first_estimates

    plain = world_from_dict(loop_world(0.3, False))
    keyed = world_from_dict({**loop_world(0.3, False), "first_estimates": True})

    def run(world, overrides=None):
        _, cores = run_in_process(world, 2, 40, overrides, track_coverage=False)
        return cores[1].ekf.x.copy(), cores[1].ekf.P.copy(), cores[1].ekf.first_estimates

    x_key, P_key, on_key = run(keyed)
    x_flag, P_flag, on_flag = run(plain, {"first_estimates": True})
    x_plain, _, on_plain = run(plain)
    assert on_key and on_flag and not on_plain
    assert np.array_equal(x_key, x_flag) and np.array_equal(P_key, P_flag)
    assert not np.array_equal(x_key, x_plain)


def test_move_prediction_is_a_world_option_that_reaches_every_filter():
    """``move_prediction: mode`` in a world file is the robots' parameter: the run equals
    the one given it as an override, to the bit, differs from the default's (moments),
    and the filter's move is the mode's (the full distance); a bad value is refused."""
    w = loop_world(0.3, False)
    assert world_from_dict(w).move_prediction == "moments"  # the default
    w["move_prediction"] = "median"
    assert "moments, mode" in world_error(w, "move_prediction")
    plain = world_from_dict(loop_world(0.3, False))
    keyed = world_from_dict({**loop_world(0.3, False), "move_prediction": "mode"})

    def run(world, overrides=None):
        _, cores = run_in_process(world, 2, 40, overrides, track_coverage=False)
        return cores[1].ekf.x.copy(), cores[1].ekf.P.copy(), cores[1].ekf.move_prediction

    x_key, P_key, on_key = run(keyed)
    x_flag, P_flag, on_flag = run(plain, {"move_prediction": "mode"})
    x_plain, _, on_plain = run(plain)
    assert on_key == on_flag == "mode" and on_plain == "moments"
    assert np.array_equal(x_key, x_flag) and np.array_equal(P_key, P_flag)
    assert not np.array_equal(x_key, x_plain)


def test_meet_for_frames_is_a_no_compass_option():
    w = loop_world(0.0, False)
    assert not world_from_dict(w).meet_for_frames  # the default: off
    w["meet_for_frames"] = True
    assert world_from_dict(w).meet_for_frames
    w["meet_for_frames"] = "yes"
    world_error(w, "meet_for_frames")
    w = loop_world(0.0, True, {"range": 6, "sigma": 0.05})
    w["meet_for_frames"] = True
    assert "needs compass: false" in world_error(w, "meet_for_frames")
    with pytest.raises(ValueError, match="without a compass"):
        RobotConfig(1, 0.0, MotionNoise(0.05, 0.02), 0.05, meet_for_frames=True)
