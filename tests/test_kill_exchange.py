"""Mutation-testing kills for maslam_robot.exchange (tools/mutation.py, docs/mutation.md).

The protocol as its module docstring states it, checked through a recording fake of
the peers (what each request carries, what each counter counts) and two real cores:
the conditional-request rule, which held map a reply replaces, where a map came from
(``via``), the sighting clone, coverage moved by the estimated origin, the payload
sizes (from numpy's own byte counts) and the drops (the same generator, drawn here).
"""

import copy

import numpy as np
import pytest
from shapely.geometry import Polygon

from maslam_robot import entries
from maslam_robot.core import RobotConfig, RobotCore
from maslam_robot.coverage import deserialise_pieces, serialise_pieces
from maslam_robot.exchange import HeldMap, MapReply, MapRequest, is_new_for
from maslam_robot.fusion import GaussianMap, fuse
from maslam_robot.models import Detection, MotionNoise

MOTION = MotionNoise(0.05, 0.02)
BOX = Polygon([(0, 0), (3, 0), (3, 2), (0, 2)])


def make_core(rid, round_=3, neighbours=(2, 3, 4), **config):
    core = RobotCore(RobotConfig(rid, 0.0, MOTION, sensor_sigma=0.05, commands=(), **config))
    core.take_turn(round_, [], list(neighbours))
    return core


def map_of(rid, version, n_landmarks=0, first_id=100, kind=entries.LANDMARK):
    """Robot rid's own map: origin plus landmarks at distinct places, small variances."""
    ids = [entries.origin_id(rid)] + list(range(first_id, first_id + n_landmarks))
    m = len(ids)
    n = entries.state_dim(m)
    x = np.zeros(n)
    x[5:] = np.arange(1, 2 * n_landmarks + 1, dtype=float)
    P = 0.01 * np.eye(n)
    P[3:5, 3:5] = 0.0
    kinds = [entries.ORIGIN] + [kind] * n_landmarks
    return GaussianMap(rid, version, x, P, ids, np.array(kinds, np.uint8), np.zeros((m, 3)))


def reply_with(*maps, coverage=None, version=-1):
    return MapReply(True, "", list(maps), coverage, version)


class RecordingPeers:
    """Answers with canned replies (None: a timeout) and records every request."""

    def __init__(self, replies):
        self.replies = replies
        self.requests = {}

    def request(self, target, request):
        self.requests.setdefault(target, []).append(copy.deepcopy(request))
        reply = self.replies.get(target)
        return copy.deepcopy(reply(request) if callable(reply) else reply)


# ---------------------------------------------------------------- is_new_for
@pytest.mark.parametrize(
    "have, version, m, new",
    [
        ({}, 5, 3, True),  # not held
        ({2: (5, 3)}, 5, 3, False),  # held as it is
        ({2: (5, 2)}, 5, 3, True),  # held with fewer entries
        ({2: (5, 3)}, 6, 3, False),  # one round newer only
        ({2: (4, 3)}, 6, 4, True),  # more entries, recent version
        ({2: (5, 3)}, 14, 3, False),  # 9 rounds newer
        ({2: (5, 3)}, 15, 3, True),  # exactly resend_interval (10) rounds newer
        ({2: (5, 4)}, 15, 3, True),  # fewer entries but old enough
        ({3: (5, 3)}, 5, 3, True),  # another robot's map held
    ],
)
def test_is_new_for_is_the_documented_rule(have, version, m, new):
    """New for the asker: not held, held with fewer entries, or held at a version at
    least resend_interval rounds older."""
    M = map_of(2, version, n_landmarks=m - 1)
    assert M.m == m
    assert is_new_for(M, have, 10) is new


