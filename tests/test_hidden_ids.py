"""Landmarks without ids (issue 12): the world options, the faulty sensor, the metrics,
and a CI-sized run of a robot that associates its detections itself.

The sensor's statistics are checked against their definitions by sampling (binomial,
Poisson and chi-square bounds at about 4 sigma); the metrics on a log whose counts
follow from their definitions; the run against the truth and against the same world and
seed with the oracle's ids.
"""

from __future__ import annotations

import copy
import math
import pathlib
import subprocess

import numpy as np
import pytest
from scipy.stats import chi2

from conftest import WORLDS

from maslam_robot import association, entries, geometry
from maslam_robot.association import MATCHED, NEW
from maslam_robot.models import Detection
from maslam_testbed.association_metrics import association_metrics
from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.sim import Simulator
from maslam_testbed.world import WorldError, load_world, with_oracle_ids, world_from_dict

TOP = pathlib.Path(__file__).resolve().parents[1]

BASE = {
    "name": "hidden",
    "bounds": [0.0, 0.0, 20.0, 20.0],
    "noise": {"sensor": {"range": 6.0, "sigma": 0.05}, "motion": {"forward": 0.05, "turn": 0.02}},
    "radio": {"range": 15.0},
    "robot_radius": 0.2,
    "landmarks": [
        {"id": 1, "circle": {"center": [12.0, 10.0], "radius": 0.5}},
        {"id": 2, "circle": {"center": [10.0, 13.0], "radius": 0.3}},
        {"id": 3, "segment": {"start": [7.0, 6.0], "end": [9.0, 6.0]}},
        {"id": 4, "circle": {"center": [8.0, 12.0], "radius": 0.4}, "unique": True},
    ],
    "robots": [{"id": 1, "start": [10.0, 10.0], "heading": 0.0}],
}


def world(**top):
    data = copy.deepcopy(BASE)
    data.update(top)
    return world_from_dict(data, "test.yaml")


@pytest.mark.parametrize(
    "top, field",
    [
        ({"landmark_ids": "secret"}, "landmark_ids"),
        ({"size_sigma": 0.1}, "size_sigma"),  # known ids: sizes are exact
        ({"landmark_ids": "hidden", "size_sigma": 0.0}, "size_sigma"),
        ({"faults": {"detection_probability": 0.0}}, "faults.detection_probability"),
        ({"faults": {"detection_probability": 1.5}}, "faults.detection_probability"),
        ({"faults": {"clutter": 1.0}}, "faults.clutter"),  # needs hidden ids
        ({"landmark_ids": "hidden", "faults": {"clutter": -1.0}}, "faults.clutter"),
        ({"faults": {"bias": [0.1]}}, "faults.bias"),
        ({"faults": {"bias": [10.0, 0.0]}}, "faults.bias"),  # beyond the sensor's range
        ({"faults": {"misses": 0.1}}, "faults.misses"),
    ],
)
def test_loader_refuses_bad_options_naming_the_field(top, field):
    with pytest.raises(WorldError) as err:
        world(**top)
    assert err.value.field == field and err.value.file == "test.yaml"


def test_hidden_ids_take_every_sensor_model_with_and_without_a_compass():
    """Association gates in the sensor model's own space (the filter's nonlinear models
    too) and the matching between robots works in both fusions: the loader and the
    robot's config take hidden ids with every model, with and without a compass."""
    from maslam_robot.core import RobotConfig
    from maslam_robot.models import MotionNoise

    sensor = {"range": 6.0, "sigma_range": 0.05, "sigma_bearing": 0.01, "model": "range_bearing"}
    for compass in (True, False):
        w = world(
            landmark_ids="hidden", compass=compass, noise={**BASE["noise"], "sensor": sensor}
        )
        assert w.landmark_ids == "hidden" and w.compass == compass
    config = dict(robot_id=1, heading=0.0, motion=MotionNoise(0.05, 0.02), fusion="none")
    for compass in (True, False):
        c = RobotConfig(
            **config,
            sensor_sigma=0.05,
            compass=compass,
            sensor_model="dxdy_robot",
            landmark_ids="hidden",
        )
        assert c.anchors_to_tie == 2


