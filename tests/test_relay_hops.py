"""``relay_hops`` (issue 14, ``sharing: lean``): a horizon of the maps a robot holds.

A robot's map and coverage reach another robot along a chain of replies; with
``relay_hops: H`` they go at most H robots far (1: only first hand; 2: also through one
robot, which is what learning an origin through a third robot needs). Checked here:

- the rule, case by case: a responder relays a map or a source's coverage only when its
  own count for it is below H, and says the counts of what it sends;
- the counts a receiver keeps: one more than the responder's, the fewest over every path;
  an old responder that says none counts as the fewest a relay can have taken;
- on a chain of robots with fixed radio neighbours (the testbed's radio replaced by a
  path graph), after enough exchanges every robot holds exactly the maps of the robots
  within H edges of it and counts their hops as the graph distance (breadth-first search
  here, the independent reference); without a limit, every map;
- the wire: the counts survive the ROS message and a bad table is refused whole;
- the default (0) sends no counts, so the paper's and lean's replies stay as they were.
"""

import numpy as np
import pytest
import yaml
from shapely.geometry import box

from maslam_robot import entries
from maslam_robot.coverage_grid import GridCoverage
from maslam_robot.exchange import HeldMap, MapReply, MapRequest
from maslam_robot.fusion import GaussianMap
from maslam_testbed.runner import InProcessPeers, make_cores
from maslam_testbed.world import world_from_dict
from maslam_testbed.worldgen import WorldSpec, generate_world, world_yaml


def lean_world(robots, width=40.0, height=16.0):
    data = yaml.safe_load(world_yaml(generate_world(WorldSpec(robots, width, height, seed=0))))
    data["sharing"] = "lean"
    return world_from_dict(data)


def map_of(rid, version, m=2):
    ids = [entries.origin_id(rid)] + list(range(1, m))
    kinds = [entries.ORIGIN] + [entries.LANDMARK] * (m - 1)
    n = entries.state_dim(m)
    return GaussianMap(rid, version, np.zeros(n), np.eye(n), ids, kinds)


def responder(limit):
    """Robot 1 holding robot 3's map at 1 hop and robot 4's at 2, asked by robot 2."""
    overrides = {"fusion": "exact", "relay_hops": limit} if limit else {"fusion": "exact"}
    core = make_cores(lean_world(4), overrides)[1]
    core.round = 30
    core.neighbours = (2, 3)
    core.exchange.held = {3: HeldMap(map_of(3, 25), 3), 4: HeldMap(map_of(4, 25), 3)}
    core.exchange.hops = {3: 1, 4: 2}
    return core


@pytest.mark.parametrize(
    "limit, maps, hops",
    [
        (0, [1, 3, 4], {}),  # no limit: everything, no counts said
        (1, [1], {1: 0}),  # first hand only: our own map
        (2, [1, 3], {1: 0, 3: 1}),  # robot 4's map is 2 hops here: 3 at the asker
        (3, [1, 3, 4], {1: 0, 3: 1, 4: 2}),
    ],
)
def test_a_responder_relays_only_within_the_limit_and_says_the_hops(limit, maps, hops):
    reply = responder(limit).exchange._answer_maps(MapRequest(2))
    assert [int(M.robot_id) for M in reply.maps] == maps
    assert reply.hops == hops
    assert reply.payload_bytes() == 8 + 16 * len(hops) + sum(M.payload_bytes() for M in reply.maps)


def test_coverage_of_a_source_beyond_the_limit_is_not_relayed():
    for limit, sources in ((2, {1, 3}), (3, {1, 3, 4}), (0, {1, 3, 4})):
        core = responder(limit)
        assert isinstance(core.coverage, GridCoverage)
        for source in (1, 3, 4):  # a seen square of each source (ours first hand)
            assert core.coverage.add_view(source, box(3.0 * source, 0.0, 3.0 * source + 2, 2))
        reply = core.exchange._answer_maps(MapRequest(2))
        assert reply.coverage is not None
        assert set(reply.coverage.source_ids.tolist()) == sources, limit
        if limit:
            assert set(reply.hops) == sources | {int(M.robot_id) for M in reply.maps}