# ---------------------------------------------------------------- payload sizes
def test_payload_bytes_from_numpy_byte_counts():
    pieces = [(1, BOX), (3, Polygon([(5, 5), (6, 5), (6, 7)]))]
    packed = serialise_pieces(pieces)
    maps = [map_of(1, 3, 2), map_of(3, 2, 1)]
    arrays = (packed.coords, packed.ring_offsets, packed.polygon_offsets, packed.source_ids)
    cov_bytes = sum(a.nbytes for a in arrays) + 8  # the arrays and the coverage version
    map_bytes = sum(M.payload_bytes() for M in maps)
    header = 8  # answered and reason
    assert reply_with(*maps, coverage=packed).payload_bytes() == header + cov_bytes + map_bytes
    assert reply_with(*maps).payload_bytes() == header + map_bytes
    assert MapReply(False, "x").payload_bytes() == header


# ---------------------------------------------------------------- asking
def test_talk_requests_carry_what_the_protocol_says():
    core = make_core(1, neighbours=(2, 3, 4))
    core.exchange.held[5] = HeldMap(map_of(5, 2, 1), 5)
    core.coverage.merge_received(2, BOX, version=7, sender_id=2)
    peers = RecordingPeers({2: reply_with(map_of(2, 3)), 3: None, 4: MapReply(False, "no")})
    core.exchange.talk(peers, {2: (3, True), 3: (3, False)})
    r2, r3, r4 = peers.requests[2][0], peers.requests[3][0], peers.requests[4][0]
    assert (r2.requester_id, r2.hard, r2.sighting_round) == (1, True, 3)
    assert (r3.hard, r3.sighting_round) == (False, 3)
    assert (r4.hard, r4.sighting_round) == (False, -1)
    assert r2.have == {5: (2, 2)}
    assert r3.have == {5: (2, 2), 2: (3, 1)}  # 2's reply came in before 3 was asked
    assert (r2.coverage_since, r3.coverage_since, r4.coverage_since) == (7, -1, -1)


def test_talk_counts_and_lost_peers():
    core = make_core(1, neighbours=(2, 3, 4))
    replies = {2: reply_with(map_of(2, 3)), 3: None, 4: MapReply(False, "no")}
    peers = RecordingPeers(replies)
    core.exchange.talk(peers, {2: (3, True)})
    s = core.stats
    assert (s.hard, s.conditional, s.timeouts, s.answered) == (1, 2, 1, 1)
    assert core.lost_peers == {3}
    assert 2 in core.held
    b1 = s.bytes_received
    assert b1 == replies[2].payload_bytes() + replies[4].payload_bytes()
    core.exchange.talk(peers, {2: (3, True)})
    assert (s.hard, s.conditional, s.timeouts, s.answered) == (2, 4, 2, 2)
    assert s.bytes_received == 2 * b1
    replies[3] = MapReply(False, "no")
    core.exchange.talk(peers, {})
    assert core.lost_peers == set() and s.timeouts == 2 and s.conditional == 7


def test_talk_skips_its_own_id_and_asks_the_rest():
    core = make_core(2, neighbours=(1, 3))
    core.neighbours = (1, 2, 3)  # even if the own id got in, it is never asked
    peers = RecordingPeers({1: MapReply(False, "no"), 3: MapReply(False, "no")})
    core.exchange.talk(peers, {})
    assert sorted(peers.requests) == [1, 3]


def test_have_is_empty_unless_exact_fusion():
    for fusion, expected in (("exact", {5: (2, 2)}), ("naive", {})):
        core = make_core(1, fusion=fusion)
        core.exchange.held[5] = HeldMap(map_of(5, 2, 1), 5)
        assert core.exchange.have() == expected


def test_drops_follow_the_seeded_generator():
    """Each reply is dropped when the robot's own generator (seed [drop_seed, id]) draws
    below the probability: the same drops in both run modes."""
    p, seed = 0.5, 3
    core = make_core(1, neighbours=(2, 3, 4), drop_reply_probability=p, drop_seed=seed)
    peers = RecordingPeers({r: MapReply(False, "no") for r in (2, 3, 4)})
    ref = np.random.default_rng([seed, 1])
    expected_dropped, expected_lost = 0, set()
    for turn in range(8):
        core.exchange.talk(peers, {})
        draws = ref.random(3)
        expected_dropped += int(np.sum(draws < p))
        expected_lost = {r for r, d in zip((2, 3, 4), draws) if d < p}
        assert core.stats.dropped == expected_dropped
        assert core.lost_peers == expected_lost
        assert len(peers.requests[4]) == turn + 1  # a drop never stops the others
    assert 0 < expected_dropped < 24
    assert core.stats.answered == 0 and core.stats.timeouts == 0