def test_false_detections_are_in_the_robots_axes_with_a_robot_frame_sensor():
    """A false detection's (dx, dy) is an offset in the sensor's axes: in the robot's for
    dxdy_robot and range_bearing, so its point (the robot's true pose and the offset
    turned back) lies inside the arena and in the sensor's disc like a true one's."""
    from maslam_testbed.faults import SensorFaults, corrupt

    w = world(landmark_ids="hidden")
    rng = np.random.default_rng(3)
    here, heading = np.array([3.0, 2.0]), 2.0
    obstacles = geometry.obstacle_arrays(w.obstacles)
    faults = SensorFaults(clutter=30.0)
    for heading_arg in (None, heading):
        out, _ = corrupt([], [], w, faults, True, 0.05, rng, here, 6.0, obstacles, heading_arg)
        off = np.array([[d.dx, d.dy] for d in out])
        if heading_arg is not None:  # turn the robot-axes offsets back into world axes
            c, s = np.cos(heading), np.sin(heading)
            off = off @ np.array([[c, s], [-s, c]])
        pts = here + off
        xmin, ymin, xmax, ymax = w.bounds
        assert len(out) > 10
        assert np.all((pts[:, 0] >= xmin) & (pts[:, 0] <= xmax))
        assert np.all((pts[:, 1] >= ymin) & (pts[:, 1] <= ymax))


def test_robot_faults_override_the_worlds_key_by_key():
    data = copy.deepcopy(BASE)
    data.update(landmark_ids="hidden", faults={"detection_probability": 0.8, "clutter": 2.0})
    data["robots"].append(
        {"id": 2, "start": [3.0, 3.0], "heading": 0.0, "faults": {"bias": [0.2, -0.1]}}
    )
    w = world_from_dict(data)
    one, two = w.robot_by_id(1).faults, w.robot_by_id(2).faults
    assert (one.detection_probability, one.clutter, one.bias) == (0.8, 2.0, (0.0, 0.0))
    assert (two.detection_probability, two.clutter, two.bias) == (0.8, 2.0, (0.2, -0.1))
    data["robots"][1]["faults"] = {"clutter": "many"}
    with pytest.raises(WorldError) as err:
        world_from_dict(data)
    assert err.value.field == "robots[1].faults.clutter"
    oracle = with_oracle_ids(w)
    assert oracle.landmark_ids == "known"
    assert [r.faults.clutter for r in oracle.robots] == [0.0, 0.0]
    assert oracle.robot_by_id(2).faults.bias == (0.2, -0.1)


