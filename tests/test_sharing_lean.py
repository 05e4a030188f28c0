"""``sharing: lean`` (issue 14): the opt-in exchange for many robots.

- A reply carries a map only when the asker lacks it or holds it ``resend_interval``
  rounds older (and, on a sighting, the responder's own map): checked against the rule
  spelled out case by case.
- The coverage of a turn's replies is merged once, after the last: every source's area
  is the union of what was received (a brute-force union of the pieces, up to the
  sliver opening), one new version per source instead of one per reply.
- The fused map is built at most once in a turn's exchange, where the default builds it
  again after every reply that replaced a held map.
- The world option is checked by the loader; the default stays the paper's exchange.
"""

import numpy as np
import pytest
import shapely
import yaml
from shapely.geometry import Point

from maslam_robot import entries
from maslam_robot.core import RobotCore
from maslam_robot.coverage import Coverage
from maslam_robot.exchange import HeldMap, MapRequest
from maslam_robot.fusion import GaussianMap, fuse_all
from maslam_testbed.runner import make_cores, robot_parameters, run_in_process
from maslam_testbed.world import WorldError, world_from_dict
from maslam_testbed.worldgen import WorldSpec, generate_world, world_yaml


def generated(robots, width, height, seed, sharing=None):
    data = yaml.safe_load(world_yaml(generate_world(WorldSpec(robots, width, height, seed=seed))))
    if sharing is not None:
        data["sharing"] = sharing
    return world_from_dict(data)


def map_of(rid, version, m):
    """Robot rid's map: its origin and m - 1 landmarks."""
    ids = [entries.origin_id(rid)] + list(range(1, m))
    kinds = [entries.ORIGIN] + [entries.LANDMARK] * (m - 1)
    n = entries.state_dim(m)
    return GaussianMap(rid, version, np.zeros(n), np.eye(n), ids, kinds)


# ------------------------------------------------------------------ the world option


def test_the_world_option_reaches_every_robot_and_defaults_to_full():
    world = generated(3, 24.0, 16.0, 0)
    assert world.sharing == "full"
    assert all("sharing" not in robot_parameters(world, s) for s in world.robots)  # unchanged
    lean = generated(3, 24.0, 16.0, 0, sharing="lean")
    cores = make_cores(lean, {"fusion": "exact"})
    assert {c.config.sharing for c in cores.values()} == {"lean"}
    assert all(c.exchange.lean for c in cores.values())


def test_a_bad_sharing_value_is_refused_naming_the_field():
    data = yaml.safe_load(world_yaml(generate_world(WorldSpec(2, 16.0, 16.0, seed=0))))
    data["sharing"] = "thin"
    with pytest.raises(WorldError) as info:
        world_from_dict(data, "w.yaml")
    assert info.value.field == "sharing" and "full, lean" in str(info.value)


# ------------------------------------------------------------------ what a reply carries


def responder(sharing):
    world = generated(3, 24.0, 16.0, 0, sharing=sharing)
    core = make_cores(world, {"fusion": "exact", "resend_interval": 10})[1]
    core.round = 30
    core.neighbours = (2, 3)
    # held: robot 2's map at round 25 (3 entries), robot 3's at round 12 (4 entries)
    core.exchange.held = {2: HeldMap(map_of(2, 25, 3), 2), 3: HeldMap(map_of(3, 12, 4), 3)}
    return core


@pytest.mark.parametrize(
    "have, sighting, expected_full, expected_lean",
    [
        # the asker (robot 2) holds nothing: everything, in both modes
        ({}, -1, [1, 3], [1, 3]),
        # holds our map 4 rounds old with fewer entries, robot 3's 1 round old, as many
        # entries: full resends ours (it grew), lean waits (not resend_interval old)
        ({1: (26, 0), 3: (11, 4)}, -1, [1], []),
        # holds ours 10 rounds old (lean: stale, resent) and robot 3's with fewer entries
        ({1: (20, 1), 3: (12, 3)}, -1, [1, 3], [1]),
        # a sighting: full sends all; lean our own map (it holds the clone) and only the
        # relayed maps it lacks
        ({1: (29, 99), 3: (12, 4)}, 29, [1, 3], [1]),
    ],
)
def test_a_reply_carries_what_the_mode_says_the_asker_lacks(
    have, sighting, expected_full, expected_lean
):
    for sharing, expected in (("full", expected_full), ("lean", expected_lean)):
        core = responder(sharing)
        reply = core.exchange._answer_maps(MapRequest(2, sighting_round=sighting, have=have))
        assert [int(M.robot_id) for M in reply.maps] == expected, sharing