def test_no_drops_at_probability_zero_and_all_at_one():
    core = make_core(1, neighbours=(2, 3))
    peers = RecordingPeers({2: reply_with(map_of(2, 3)), 3: reply_with(map_of(3, 3))})
    core.exchange.talk(peers, {})
    assert core.stats.dropped == 0 and core.stats.answered == 2
    core = make_core(1, neighbours=(2, 3), drop_reply_probability=1.0)
    core.exchange.talk(peers, {})
    assert core.stats.dropped == 2 and core.lost_peers == {2, 3} and not core.held


# ---------------------------------------------------------------- answering
def test_answer_with_sharing_disabled():
    core = make_core(1, fusion="none")
    reply = core.handle_request(MapRequest(2, hard=True))
    assert reply.answered is False and reply.maps == []
    assert "sharing" in reply.reason.lower()


def test_sighting_round_zero_clones_once():
    core = make_core(1, round_=0)
    sid = entries.sighting_id(1, 0, 2)
    reply = core.handle_request(MapRequest(2, hard=False, sighting_round=0))
    i = core.ekf.index(sid)
    assert i is not None and core.ekf.kinds[i] == entries.SIGHTING
    np.testing.assert_array_equal(core.ekf.entry_position(sid), core.ekf.x[:2])
    assert sid in reply.maps[0].ids.tolist()
    m = core.ekf.m
    core.handle_request(MapRequest(2, hard=False, sighting_round=0))
    assert core.ekf.m == m


def test_a_sighting_request_gets_every_map_even_if_held():
    """A request with a sighting (not hard) is answered with all maps, like a hard one."""
    core = make_core(1, round_=0)
    core.exchange.held[3] = HeldMap(map_of(3, 0, 1), 3)
    have = {3: (0, 2), 1: (0, core.ekf.m + 1)}
    reply = core.handle_request(MapRequest(2, sighting_round=0, have=have))
    assert [int(M.robot_id) for M in reply.maps] == [1, 3]
    # the same request without the sighting: nothing new
    reply = core.handle_request(MapRequest(2, have={3: (0, 2), 1: (0, core.ekf.m)}))
    assert reply.answered is False and reply.maps == []
    assert "nothing new" in reply.reason.lower()


def test_conditional_answer_sends_only_what_is_new():
    core = make_core(1)
    core.exchange.held[3] = HeldMap(map_of(3, 3, 1), 3)
    core.exchange.held[4] = HeldMap(map_of(4, 3, 1), 4)
    have = {1: (3, core.ekf.m), 3: (3, 2)}
    reply = core.handle_request(MapRequest(2, have=have))
    assert reply.answered is True and [int(M.robot_id) for M in reply.maps] == [4]
    assert reply.coverage is None


def test_answer_sends_coverage_and_counts_bytes():
    core = make_core(1)
    core.coverage.add_view(1, BOX)
    have = {1: (3, core.ekf.m)}
    reply = core.handle_request(MapRequest(2, have=have))
    assert reply.answered is True and reply.maps == []
    assert reply.coverage_version == core.coverage.version
    ((source, g),) = deserialise_pieces(reply.coverage)
    assert source == 1 and g.symmetric_difference(BOX).area < 1e-9
    b1 = core.stats.bytes_sent
    assert b1 == reply.payload_bytes()
    reply2 = core.handle_request(MapRequest(2, hard=True))
    assert core.stats.bytes_sent == b1 + reply2.payload_bytes()