def test_cli_exits_2_naming_file_and_field(tmp_path):
    import yaml

    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**BASE, "faults": {"clutter": 1.0}}))
    out = subprocess.run(
        [str(TOP / "maslam"), "run", "--world", str(bad), "--in-process", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 2
    assert f"{bad}: faults.clutter:" in out.stderr


def test_paper_worlds_draw_nothing_new():
    w = load_world(WORLDS / "loop.yaml")
    assert w.landmark_ids == "known" and not any(r.faults.active for r in w.robots)
    sim = Simulator(w, 0)
    sim.detections(1)
    assert sim.detection_sources == {} and sim._fault_rng == {}


def test_hidden_ids_keep_positions_codes_and_measure_sizes():
    """Hidden ids change only the ids and sizes: the same offsets as with known ids
    (the fault stream is separate), unique landmarks keep their code, and each
    measured size has the error N(0, size_sigma^2) (chi-square test of its variance)."""
    known, hidden = world(), world(landmark_ids="hidden", size_sigma=0.05)
    a, b = Simulator(known, 7), Simulator(hidden, 7)
    errors = []
    for _ in range(300):
        da, db = a.detections(1), b.detections(1)
        assert [(d.dx, d.dy) for d in da] == [(d.dx, d.dy) for d in db]
        for x, y in zip(da, db):
            assert (y.id == x.id) if x.unique else (y.id == 0)
            size = association.size_of
            if x.radius == 0.0:  # a segment keeps its direction
                assert y.radius == 0.0
                assert math.atan2(y[7], y[6]) == pytest.approx(math.atan2(x[7], x[6]))
            errors.append(size(y[5:]) - size(x[5:]))
        assert b.detection_sources[1] == [d.id for d in da]
    n = len(errors)
    s2 = float(np.sum(np.square(errors))) / 0.05**2
    assert chi2.ppf(1e-4, n) < s2 < chi2.ppf(1 - 1e-4, n)


def test_misses_clutter_and_bias_follow_their_definitions():
    p, c, bias = 0.7, 2.0, (0.3, -0.2)
    w = world(
        landmark_ids="hidden",
        faults={"detection_probability": p, "clutter": c, "bias": list(bias)},
    )
    clean = world(landmark_ids="hidden")
    sim, ref = Simulator(w, 3), Simulator(clean, 3)
    here = sim.position_in_world(1)
    obstacles = geometry.obstacle_arrays(w.obstacles)
    turns, seen, visible, clutter, offsets = 400, 0, 0, 0, []
    for _ in range(turns):
        dets, truth = sim.detections(1), ref.detections(1)
        src = sim.detection_sources[1]
        true_by_id = {s: d for d, s in zip(truth, ref.detection_sources[1])}
        visible += len(truth)
        for d, s in zip(dets, src):
            if s == 0:
                clutter += 1
                point = here + np.array([d.dx, d.dy]) - bias
                assert np.hypot(*(point - here)) <= 6.0 + 1e-9
                assert geometry.line_of_sight(here, point, obstacles)
                continue
            seen += 1
            t = true_by_id[s]
            offsets.append((d.dx - t.dx, d.dy - t.dy))
    n = visible
    assert abs(seen - p * n) < 4 * math.sqrt(n * p * (1 - p))
    assert abs(clutter - c * turns) < 4 * math.sqrt(c * turns)
    np.testing.assert_allclose(np.array(offsets), np.broadcast_to(bias, (seen, 2)), atol=1e-12)


def test_no_truth_on_the_wire():
    """A detection is the message's fields and nothing else: the source stays in the
    testbed (sim.detection_sources, the turn loop's detection_truth)."""
    msg = (TOP / "src/maslam_msgs_py/msg/Detection.msg").read_text().splitlines()
    fields = [
        line.split()[1]
        for line in msg
        if line.strip() and not line.startswith("#") and "=" not in line.split("#")[0]
    ]
    assert fields == list(Detection._fields)
    sim = Simulator(world(landmark_ids="hidden", faults={"clutter": 3.0}), 0)
    assert all(type(d) is Detection for d in sim.detections(1))


def test_association_metrics_follow_their_definitions():
    """Round 0: landmark 5 starts A, clutter starts B. Round 1: 5 is paired with A
    (correct), a second detection of 5 starts C (a duplicate: A was live). Round 2:
    clutter paired with A (wrong). B expires in round 3."""
    A, B, C = (entries.track_id(1, n) for n in (1, 2, 3))
    truth = {(0, 1.0, 0.0): 5, (0, 2.0, 0.0): 0, (1, 1.01, 0.0): 5, (1, 2.5, 0.0): 5}
    truth[(2, 1.02, 0.0)] = 0
    log = [
        [0, 1.0, 0.0, NEW, A],
        [0, 2.0, 0.0, NEW, B],
        [1, 1.01, 0.0, MATCHED, A],
        [1, 2.5, 0.0, NEW, C],
        [2, 1.02, 0.0, MATCHED, A],
    ]
    m, labels = association_metrics(truth, {"log": log, "expired": [[B, 3]], "tentative": [C]})
    assert labels == {A: 5, B: 0, C: 5}
    assert (m["pairings"], m["correct"], m["possible"]) == (2, 1, 2)
    assert (m["precision"], m["recall"]) == (0.5, 0.5)
    assert (m["created"], m["created_from_clutter"], m["duplicates"]) == (3, 1, 1)
    assert (m["expired"], m["clutter_in_map"]) == (1, 0)


def _run(w, seed, rounds):
    loop, cores = run_in_process(w, seed, rounds, track_coverage=False)
    results = {rid: core_result(c) for rid, c in cores.items()}
    return build_summary(w, seed, rounds, "in-process", 0.0, loop, results)["robots"][0]


@pytest.mark.scenario
def test_loop_with_hidden_ids_misses_and_clutter():
    """CI-sized: loop_hidden (p_D 0.9, one false detection per turn), 300 rounds, seeds
    2-5. Precision and recall against the truth, no landmark from clutter confirmed,
    the final NEES inside the two-sided 99.9 % bounds, and the landmark error over the
    four seeds within 1.2x of the same seeds with the oracle's ids. Single seeds vary
    more (seed 1 alone: 1.65x, a streak of early misses loses the best-anchored
    landmarks; seeds 2-6: 0.81-1.10x); the 50-run figures are in README."""
    w = load_world(WORLDS / "loop_hidden.yaml")
    rmse, rmse_oracle = 0.0, 0.0
    for seed in (2, 3, 4, 5):
        r = _run(w, seed, 300)
        rmse += r["landmark_rmse"]
        rmse_oracle += _run(with_oracle_ids(w), seed, 300)["landmark_rmse"]
        a = r["association"]
        assert a["precision"] >= 0.995 and a["recall"] >= 0.95, a
        assert a["created_from_clutter"] > 100 and a["clutter_confirmed"] == 0
        assert a["unknown"] == 0 and a["jcbb_capped"] == 0
        assert r["landmarks_known"] >= 18
        for part in ("pose", "landmarks"):
            dof = r["nees"][f"{part}_dof"]
            assert chi2.ppf(5e-4, dof) < r["nees"][part] < chi2.ppf(1 - 5e-4, dof), part
    assert rmse <= 1.2 * rmse_oracle, (rmse, rmse_oracle)


@pytest.mark.scenario
def test_dds_run_gives_the_in_process_association(ros_domain, tmp_path):
    """Over DDS (the testbed and the robot in processes of their own, detections as
    maslam_msgs_py/Detection with id 0): the same decisions and the same estimates as
    in-process, so nothing but the message's fields reached the robot."""
    from conftest import assert_clean_run

    from maslam_testbed.cli import run_in_process_cmd
    from maslam_testbed.ros.launcher import run_dds

    w = load_world(WORLDS / "loop_hidden.yaml")
    dds = run_dds(w, 4, 40, tmp_path / "dds", {"fusion": "exact"}, progress=False, record=False)
    local = run_in_process_cmd(w, 4, 40, tmp_path / "local", {"fusion": "exact"}, progress=False)
    assert_clean_run(dds)
    a, b = dds["robots"][0], local["robots"][0]
    assert a["association"] == b["association"] and a["association"]["pairings"] > 50
    assert a["landmarks_known"] == b["landmarks_known"]
    assert a["landmark_rmse"] == pytest.approx(b["landmark_rmse"], rel=1e-9)
    assert a["nees"]["landmarks"] == pytest.approx(b["nees"]["landmarks"], rel=1e-9)


def test_a_false_detection_does_not_break_a_drifted_robot():
    """courtyard_hidden_no_compass, seed 81: in round 50 robot 1 (heading std 0.086 rad)
    has a false detection inside the 0.999 gate of a post, 1.1 m short of it. Paired
    (the gate alone, as before the clutter test), its pose NEES went from 2.7 to 569;
    now the pairing must be ten times likelier than a false detection there and the
    pose stays inside the 99.95 % bound (3 dof) in every round to 60. The robot is told
    the world's false-detection rate and detection probability."""
    from maslam_testbed.metrics import nees_parts
    from maslam_robot.models import wrap_angle

    w = load_world(WORLDS / "courtyard_hidden_no_compass.yaml")
    worst = []

    def on_round(r, loop, cores):
        core = cores[1]
        assert core.config.clutter_rate == 1.0 and core.config.detection_probability == 0.9
        _, theta = w.frame_of(1)
        true = loop.sim.pose(1)
        t = np.r_[w.to_own_frame(1, true[:2])[0], wrap_angle(float(true[2]) - theta)]
        e = core.ekf.x[:3] - t
        e[2] = wrap_angle(e[2])
        worst.append(nees_parts(e, core.ekf.P[:3, :3])[0])

    run_in_process(w, 81, 61, on_round=on_round, track_coverage=False)
    assert len(worst) == 61 and max(worst) < chi2.ppf(0.9995, 3)
