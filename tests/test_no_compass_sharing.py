"""Sharing without a compass (issue 11, slice 4): the shipped relay world with robot
frames turned against each other; every robot learns every other's frame as a pose
(x, y, theta), robots 1 and 3 through robot 2, the summary judges them with dof 3, the
coverage another robot sent lands where it truly is, the same reply twice changes
nothing, and a bad reply is refused without loss."""

import math
from pathlib import Path

import numpy as np
import pytest
import shapely
import yaml
from shapely import affinity

from maslam_robot import entries, frames, se2
from maslam_robot.exchange import MapReply
from maslam_robot.gather_robot import MEET_FRACTION
from maslam_testbed.metrics import evaluate
from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.world import load_world, world_from_dict

WORLDS = Path(__file__).resolve().parents[1] / "config" / "worlds"

pytestmark = pytest.mark.scenario  # runs of whole worlds (the pure parts: test_fusion_nocompass)


@pytest.fixture(scope="module")
def relay_run():
    world = load_world(WORLDS / "relay_no_compass.yaml")
    loop, cores = run_in_process(world, 3, 70, track_coverage=False)
    return world, loop, cores


def test_every_frame_is_learned_as_a_pose(relay_run):
    world, loop, cores = relay_run
    summary = build_summary(
        world, 3, 70, "in-process", 0.0, loop, {r: core_result(c) for r, c in cores.items()}
    )
    how = {}
    for robot in summary["robots"]:
        origins = {o["of"]: o for o in robot["origins"]}
        assert set(origins) == {1, 2, 3} - {robot["id"]}
        for o in origins.values():
            assert o["nees_dof"] == 3
            assert o["error"] < 0.5 and o["heading_error"] < 0.05, o
            how[robot["id"], o["of"]] = o["how"]
    assert how[1, 3] == "relay" and how[3, 1] == "relay"
    assert how[1, 2] == "sight" and how[2, 3] == "sight"
    # the frames differ by 0 and pi: a translation-only fusion would be metres off
    _, theta_1 = world.frame_of(1)
    _, theta_3 = world.frame_of(3)
    T13 = cores[1].fusion.frames[3][0]
    assert abs(math.remainder(T13[2] - (theta_3 - theta_1), 2 * math.pi)) < 0.05


def test_received_coverage_lands_where_it_truly_is():
    """Explorers (courtyard_no_compass, frames a quarter and a half turn apart): another
    robot's own views as this robot holds them (moved by its estimate of that frame) and
    as that robot holds them, both taken to the world by the true frames, coincide."""
    world = load_world(WORLDS / "courtyard_no_compass.yaml")
    _, cores = run_in_process(world, 0, 45, track_coverage=False)

    def to_world(rid, g):
        start, theta = world.frame_of(rid)
        g = affinity.rotate(g, theta, origin=(0, 0), use_radians=True)
        return affinity.translate(g, *start)

    checked = 0
    for a, core in cores.items():
        for b in core.coverage.sources():
            if b == a:
                continue
            held = to_world(a, core.coverage.from_source(b))
            own = to_world(b, cores[b].coverage.from_source(b))
            # pieces sent so far (newer ones may not have arrived): inside the sender's
            # views but for a sliver of the frame's error
            assert held.difference(own.buffer(0.3)).area < 0.01 * held.area, (a, b)
            assert held.area > 0.3 * own.area, (a, b)
            checked += 1
    assert checked >= 4


def test_the_same_reply_twice_changes_nothing_and_bad_maps_are_refused(relay_run):
    world, _, cores = relay_run
    robot = cores[1]
    # robot 2's own map and the copy of robot 3's it relays, as a reply carries them
    reply = MapReply(True, "", [robot.held[2].map.copy(), robot.held[3].map.copy()])
    robot.neighbours = (2,)
    robot.receive(2, reply)
    before = robot.fused_map()
    frames = {b: T.copy() for b, (T, _) in robot.fusion.frames.items()}
    robot.receive(2, reply)
    robot.invalidate_fused()
    after = robot.fused_map()
    assert after.ids.tolist() == before.ids.tolist()
    np.testing.assert_allclose(after.x, before.x, atol=1e-9)
    scale = np.sqrt(np.outer(np.diag(before.P), np.diag(before.P))) + 1e-300
    assert np.max(np.abs(after.P - before.P) / scale) < 1e-6  # the optimum, re-found
    for b, T in frames.items():
        np.testing.assert_allclose(robot.fusion.frames[b][0], T, atol=1e-9)
    # a map with a non-finite entry is refused, counted, and nothing else changes
    bad = reply.maps[0].copy()
    bad.version += 1
    bad.x[3] = np.nan
    rejected = robot.stats.rejected
    robot.receive(2, MapReply(True, "", [bad]))
    assert robot.stats.rejected == rejected + 1
    robot.invalidate_fused()
    np.testing.assert_allclose(robot.fused_map().x, before.x, atol=1e-9)
    assert entries.origin_id(2) in robot.fused_map().index()
    assert shapely.is_valid(robot.coverage.union())


