"""World files: loading, the dataclasses, and one test per class of malformed file."""

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from maslam_robot.models import MOVE, TURN, MotionNoise, SensorNoise
from maslam_testbed.world import Landmark, World, WorldError, load_world, world_from_dict

WORLDS = Path(__file__).resolve().parents[1] / "config" / "worlds"
SHIPPED = ["tiny", "loop", "courtyard", "courtyard_scripted", "relay", "unique_landmark"]

BASE = {
    "name": "test",
    "bounds": [0.0, 0.0, 20.0, 10.0],
    "noise": {"sensor": {"range": 6.0, "sigma": 0.05}, "motion": {"forward": 0.05, "turn": 0.02}},
    "radio": {"range": 15.0},
    "robot_radius": 0.2,
    "landmarks": [
        {"id": 1, "circle": {"center": [5.0, 5.0], "radius": 0.5}},
        {"id": 2, "segment": {"start": [10.0, 2.0], "end": [10.0, 8.0]}, "unique": True},
    ],
    "robots": [
        {"id": 2, "start": [15.0, 5.0], "heading": math.pi},
        {
            "id": 1,
            "start": [2.0, 2.0],
            "heading": 0.0,
            "sensor": {"range": 8.0, "sigma": 0.03},
            "commands": [["move", 1.0], ["turn", 1.5708], ["move", 2.0]],
            "repeat": True,
        },
    ],
}


def base():
    return copy.deepcopy(BASE)


def write(tmp_path, data, name="world.yaml"):
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding="utf-8")
    return path


def assert_world_error(tmp_path, data, field, pattern):
    path = write(tmp_path, data)
    with pytest.raises(WorldError, match=pattern) as info:
        load_world(path)
    err = info.value
    assert str(err).startswith(f"{path}: {field}: "), str(err)
    assert err.file == str(path) and err.field == field
    return err


# --------------------------------------------------------------------------- good files


def test_base_world_loads_with_everything_typed(tmp_path):
    world = load_world(write(tmp_path, base()))
    assert isinstance(world, World)
    assert world.name == "test" and world.path.endswith("world.yaml")
    assert world.bounds == (0.0, 0.0, 20.0, 10.0)
    assert world.sensor == SensorNoise(range=6.0, sigma=0.05)
    assert world.motion == MotionNoise(forward=0.05, turn=0.02)
    assert world.radio_range == 15.0 and world.robot_radius == 0.2
    assert [r.id for r in world.robots] == [1, 2]  # sorted by id
    r1, r2 = world.robots
    assert r1.sensor == SensorNoise(range=8.0, sigma=0.03)
    assert r2.sensor is world.sensor
    assert r1.commands == ((MOVE, 1.0), (TURN, 1.5708), (MOVE, 2.0)) and r1.repeat
    assert r2.commands is None and not r2.repeat
    np.testing.assert_array_equal(r1.start, [2.0, 2.0])
    assert r2.heading == pytest.approx(math.pi)
    np.testing.assert_array_equal(r1.start_pose, [2.0, 2.0, 0.0])
    assert world.robot_by_id(2) is r2 and world.landmark_by_id(2).unique
    with pytest.raises(KeyError, match="no robot with id 7"):
        world.robot_by_id(7)
    with pytest.raises(KeyError, match="no landmark with id 9"):
        world.landmark_by_id(9)


def test_landmark_point_half_extent_radius():
    circle = Landmark(id=1, shape="circle", center=(5.0, 5.0), radius=0.5)
    segment = Landmark(id=2, shape="segment", start=(10.0, 2.0), end=(12.0, 8.0))
    np.testing.assert_array_equal(circle.point, [5.0, 5.0])
    np.testing.assert_array_equal(circle.half_extent, [0.0, 0.0])
    assert circle.radius == 0.5 and not circle.unique
    np.testing.assert_array_equal(segment.point, [11.0, 5.0])
    np.testing.assert_array_equal(segment.half_extent, [1.0, 3.0])
    assert segment.radius == 0.0
    assert circle.distance_to([8.0, 9.0]) == pytest.approx(4.5)
    assert segment.distance_to([9.0, 2.0]) == pytest.approx(1.0)
    assert circle == Landmark(id=1, shape="circle", center=(5.0, 5.0), radius=0.5)
    with pytest.raises(ValueError, match="shape"):
        Landmark(id=3, shape="square", center=(0.0, 0.0), radius=1.0)


def test_free_area_is_bounds_minus_discs(tmp_path):
    world = load_world(write(tmp_path, base()))
    expected = 200.0 - math.pi * 0.5**2  # the segment has no area
    assert world.free_area() == pytest.approx(expected, rel=1e-4)