# ---------------------------------------------------------------- receiving
def test_receive_refusals_are_counted_with_their_reason():
    core = make_core(1, neighbours=(2, 3))
    core.receive(1, reply_with(map_of(2, 3)))
    core.receive(5, reply_with(map_of(5, 3)))
    core.receive(2, reply_with(map_of(1, 3)))  # our own map sent back
    core.receive(2, reply_with(map_of(3, 3), map_of(3, 2)))  # two maps of robot 3
    core.exchange.answer(MapRequest(2, hard="yes"))
    reasons = core.stats.rejected_reasons
    assert all(isinstance(r, str) for r in reasons)
    assert "sender 1 is this robot" in reasons[0]
    assert "robot 5 is not in radio range" in reasons[1]
    assert "reply from robot 2, map 0" in reasons[2] and "own map" in reasons[2]
    assert "2 maps of robot 3" in reasons[3] and "2 maps of robot 3" in reasons[4]
    assert "map request" in reasons[5] and "hard" in reasons[5]
    assert core.stats.rejected == 6
    assert not core.held


def test_a_kind_conflict_drops_that_map_only():
    core = make_core(1, neighbours=(2,))
    plain = map_of(3, 3, 1, first_id=7)
    unique = map_of(4, 3, 1, first_id=7, kind=entries.UNIQUE_LANDMARK)
    later = map_of(5, 3, 1, first_id=8)
    core.receive(2, reply_with(plain, unique, later))
    assert sorted(core.held) == [3, 5]
    assert core.stats.rejected == 1 and "another kind" in core.stats.rejected_reasons[0]


def test_which_held_map_a_reply_replaces():
    """Newest version wins; at the same version only a map with more entries."""
    core = make_core(1, round_=20, neighbours=(2, 3))
    core.receive(3, reply_with(map_of(3, 8, 2)))
    assert (core.held[3].map.version, core.held[3].map.m) == (8, 3)
    core.receive(3, reply_with(map_of(3, 5, 4)))  # older, bigger: kept out
    assert (core.held[3].map.version, core.held[3].map.m) == (8, 3)
    core.receive(3, reply_with(map_of(3, 8, 1)))  # same version, smaller
    assert core.held[3].map.m == 3
    core.receive(3, reply_with(map_of(3, 8, 3)))  # same version, bigger
    assert core.held[3].map.m == 4
    core.receive(3, reply_with(map_of(3, 9, 1)))  # newer, smaller
    assert (core.held[3].map.version, core.held[3].map.m) == (9, 2)


def test_via_records_where_a_map_came_from():
    core = make_core(1, round_=20, neighbours=(2, 3))
    core.receive(2, reply_with(map_of(2, 1), map_of(3, 1, 1)))  # 3's map relayed by 2
    assert (core.held[2].via, core.held[3].via) == (2, 2)
    core.receive(2, reply_with(map_of(3, 2, 1)))  # relayed again
    assert core.held[3].via == 2
    core.receive(3, reply_with(map_of(3, 2, 1)))  # the same version first hand: kept
    assert core.held[3].via == 2
    core.receive(3, reply_with(map_of(3, 3, 1)))  # newer, first hand
    assert core.held[3].via == 3
    core.receive(2, reply_with(map_of(3, 4, 1)))  # once heard first hand, stays direct
    assert core.held[3].via == 3


def met_pair():
    """Robots 1 and 2 side by side see each other in round 0 (robot 2 learns 1's map;
    robot 1 asked before 2 had its neighbours, so it gets 2's map next round)."""
    c1 = RobotCore(RobotConfig(1, 0.0, MOTION, sensor_sigma=0.05, commands=()))
    c2 = RobotCore(RobotConfig(2, 0.0, MOTION, sensor_sigma=0.05, commands=()))
    cores = {1: c1, 2: c2}

    class Peers:
        def request(self, target, request):
            return copy.deepcopy(cores[target].handle_request(copy.deepcopy(request)))

    def seen(rid, dx):
        return [Detection(1, rid, False, dx, 0.0, 0.2, 0.0, 0.0)]

    c1.take_turn(0, seen(2, 1.0), [2], Peers())
    c2.take_turn(0, seen(1, -1.0), [1], Peers())
    assert 1 in c2.held and 2 not in c1.held
    return c1, c2, Peers()