def test_the_receiver_counts_one_more_and_keeps_the_fewest():
    core = make_cores(lean_world(5), {"fusion": "exact", "relay_hops": 3})[1]
    core.round = 20
    core.neighbours = (2, 3)
    ex = core.exchange
    ex.receive(2, MapReply(True, "", [map_of(2, 19), map_of(4, 18)], hops={2: 0, 4: 2}))
    assert ex.hops == {2: 1, 4: 3}
    ex.receive(3, MapReply(True, "", [map_of(3, 19), map_of(4, 19)], hops={3: 0, 4: 0}))
    assert ex.hops == {2: 1, 3: 1, 4: 1}  # (a shorter path found: kept)
    ex.receive(2, MapReply(True, "", [map_of(5, 19)], hops={5: 1}))
    ex.receive(2, MapReply(True, "", [map_of(5, 19, 3)]))  # says none: 1 for a relayed map
    assert ex.hops[5] == 2 and ex.hops[4] == 1
    # a bad table is refused whole, and changes nothing
    held = dict(ex.held)
    for bad in ({5: -1}, {0: 1}, {5: True}, {5: 1.0}):
        ex.receive(3, MapReply(True, "", [map_of(3, 25, 4)], hops=bad))
        assert ex.held.keys() == held.keys() and ex.held[3].map.version == 19
    assert ex.hops[5] == 2
    assert sum("hops" in r for r in core.stats.rejected_reasons) == 4


def bfs(adjacency, start):
    dist, frontier = {start: 0}, [start]
    while frontier:
        nxt = []
        for u in frontier:
            for v in adjacency[u]:
                if v not in dist:
                    dist[v] = dist[u] + 1
                    nxt.append(v)
        frontier = nxt
    return dist


@pytest.mark.parametrize("limit", [0, 1, 2, 3])
def test_on_a_chain_each_robot_holds_the_maps_within_the_limit(limit):
    """Six robots whose radio reaches only their chain neighbours (1-2-3-4-5-6); robots
    exchange every round and maps are resent every round (resend_interval 1), for
    enough rounds that every map could have crossed the chain. Robot i then holds the
    map of robot j exactly when 0 < d(i, j) <= limit (every j without a limit), and
    counts d(i, j) hops."""
    world = lean_world(6, width=60.0)
    overrides = {"fusion": "exact", "resend_interval": 1}
    if limit:
        overrides["relay_hops"] = limit
    cores = make_cores(world, overrides)
    ids = sorted(cores)
    adjacency = {r: [s for s in ids if abs(s - r) == 1] for r in ids}
    peers = InProcessPeers(cores)
    for round_ in range(1, 10):
        for r in ids:
            core = cores[r]
            core.round = round_
            core.neighbours = tuple(adjacency[r])
        for r in ids:
            cores[r].exchange.talk(peers, {})
    for r in ids:
        dist = bfs(adjacency, r)
        expected = {j for j, d in dist.items() if 0 < d <= (limit or len(ids))}
        assert set(cores[r].held) == expected, (r, limit)
        if limit:
            assert cores[r].exchange.hops == {j: dist[j] for j in expected}
        else:
            assert cores[r].exchange.hops == {}  # no counts kept without a limit


def test_the_hops_cross_the_ros_message():
    pytest.importorskip("rclpy")
    from maslam_msgs_py.msg import MapState
    from maslam_msgs_py.srv import GetMap
    from maslam_robot.ros.conversions import reply_from_msg, reply_to_msg

    reply = MapReply(True, "", [map_of(3, 4)], hops={3: 0, 7: 2})
    back = reply_from_msg(reply_to_msg(reply, GetMap, MapState))
    assert back.hops == {3: 0, 7: 2}
    plain = MapReply(True, "", [map_of(3, 4)])
    assert reply_from_msg(reply_to_msg(plain, GetMap, MapState)).hops == {}
    msg = reply_to_msg(reply, GetMap, MapState)
    msg.hop_counts = [1]
    with pytest.raises(ValueError, match="hop_robot_ids and hop_counts lengths"):
        reply_from_msg(msg)
    msg.hop_robot_ids, msg.hop_counts = [3, 3], [0, 1]
    with pytest.raises(ValueError, match="twice"):
        reply_from_msg(msg)


def test_the_parameter_is_checked_and_fixed_after_the_first_turn():
    from maslam_robot.params import config_with

    world = lean_world(2)
    with pytest.raises(ValueError, match="relay_hops"):
        make_cores(world, {"fusion": "exact", "relay_hops": -1})
    core = make_cores(world, {"fusion": "exact"})[1]
    assert config_with(core.config, {"relay_hops": 2}, turn_taken=False).relay_hops == 2
    with pytest.raises(ValueError, match="relay_hops cannot change now"):
        config_with(core.config, {"relay_hops": 2}, turn_taken=True)


def test_the_world_option_reaches_every_robot_and_needs_lean():
    from maslam_testbed.runner import robot_parameters
    from maslam_testbed.world import WorldError

    data = yaml.safe_load(world_yaml(generate_world(WorldSpec(3, 24.0, 16.0, seed=0))))
    assert world_from_dict(data).relay_hops == 0
    assert all("relay_hops" not in robot_parameters(world_from_dict(data), s) for s in
               world_from_dict(data).robots)  # fmt: skip
    data.update(sharing="lean", relay_hops=2)
    world = world_from_dict(data)
    assert {c.config.relay_hops for c in make_cores(world, {"fusion": "exact"}).values()} == {2}
    for bad, reason in (
        ({"sharing": "full", "relay_hops": 2}, "needs sharing: lean"),
        ({"relay_hops": 0}, "positive integer"),
        ({"relay_hops": 1.5}, "must be an integer"),
    ):
        with pytest.raises(WorldError) as info:
            world_from_dict({**data, **bad}, "w.yaml")
        assert info.value.field == "relay_hops" and reason in str(info.value)