def test_partial_sensor_override_inherits_the_rest(tmp_path):
    data = base()
    data["robots"][1]["sensor"] = {"sigma": 0.1}
    world = load_world(write(tmp_path, data))
    assert world.robot_by_id(1).sensor == SensorNoise(range=6.0, sigma=0.1)


def test_world_from_dict_matches_load_world(tmp_path):
    a = load_world(write(tmp_path, base()))
    b = world_from_dict(base(), str(tmp_path / "world.yaml"))
    assert a.landmarks == b.landmarks and a.bounds == b.bounds and a.path == b.path


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_worlds_load_and_are_sane(name):
    world = load_world(WORLDS / f"{name}.yaml")
    assert world.name == name
    assert world.motion == MotionNoise(forward=0.05, turn=0.02)
    for robot in world.robots:
        assert world.radio_range > robot.sensor.range  # laser range < radio range (3.3.1)
    ids = [lm.id for lm in world.landmarks]
    assert ids == sorted(set(ids))
    assert (
        0.0
        < world.free_area()
        < (world.bounds[2] - world.bounds[0]) * (world.bounds[3] - world.bounds[1])
    )


def test_courtyard_pair_share_the_world():
    plain = load_world(WORLDS / "courtyard.yaml")
    scripted = load_world(WORLDS / "courtyard_scripted.yaml")
    assert plain.landmarks == scripted.landmarks
    assert len(plain.robots) == 3 and len(plain.landmarks) >= 28
    assert any(lm.unique for lm in plain.landmarks)
    assert {lm.shape for lm in plain.landmarks} == {"circle", "segment"}
    assert plain.bounds == (0.0, 0.0, 40.0, 30.0)
    for a, b in zip(plain.robots, scripted.robots):
        assert a.commands is None and b.commands and b.repeat
        np.testing.assert_array_equal(a.start_pose, b.start_pose)


# --------------------------------------------------------------------------- failure classes


def test_not_yaml(tmp_path):
    assert_world_error(tmp_path, "name: [unclosed\n  bounds: {", "(root)", "not valid YAML")


def test_not_a_mapping(tmp_path):
    assert_world_error(tmp_path, "- just\n- a list\n", "(root)", "must be a mapping, got list")


def test_missing_file(tmp_path):
    with pytest.raises(WorldError, match=r"\(root\): cannot read file"):
        load_world(tmp_path / "nope.yaml")


def test_missing_field(tmp_path):
    data = base()
    del data["robots"][0]["heading"]
    assert_world_error(tmp_path, data, "robots[0].heading", "^.*: missing$")


def test_missing_top_level_field(tmp_path):
    data = base()
    del data["radio"]
    assert_world_error(tmp_path, data, "radio", "missing")


def test_mistyped_field(tmp_path):
    data = base()
    data["landmarks"][0]["circle"]["radius"] = "big"
    assert_world_error(
        tmp_path, data, "landmarks[0].circle.radius", "must be a number, got str 'big'"
    )


def test_mistyped_bool_is_not_a_number(tmp_path):
    data = base()
    data["robot_radius"] = True
    assert_world_error(tmp_path, data, "robot_radius", "must be a number, got bool")


def test_mistyped_id(tmp_path):
    data = base()
    data["landmarks"][1]["id"] = 2.5
    assert_world_error(tmp_path, data, "landmarks[1].id", "must be an integer, got float")


def test_unknown_key(tmp_path):
    data = base()
    data["robots"][1]["colour"] = "red"
    assert_world_error(tmp_path, data, "robots[1].colour", "unknown key")


def test_unknown_top_level_key(tmp_path):
    data = base()
    data["gravity"] = 9.81
    assert_world_error(tmp_path, data, "gravity", "unknown key")


def test_duplicate_landmark_id(tmp_path):
    data = base()
    data["landmarks"][1]["id"] = 1
    assert_world_error(
        tmp_path, data, "landmarks[1].id", r"duplicate id 1 \(also landmarks\[0\]\)"
    )


def test_duplicate_robot_id(tmp_path):
    data = base()
    data["robots"][1]["id"] = 2
    assert_world_error(tmp_path, data, "robots[1].id", "duplicate id 2")


def test_robot_and_landmark_ids_are_separate_namespaces(tmp_path):
    world = load_world(write(tmp_path, base()))  # robot 1 and landmark 1 coexist
    assert world.robot_by_id(1) and world.landmark_by_id(1)