def test_published_frames_carry_the_rotation(relay_run):
    """tf without a compass: robot 1's estimate of robot 3's map frame is the true
    relative pose, and robot 3's map frame under robot 1's is its inverse."""
    world, _, cores = relay_run
    (_, th1), (s3, th3) = world.frame_of(1), world.frame_of(3)
    true_13 = np.array([*world.to_own_frame(1, [s3])[0], th3 - th1])
    out = frames.robot_transforms(cores[1].fused_map(), frames.estimated_headings(cores[1]))
    est = {t.child: t for t in out}["robot1/robot3/map"]
    assert math.hypot(est.x - true_13[0], est.y - true_13[1]) < 0.5
    assert abs(math.remainder(est.yaw - true_13[2], 2 * math.pi)) < 0.05
    parent = [
        t
        for t in frames.robot_transforms(cores[3].fused_map(), frames.estimated_headings(cores[3]))
        if t.child == "robot3/map"
    ][0]
    assert parent.parent == "robot1/map"
    T13 = np.array([parent.x, parent.y, parent.yaw])  # 3's frame in 1's, from 3's estimate
    T31 = cores[3].fusion.frames[1][0]  # ... which is 1's frame in 3's, inverted
    np.testing.assert_allclose(se2.compose(T13, T31)[0], 0.0, atol=1e-9)
    assert math.hypot(*(T13[:2] - true_13[:2])) < 0.5
    assert abs(math.remainder(T13[2] - true_13[2], 2 * math.pi)) < 0.05


@pytest.mark.scenario
def test_no_compass_sharing_same_over_dds_and_in_process(ros_domain, tmp_path):
    """The relay without a compass over DDS (one process per robot): the same frames,
    heading errors and NEES as in-process, to 1e-9."""
    from conftest import assert_clean_run

    from maslam_testbed.cli import run_in_process_cmd
    from maslam_testbed.ros.launcher import run_dds

    world = load_world(WORLDS / "relay_no_compass.yaml")
    dds = run_dds(world, 3, 30, tmp_path / "dds", {"fusion": "exact"}, progress=False)
    local = run_in_process_cmd(
        world, 3, 30, tmp_path / "local", {"fusion": "exact"}, progress=False
    )
    assert_clean_run(dds)
    assert_clean_run(local)
    n = 0
    for ra, rb in zip(dds["robots"], local["robots"]):
        assert ra["landmark_rmse"] == pytest.approx(rb["landmark_rmse"], rel=1e-9, abs=1e-9)
        assert [o["of"] for o in ra["origins"]] == [o["of"] for o in rb["origins"]]
        for oa, ob in zip(ra["origins"], rb["origins"]):
            for key in ("error", "heading_error", "nees"):
                assert oa[key] == pytest.approx(ob[key], rel=1e-9, abs=1e-9), (ra["id"], key)
            assert oa["nees_dof"] == 3 and oa["how"] == ob["how"]
            n += 1
    assert n >= 4


@pytest.mark.scenario
def test_relay_without_a_compass_is_consistent_and_naive_is_not(tmp_path):
    """CI-sized Monte Carlo of relay_no_compass.yaml (6 runs x 100 rounds; the README's
    figures are larger): landmark, fused-map and NIS ANEES inside the two-sided 95 %
    bounds on >= 90 % of the steps for every robot, the pose never over-confident on
    >= 90 %; the frames learned by relay (dof 3) consistent, the directly sighted ones
    within 2.5 of their dof (the compass mode's sighted pairs show the same excess, see
    the README); the naive policy's map over-confident by orders of magnitude."""
    from maslam_testbed.montecarlo import run_montecarlo

    world = load_world(WORLDS / "relay_no_compass.yaml")
    result = run_montecarlo(
        world, 6, 100, 0, tmp_path / "exact", {"fusion": "exact"}, progress=False, plot=False
    )
    summary = result["summary"]
    for rid in (1, 2, 3):
        for part in ("landmarks", "map", "nis"):
            s = summary[f"robot{rid}/{part}"]
            assert s["verdict"] == "consistent", (rid, part, s)
        assert summary[f"robot{rid}/pose"]["fraction_not_over"] >= 0.9
    origins = sorted(k for k in summary if "/origin" in k)
    assert len(origins) == 6  # every robot learned both other frames
    for key in origins:
        assert summary[key]["mean_anees"] < 2.5, (key, summary[key])
    for key in ("robot1/origin3", "robot3/origin1"):  # by relay
        assert summary[key]["verdict"] == "consistent", (key, summary[key])
    assert result["checks"]["not_psd"] == result["checks"]["nonfinite"] == 0
    naive = run_montecarlo(
        world, 3, 100, 0, tmp_path / "naive", {"fusion": "naive"}, progress=False, plot=False
    )
    for rid in (1, 2, 3):
        assert naive["summary"][f"robot{rid}/map"]["mean_anees"] > 100.0, naive["summary"]