def test_a_refused_map_counts_no_hops():
    """Two maps of one robot in a reply are refused both (counted): robot 4 gets no count
    from them; the reply's other map does."""
    core = make_cores(lean_world(5), {"fusion": "exact", "relay_hops": 3})[1]
    core.round = 20
    core.neighbours = (2,)
    reply = MapReply(True, "", [map_of(2, 19), map_of(4, 18), map_of(4, 19)], hops={2: 0, 4: 1})
    core.exchange.receive(2, reply)
    assert core.exchange.hops == {2: 1}
    assert 4 not in core.held and core.stats.rejected == 2


# ------------------------------------------------------------------ relay_memory


def test_a_held_map_too_old_is_forgotten_with_its_count_and_not_relayed():
    """relay_memory 10 at round 30: robot 3's map (version 25) is kept and relayed, robot
    4's (version 20: 10 rounds old) is forgotten at the next exchange, its hop count with
    it, and a responder does not hand it on before that either."""
    core = make_cores(lean_world(4), {"fusion": "exact", "relay_hops": 3, "relay_memory": 10})[1]
    core.round = 30
    core.neighbours = (2,)
    ex = core.exchange
    ex.held = {3: HeldMap(map_of(3, 25), 3), 4: HeldMap(map_of(4, 20), 3)}
    ex.hops = {3: 1, 4: 2}
    reply = ex._answer_maps(MapRequest(2))
    assert [int(M.robot_id) for M in reply.maps] == [1, 3]
    ex.forget_old_maps()
    assert set(ex.held) == {3} and ex.hops == {3: 1} and ex.forgotten == 1
    # the fused map is the exact fusion of what is left (our map and robot 3's)
    fused = core.fused_map()
    assert entries.origin_id(4) not in fused.index()
    # without a memory (0) or without the horizon, nothing is forgotten
    for overrides in ({"relay_hops": 3}, {"relay_memory": 10}):
        other = make_cores(lean_world(4), {"fusion": "exact", **overrides})[1]
        other.round = 30
        other.exchange.held = {4: HeldMap(map_of(4, 20), 3)}
        other.exchange.forget_old_maps()
        assert set(other.exchange.held) == {4}, overrides


def test_on_a_chain_a_robot_that_left_is_forgotten_by_all():
    """The chain of six robots, relay_hops 2 and relay_memory 3: robot 6 stops talking
    (out of everyone's radio) after round 4; three rounds after its last map was made,
    nobody holds or relays it any more, while the others keep each other's maps."""
    world = lean_world(6, width=60.0)
    overrides = {"fusion": "exact", "resend_interval": 1, "relay_hops": 2, "relay_memory": 3}
    cores = make_cores(world, overrides)
    ids = sorted(cores)
    peers = InProcessPeers(cores)

    def play(round_, present):
        for r in ids:
            cores[r].round = round_
            cores[r].neighbours = tuple(s for s in ids if abs(s - r) == 1 and {r, s} <= present)
        for r in sorted(present):
            cores[r].exchange.talk(peers, {})

    for round_ in range(1, 5):
        play(round_, set(ids))
    assert 6 in cores[4].held and 6 in cores[5].held
    for round_ in range(5, 12):
        play(round_, set(ids) - {6})
    for r in ids[:-1]:
        assert 6 not in cores[r].held, r
        near = {j for j in ids[:-1] if 0 < abs(j - r) <= 2}
        assert set(cores[r].held) == near, r


def test_relay_memory_as_a_world_option_needs_the_horizon():
    from maslam_testbed.world import WorldError

    data = yaml.safe_load(world_yaml(generate_world(WorldSpec(3, 24.0, 16.0, seed=0))))
    data.update(sharing="lean", relay_hops=2, relay_memory=30)
    world = world_from_dict(data)
    configs = [c.config for c in make_cores(world, {"fusion": "exact"}).values()]
    assert {(c.relay_hops, c.relay_memory) for c in configs} == {(2, 30)}
    bad = dict(data)
    del bad["relay_hops"]
    with pytest.raises(WorldError) as info:
        world_from_dict(bad, "w.yaml")
    assert info.value.field == "relay_memory" and "needs relay_hops" in str(info.value)
    with pytest.raises(ValueError, match="relay_memory"):
        make_cores(world, {"fusion": "exact", "relay_memory": -1})