def test_coverage_is_moved_by_the_estimated_origin_and_versioned_per_sender():
    c1, c2, peers = met_pair()
    c2.coverage.merge_received(3, BOX, version=4, sender_id=3)  # robot 3's, relayed by 2
    c1.take_turn(1, [], [2], peers)  # map and coverage in one reply
    M = c1.fused_map()
    assert 2 in c1.held and entries.origin_id(2) in M.index()
    origin = M.x[entries.entry_slice(M.index()[entries.origin_id(2)])]
    assert c1.coverage.received_version(2) == c2.coverage.version
    assert c1.coverage.received_version(3) == -1
    got = c1.coverage.from_source(3)
    expected = Polygon([(x + origin[0], y + origin[1]) for x, y in BOX.exterior.coords])
    assert got.symmetric_difference(expected).area < 0.05 * BOX.area


def test_naive_fusion_fuses_a_reply_into_the_filter():
    """Policy naive (the paper's): a reply that anchors is fused into the EKF itself."""
    c1, c2, _ = met_pair()
    naive = RobotCore(RobotConfig(1, 0.0, MOTION, sensor_sigma=0.05, commands=(), fusion="naive"))
    naive.ekf = c1.ekf.copy()
    naive.take_turn(1, [], [2])
    M = c2.own_map()
    expected, _ = fuse(naive.own_map(), M)
    naive.receive(2, reply_with(M))
    np.testing.assert_array_equal(naive.ekf.x, expected.x)
    np.testing.assert_array_equal(naive.ekf.P, expected.P)
    assert naive.ekf.ids.tolist() == expected.ids.tolist()
    assert naive.ekf.kinds.tolist() == expected.kinds.tolist()
    np.testing.assert_array_equal(naive.ekf.shapes, expected.shapes)
    assert not naive.held
    # a map that shares no anchor changes nothing
    x = naive.ekf.x.copy()
    naive.receive(2, reply_with(map_of(3, 1, 1)))
    np.testing.assert_array_equal(naive.ekf.x, x)


@pytest.mark.parametrize("fusion", ["exact", "none"])
def test_other_policies_never_touch_the_filter_on_receive(fusion):
    c1, c2, _ = met_pair()
    core = RobotCore(RobotConfig(1, 0.0, MOTION, sensor_sigma=0.05, commands=(), fusion=fusion))
    core.ekf = c1.ekf.copy()
    core.take_turn(1, [], [2])
    x, P = core.ekf.x.copy(), core.ekf.P.copy()
    core.receive(2, reply_with(c2.own_map()))
    np.testing.assert_array_equal(core.ekf.x, x)
    np.testing.assert_array_equal(core.ekf.P, P)
    assert (2 in core.held) is (fusion == "exact")


def test_bad_coverage_is_refused_alone_with_its_reason():
    core = make_core(1, neighbours=(2,))
    p = serialise_pieces([(2, BOX)])
    bad = type(p)(p.source_ids, p.polygon_offsets, p.ring_offsets, p.coords[:-1])
    core.receive(2, reply_with(map_of(2, 3), coverage=bad, version=3))
    assert 2 in core.held and core.stats.rejected == 1
    assert core.stats.rejected_reasons[0].startswith("reply from robot 2: coverage")


def test_coverage_that_cannot_be_unpacked_is_refused_with_its_reason():
    """What passes the structural check but cannot be turned into polygons is refused
    and counted (called past the check here, as a corrupt message would reach it)."""
    c1, c2, peers = met_pair()
    c1.take_turn(1, [], [2], peers)
    p = serialise_pieces([(2, BOX)])
    bad = type(p)(p.source_ids, p.polygon_offsets + 7, p.ring_offsets, p.coords)
    before = c1.stats.rejected
    c1.exchange._receive_coverage(2, MapReply(True, "", [], bad, 5))
    assert c1.stats.rejected == before + 1
    assert c1.stats.rejected_reasons[-1].startswith("coverage from robot 2:")
    assert c1.coverage.received_version(2) != 5