@pytest.mark.parametrize(
    "relay_interval, age_3, expected",
    [
        (0, 10, [1, 3]),  # 0: resend_interval (10) for the relayed map too
        (0, 9, [1]),
        (30, 10, [1]),  # robot 3's relayed map waits for 30 rounds; our own still at 10
        (30, 30, [1, 3]),
        (5, 5, [1, 3]),  # shorter than resend_interval: relayed maps go sooner
        (5, 4, [1]),
    ],
)
def test_relay_interval_times_the_relayed_maps_only(relay_interval, age_3, expected):
    """lean: a map the responder relays (robot 3's) goes when the asker holds it
    ``relay_interval`` rounds older (``age_3``); its own map (robot 1's, held by the
    asker 10 rounds old) at ``resend_interval``."""
    world = generated(3, 24.0, 16.0, 0, sharing="lean")
    core = make_cores(
        world, {"fusion": "exact", "resend_interval": 10, "relay_interval": relay_interval}
    )[1]
    core.round = 40
    core.neighbours = (2, 3)
    core.exchange.held = {3: HeldMap(map_of(3, 40, 4), 3)}
    have = {1: (30, 99), 3: (40 - age_3, 4)}
    reply = core.exchange._answer_maps(MapRequest(2, have=have))
    assert [int(M.robot_id) for M in reply.maps] == expected
    # the robot parameter is checked: a negative interval is refused
    with pytest.raises(ValueError, match="relay_interval"):
        make_cores(world, {"fusion": "exact", "relay_interval": -1})


# ------------------------------------------------------------------ coverage, once a turn


@pytest.mark.parametrize("local_merge", [False, True])
def test_a_turns_coverage_merged_together_is_the_union_of_the_pieces(local_merge):
    rng = np.random.default_rng(4)
    pieces = {
        s: [Point(rng.uniform(0, 12, 2)).buffer(rng.uniform(1.0, 3.0)) for _ in range(6)]
        for s in (2, 3)
    }
    # three replies (senders 2, 3, 4), each with a share of both sources' pieces, and
    # one piece of our own area relayed back (ignored)
    received = [
        (sender, 7 + sender, [(s, pieces[s][k]) for s in (2, 3)] + [(1, Point(0, 0).buffer(1))])
        for k, sender in enumerate((2, 3, 4))
    ]
    received += [
        (sender, 1, [(s, pieces[s][k + 3]) for s in (2, 3)]) for k, sender in enumerate((2, 3, 4))
    ]
    together = Coverage(1, simplify_tolerance=0.1, sliver_width=0.2, local_merge=local_merge)
    together.add_view(2, pieces[2][0])  # something held already for one source
    assert together.merge_received_together(received) == 2
    for s in (2, 3):
        truth = shapely.union_all(pieces[s])  # the brute-force reference
        got = together.from_source(s)
        # equal up to a rim: the simplification (0.1 m) and the sliver opening and
        # closing (0.1 m) move the boundary, within 0.15 m here
        assert shapely.difference(got, truth.buffer(0.15)).area < 1e-9
        # (less the slivers the openings dropped)
        assert shapely.difference(truth.buffer(-0.15), got).area < 1e-3 * truth.area
        assert abs(got.area - truth.area) < 0.03 * truth.area
    # the union of all sources, kept up to date patch by patch with local_merge
    everything = shapely.union_all(pieces[2] + pieces[3])
    assert shapely.difference(together.union(), everything.buffer(0.15)).area < 1e-9
    # (less a sliver the opening dropped, a few cm^2)
    assert (
        shapely.difference(everything.buffer(-0.15), together.union()).area
        < 1e-4 * everything.area
    )
    assert together.from_source(1).is_empty  # our own area, relayed back: ignored
    assert {s: together.received_version(s) for s in (2, 3, 4)} == {2: 9, 3: 10, 4: 11}
    # one new version per source (2 after the view held already), not one per reply
    assert together.version == 3
    one_by_one = Coverage(1, simplify_tolerance=0.1, sliver_width=0.2)
    one_by_one.add_view(2, pieces[2][0])
    for sender, version, ps in received:
        for s, g in ps:
            one_by_one.merge_received(s, g, version, sender_id=sender)
    assert one_by_one.version > 2 * together.version


def test_the_fused_map_is_built_once_in_a_lean_exchange(monkeypatch):
    built = []
    original = RobotCore._rebuild_fused

    def counted(self):
        built.append((self.config.sharing, self.id, self.round))
        return original(self)

    monkeypatch.setattr(RobotCore, "_rebuild_fused", counted)
    original_talk = RobotCore.take_turn
    per_exchange = {"full": [], "lean": []}

    def turn(self, *args, **kwargs):
        before = len(built)
        out = original_talk(self, *args, **kwargs)
        per_exchange[self.config.sharing].append(len(built) - before)
        return out

    monkeypatch.setattr(RobotCore, "take_turn", turn)
    for sharing in ("full", "lean"):
        run_in_process(generated(5, 30.0, 16.0, 3, sharing=sharing), 0, 20, track_coverage=False)
    # lean: one fused map per turn (built once the last reply is in); the default, more
    assert max(per_exchange["lean"]) == 1
    assert max(per_exchange["full"]) > 1
    assert sum(per_exchange["full"]) > sum(per_exchange["lean"])