def test_straight_start_keeps_its_rank_in_the_fused_map():
    """Robot 2 of the relay drives straight for 23 rounds from an exact start: its own
    pose covariance has rank 1 (the motion model adds noise along the track only), and
    the fused map it judges its pose by, tied to robot 1's from round 1, must keep that
    rank (the fusion's jitter on the exact rows left a false variance of 1e-10 there,
    which the NEES counted as 2 more dof: the relay's robot 2 was under-confident)."""
    world = load_world(WORLDS / "relay_no_compass.yaml")
    seen = []

    def on_round(r, loop, cores):
        core = cores[2]
        M = core.fused_map()
        ev = evaluate(M, world, 2, loop.sim.pose(2), loop.sighting_truth, None, core.fusion.frames)
        own_rank = np.linalg.matrix_rank(core.ekf.P[:3, :3], tol=1e-14)
        seen.append((bool(core.fusion.frames), own_rank, ev["nees"]["pose_dof"]))
        assert ev["nees"]["pose_outside_support"] < 1e-9

    run_in_process(world, 0, 12, on_round=on_round, track_coverage=False)
    assert sum(tied for tied, _, _ in seen) >= 8  # tied to robot 1's map most rounds
    assert all(own == 1 and dof == 1 for _, own, dof in seen), seen


@pytest.mark.parametrize("seed", [6, 19])
def test_explorers_meet_at_the_centre_for_the_frames(seed):
    """The turned courtyard (start headings 0.4, 2.3, -1.9 rad) with meet_for_frames, the
    two seeds where, exploring from the start, robot 2 never tied robot 1's map: each robot
    reaches the walls' centre, found in its own (turned) frame, truly within the meeting
    disc, and every robot knows every frame after 30 rounds, with no collision. Without
    the option robot 2 still lacks robot 1's frame then."""
    data = yaml.safe_load((WORLDS / "courtyard_no_compass_turned.yaml").read_text())
    assert data["meet_for_frames"] is True
    team = {r["id"] for r in data["robots"]}
    centre = np.array([20.0, 15.0])  # of the bounds [0, 0, 40, 30]
    arrived_at = {}

    def on_round(r, loop, cores):
        for rid, core in cores.items():
            if core.meeting is not None and core.meeting.arrived == r:
                arrived_at[rid] = np.linalg.norm(loop.sim.pose(rid)[:2] - centre)

    for meet in (True, False):
        data["meet_for_frames"] = meet
        world = world_from_dict(data)
        loop, cores = run_in_process(world, seed, 30, on_round=on_round, track_coverage=False)
        known = {rid: set(c.fusion.frames) for rid, c in cores.items()}
        assert sum(loop.sim.collisions.values()) == 0
        if meet:
            assert all(known[r] == team - {r} for r in team), known
            assert arrived_at and all(d < MEET_FRACTION * 6.0 + 0.3 for d in arrived_at.values())
            for rid, core in cores.items():  # done meeting by round 30, as summary.json says
                report = core.report()["meeting"]
                assert report["done"] is not None and report["done"] < 30
                assert (report["arrived"] is not None) == (rid in arrived_at)
        else:
            assert 1 not in known[2], known
            assert "meeting" not in cores[2].report()


def test_robots_that_do_not_share_do_not_meet():
    """fusion none: no meeting can tie a frame, so meet_for_frames changes nothing (the
    paths, and no meeting in the report)."""
    data = yaml.safe_load((WORLDS / "courtyard_no_compass_turned.yaml").read_text())
    paths = []
    for meet in (True, False):
        data["meet_for_frames"] = meet
        loop, cores = run_in_process(world_from_dict(data), 0, 8, {"fusion": "none"})
        paths.append([np.array(loop.sim.path(r)) for r in (1, 2, 3)])
        assert "meeting" not in cores[1].report()
    assert all(np.array_equal(a, b) for a, b in zip(*paths))