def test_robot_inside_circle(tmp_path):
    data = base()
    data["robots"][0]["start"] = [5.6, 5.0]  # 0.6 from the centre < 0.5 + 0.2
    assert_world_error(tmp_path, data, "robots[0].start", "overlaps landmark 1 \\(circle\\)")


def test_robot_touching_segment(tmp_path):
    data = base()
    data["robots"][0]["start"] = [10.1, 5.0]  # 0.1 from the wall < robot radius
    assert_world_error(tmp_path, data, "robots[0].start", "overlaps landmark 2 \\(segment\\)")


def test_robot_overlapping_robot(tmp_path):
    data = base()
    data["robots"][0]["start"] = [2.3, 2.0]
    assert_world_error(tmp_path, data, "robots[1].start", "overlaps robot 2")


def test_robot_out_of_bounds(tmp_path):
    data = base()
    data["robots"][0]["start"] = [19.9, 5.0]  # disc sticks out of xmax = 20
    assert_world_error(tmp_path, data, "robots[0].start", "is not inside bounds")


def test_landmark_out_of_bounds(tmp_path):
    data = base()
    data["landmarks"][1]["segment"]["end"] = [10.0, 12.0]
    assert_world_error(tmp_path, data, "landmarks[1].segment.end", "is not inside bounds")


def test_non_positive_range(tmp_path):
    data = base()
    data["noise"]["sensor"]["range"] = 0.0
    assert_world_error(tmp_path, data, "noise.sensor.range", "must be > 0, got 0.0")


def test_non_positive_sigma_exact_message(tmp_path):
    data = base()
    data["robots"][1]["sensor"]["sigma"] = -0.1
    path = write(tmp_path, data)
    with pytest.raises(WorldError) as info:
        load_world(path)
    assert str(info.value) == f"{path}: robots[1].sensor.sigma: must be > 0, got -0.1"


def test_non_positive_radio_range(tmp_path):
    data = base()
    data["radio"]["range"] = -1
    assert_world_error(tmp_path, data, "radio.range", "must be > 0")


def test_negative_motion_noise(tmp_path):
    data = base()
    data["noise"]["motion"]["turn"] = -0.01
    assert_world_error(tmp_path, data, "noise.motion.turn", "must be >= 0, got -0.01")


def test_zero_motion_noise_is_allowed(tmp_path):
    data = base()
    data["noise"]["motion"] = {"forward": 0.0, "turn": 0}
    assert load_world(write(tmp_path, data)).motion == MotionNoise(0.0, 0.0)


def test_bad_bounds(tmp_path):
    data = base()
    data["bounds"] = [5.0, 0.0, 5.0, 10.0]
    assert_world_error(tmp_path, data, "bounds", "xmin must be < xmax")


def test_empty_robots(tmp_path):
    data = base()
    data["robots"] = []
    assert_world_error(tmp_path, data, "robots", "at least one robot")


def test_bad_command_name(tmp_path):
    data = base()
    data["robots"][1]["commands"][1] = ["jump", 1.0]
    assert_world_error(
        tmp_path, data, "robots[1].commands[1][0]", "must be 'move' or 'turn', got 'jump'"
    )


def test_non_finite_amount(tmp_path):
    data = base()
    data["robots"][1]["commands"][0] = ["turn", float("inf")]
    assert_world_error(tmp_path, data, "robots[1].commands[0][1]", "must be finite, got inf")


def test_negative_move_amount(tmp_path):
    data = base()
    data["robots"][1]["commands"][2] = ["move", -2.0]
    assert_world_error(
        tmp_path, data, "robots[1].commands[2][1]", "move amount must be >= 0, got -2.0"
    )


def test_negative_turn_amount_is_fine(tmp_path):
    data = base()
    data["robots"][1]["commands"][1] = ["turn", -1.0]
    assert load_world(write(tmp_path, data)).robot_by_id(1).commands[1] == (TURN, -1.0)


def test_repeat_without_commands(tmp_path):
    data = base()
    data["robots"][0]["repeat"] = True
    assert_world_error(tmp_path, data, "robots[0].repeat", "needs commands")


def test_circle_and_segment_together(tmp_path):
    data = base()
    data["landmarks"][0]["segment"] = {"start": [1.0, 1.0], "end": [2.0, 1.0]}
    assert_world_error(tmp_path, data, "landmarks[0]", "exactly one of circle, segment")


def test_robot_id_too_large(tmp_path):
    data = yaml.safe_load((WORLDS / "tiny.yaml").read_text())
    data["robots"][0]["id"] = 1000
    path = tmp_path / "big_id.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(WorldError, match=r"robots\[0\]\.id: must be <= 999, got 1000"):
        load_world(path)
