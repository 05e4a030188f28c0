"""CI-sized Monte Carlo on the consistency stress worlds: large turns
(config/worlds/shuttle.yaml: turns of pi across the wrap, 5 m legs between sightings),
wall and post contact (corridor.yaml), two robots meeting after such turns
(shuttle_pair.yaml) and three on closed-loop routes (shuttle_team_route.yaml).

The full figures (50 runs x 300 rounds) are in the README; this is the same check at a
size CI can afford. Measured at 12 x 120: pose inside the two-sided 95 % bounds on 0.86
of steps, mean ANEES 1.13, landmarks 1.0; the linearised move prediction it replaced
gave 0.73 and 1.38 here, and fails both pose bounds."""

import pytest

from conftest import WORLDS, assert_clean_montecarlo
from maslam_testbed.montecarlo import run_montecarlo
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario


def test_shuttle_pose_and_landmarks_consistent(tmp_path):
    world = load_world(WORLDS / "shuttle.yaml")
    res = run_montecarlo(world, 12, 120, 0, tmp_path, progress=False, plot=False)
    s = res["summary"]
    assert_clean_montecarlo(res, collisions=False)  # its open-loop legs can touch a post
    pose, lm = s["robot1/pose"], s["robot1/landmarks"]
    assert pose["fraction_inside"] >= 0.75, pose
    assert 0.7 <= pose["mean_anees"] <= 1.3, pose
    assert lm["fraction_inside"] >= 0.9, lm
    assert pose["outside_support"]["max"] < 1e-9
    assert res["checks"]["nonfinite"] == res["checks"]["not_psd"] == 0
    assert "CONSISTENT" in res["text"] or "CONFIDENT" in res["text"]


def test_corridor_contacts_consistent(tmp_path):
    """config/worlds/corridor.yaml: open-loop laps that run into walls and posts, often
    pinned there for many moves; every stopped move is a bump the filter explains
    (maslam_robot.contact). 20 x 300 (the README's 50 x 300: pose 0.96, landmarks 1.00).
    Measured here: pose inside on 0.957 of steps, mean 1.07; landmarks 0.87, 1.08; NIS
    0.96. The linearised contact model it replaced: pose 0.53, mean 4.9; landmarks 0.31."""
    world = load_world(WORLDS / "corridor.yaml")
    res = run_montecarlo(world, 20, 300, 0, tmp_path, progress=False, plot=False)
    assert_clean_montecarlo(res, collisions=False)
    assert res["final"]["robot1"]["collisions"] > 100  # it does hit walls and posts
    s = res["summary"]
    pose, lm, nis = s["robot1/pose"], s["robot1/landmarks"], s["robot1/nis"]
    assert pose["fraction_inside"] >= 0.85 and pose["mean_anees"] <= 1.2, pose
    assert lm["fraction_inside"] >= 0.8 and lm["mean_anees"] <= 1.15, lm
    assert nis["fraction_inside"] >= 0.85, nis
    assert pose["outside_support"]["max"] < 1e-6
    assert res["checks"]["nonfinite"] == res["checks"]["not_psd"] == 0


def test_two_robots_meeting_after_large_turns_fuse_consistently(tmp_path):
    """config/worlds/shuttle_pair.yaml: two shuttles 5 m apart that turn by pi at the
    ends, see each other as they pass, fuse maps and learn origins (sharing on). 10 x
    150; measured: maps inside on 1.0 of steps, origins never over-confident (inside
    0.83 and 0.93, below the lower bound the rest), pose 0.83 and 0.92."""
    world = load_world(WORLDS / "shuttle_pair.yaml")
    res = run_montecarlo(world, 10, 150, 0, tmp_path, progress=False, plot=False)
    assert_clean_montecarlo(res, collisions=False)
    s = res["summary"]
    for rid, other in ((1, 2), (2, 1)):
        m, o, p = s[f"robot{rid}/map"], s[f"robot{rid}/origin{other}"], s[f"robot{rid}/pose"]
        assert m["steps"] > 100 and m["fraction_inside"] >= 0.9, m
        assert o["fraction_not_over"] >= 0.9 and o["fraction_inside"] >= 0.75, o
        assert p["fraction_not_over"] >= 0.85, p


def test_three_robots_on_routes_meeting_after_large_turns_are_consistent(tmp_path):
    """config/worlds/shuttle_team_route.yaml: three robots on closed-loop routes
    (maslam_robot.route) that turn by about pi at each end, sight their neighbours at the
    turnarounds and fuse (1 and 3 only through robot 2). No post or robot sits near the
    sensor's range edge at any stop, so the detections that arrive do not depend on the
    truth; every series is then two-sided consistent (the README's 50 x 300). Here 10 x 150;
    measured: every series inside on 0.87-1.00 of steps (maps 0.87-1.00, origins 0.97-1.00,
    poses 0.93-0.95, NIS 0.93-0.97), mean ANEES 0.84-1.02."""
    world = load_world(WORLDS / "shuttle_team_route.yaml")
    res = run_montecarlo(world, 10, 150, 0, tmp_path, progress=False, plot=False)
    assert_clean_montecarlo(res)  # closed loop: no contact at all
    s = res["summary"]
    for rid in (1, 2, 3):
        for other in {1, 2, 3} - {rid}:
            o = s[f"robot{rid}/origin{other}"]
            assert o["steps"] > 100 and o["fraction_inside"] >= 0.85, (rid, other, o)
            assert o["fraction_not_over"] >= 0.95, (rid, other, o)
        for series in ("map", "landmarks", "pose", "nis"):
            v = s[f"robot{rid}/{series}"]
            assert v["fraction_inside"] >= 0.8 and v["fraction_not_over"] >= 0.9, (rid, series, v)
    assert res["checks"]["nonfinite"] == res["checks"]["not_psd"] == 0