def test_a_local_merge_of_many_views_is_their_union():
    """local_merge (sharing lean) against a brute-force union: 60 overlapping views of
    one source, one by one, with the union of all sources asked for in between."""
    rng = np.random.default_rng(8)
    views = []
    c = Coverage(1, simplify_tolerance=0.1, sliver_width=0.2, local_merge=True)
    x = np.zeros(2)
    for k in range(60):  # a walk: each view overlaps the last ones
        x = x + rng.uniform(-1.5, 2.0, 2)
        views.append(Point(x).buffer(rng.uniform(2.0, 4.0)))
        c.add_view(1, views[-1])
        if k % 7 == 0:
            c.union()
    truth = shapely.union_all(views)
    for got in (c.own(), c.union()):
        assert shapely.difference(got, truth.buffer(0.15)).area < 1e-9
        # (less the slivers the openings dropped and the cracks not closed yet: 6e-4 here)
        assert shapely.difference(truth.buffer(-0.15), got).area < 1e-3 * truth.area


def test_every_fused_map_of_a_lean_run_equals_the_batch_fusion(monkeypatch):
    """The fused map of lean sharing (once a turn, incremental: IncrementalFusion's
    chains) against the batch rebuild from all pieces (fusion.fuse_all), to 1e-9."""
    original = RobotCore.fused_map
    compared = []

    def checked(self):
        M = original(self)
        if self.held and self.round % 3 == 0:
            B, _ = fuse_all(self.own_map(), [h.map for h in self.held.values()])
            assert M.ids.tolist() == B.ids.tolist()
            scale = max(1.0, float(np.max(np.abs(B.P))))
            assert np.max(np.abs(M.x - B.x)) < 1e-9 * max(1.0, float(np.max(np.abs(B.x))))
            assert np.max(np.abs(M.P - B.P)) < 1e-9 * scale
            compared.append(len(self.held))
        return M

    monkeypatch.setattr(RobotCore, "fused_map", checked)
    run_in_process(generated(5, 30.0, 16.0, 3, sharing="lean"), 0, 24, track_coverage=False)
    assert len(compared) > 20 and max(compared) >= 3  # maps of several robots fused


def test_pieces_of_sources_out_of_range_wait_for_a_later_merge():
    a, b, c = Point(0, 0).buffer(2.0), Point(1, 0).buffer(2.0), Point(8, 0).buffer(2.0)
    cov = Coverage(1, simplify_tolerance=0.1, sliver_width=0.2, local_merge=True)
    # sender 2 (in range) relays robot 3's piece; only robot 2's own is merged now
    assert cov.merge_received_together([(2, 5, [(2, a), (3, c)])], now={2}) == 1
    assert cov.from_source(3).is_empty and cov.received_version(2) == 5  # not asked again
    assert cov.merge_received_together([(2, 6, [(2, b)])], now={2}) == 1
    assert cov.from_source(3).is_empty
    assert cov.merge_received_together([], now=None) == 1  # a round to merge them all
    assert shapely.difference(c.buffer(-0.15), cov.from_source(3)).area < 1e-9
    assert shapely.difference(cov.from_source(2), a.union(b).buffer(0.15)).area < 1e-9


def test_a_relayed_map_comes_with_the_map_that_holds_its_anchor():
    """Lean: robot 4 lacks robot 3's map, whose only tie to what 4 holds is robot 2's
    sighting of robot 3 in round 20; 4 holds robot 2's map from round 18, before it, and
    not 10 rounds older than ours: the reply carries 3's map and 2's with it. The
    default is unchanged (it carries every map new for the asker)."""
    for sharing, expected in (("lean", [2, 3]), ("full", [2, 3])):
        core = responder(sharing)
        e = entries.sighting_id(3, 20, 2)
        two = map_of(2, 25, 3)
        three = map_of(3, 24, 3)
        for M in (two, three):  # the sighting in both maps: 2 measured it, 3 cloned it
            M.ids = np.append(M.ids, e)
            M.kinds = np.append(M.kinds, np.uint8(entries.SIGHTING))
            M.shapes = np.zeros((M.m, 3))
            M.x, M.P = np.zeros(M.n), np.eye(M.n)
        core.neighbours = (2, 3, 4)
        core.exchange.held = {2: HeldMap(two, 2), 3: HeldMap(three, 3)}
        have = {1: (29, 99), 2: (18, 3)}
        reply = core.exchange._answer_maps(MapRequest(4, have=have))
        assert [int(M.robot_id) for M in reply.maps] == expected, sharing
        if sharing == "lean":  # with 2's map from round 20 on, it is not sent again
            reply = core.exchange._answer_maps(MapRequest(4, have={1: (29, 99), 2: (20, 4)}))
            assert [int(M.robot_id) for M in reply.maps] == [3]
