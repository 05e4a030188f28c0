"""The paper's three ways of learning another robot's origin (2.2.1), end to end
in-process, checked against the true starts."""

import pytest

from conftest import WORLDS, clean_in_process_summary

from maslam_testbed.runner import run_in_process
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario  # end-to-end runs of whole worlds


def run(name, rounds=120, seed=0):
    world = load_world(WORLDS / f"{name}.yaml")
    loop, cores = run_in_process(world, seed, rounds)
    s = clean_in_process_summary(world, seed, rounds, loop, cores)
    return {r["id"]: {o["of"]: o for o in r["origins"]} for r in s["robots"]}


@pytest.mark.parametrize("seed", [0, 1])
def test_relay_through_a_third_robot(seed):
    """1 and 3 never see each other nor share a unique landmark: they learn each other's
    origin only through robot 2's maps."""
    origins = run("relay", seed=seed)
    assert origins[1][2]["how"] == "sight" and origins[1][3]["how"] == "relay"
    assert origins[3][1]["how"] == "relay"
    for a, b in ((1, 3), (3, 1)):
        o = origins[a][b]
        assert o["error"] < 0.3 and o["nees"] / o["nees_dof"] < 6.0


@pytest.mark.parametrize("seed", [0, 1])
def test_unique_landmark(seed):
    origins = run("unique_landmark", seed=seed)
    for a, b in ((1, 2), (2, 1)):
        o = origins[a][b]
        assert o["how"] == "landmark" and o["error"] < 0.3


def test_no_origin_without_sight_relay_or_unique_landmark():
    """Two robots that never meet and share only ordinary landmarks learn nothing."""
    world = load_world(WORLDS / "unique_landmark.yaml")
    import dataclasses

    plain = dataclasses.replace(
        world, landmarks=tuple(dataclasses.replace(lm, unique=False) for lm in world.landmarks)
    )
    loop, cores = run_in_process(plain, 0, 80)
    clean_in_process_summary(plain, 0, 80, loop, cores)
    for core in cores.values():
        assert core.report()["origins"] == []


def test_first_contact_waits_for_radio_range_when_the_sensor_reaches_farther():
    """A sensor range (25 m) beyond the radio range (15 m): the robots of shuttle_pair
    see each other from 20 m at round 0, out of radio range. A sighting then could tie
    nothing (the other robot cannot be asked to clone its position), so first contact
    (a hard request with a sighting) waits until they are in range, and both learn the
    other's origin by sight. Before, the first sight was spent out of range and the
    next ones fell in the same phase of the shuttle: no origin in 60 rounds."""
    import yaml

    from maslam_testbed.world import world_from_dict

    path = WORLDS / "shuttle_pair.yaml"
    data = yaml.safe_load(path.read_text())
    data["noise"]["sensor"]["range"] = 25.0
    world = world_from_dict(data, str(path))
    loop, cores = run_in_process(world, 0, 40)
    s = clean_in_process_summary(world, 0, 40, loop, cores)
    for r in s["robots"]:
        assert r["exchanges"]["hard"] == 1, r["exchanges"]
        (o,) = r["origins"]
        assert o["how"] == "sight" and o["error"] < 0.3, o
        assert o["nees"] / o["nees_dof"] < 6.0, o
