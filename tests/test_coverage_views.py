"""Coverage views (``sharing: lean``, issue 14; coverage_grid.py, "Views"): a reply leaves
out the chunks made of views the requester holds. Checked against brute-force sets of
cells: nothing is lost on random relay schedules, and the cells received fall."""

import numpy as np
import pytest
from shapely.geometry import box

from maslam_robot.coverage import PackedPieces
from maslam_robot.coverage_grid import GridCoverage
from maslam_robot.exchange import MapExchange
from maslam_testbed.runner import InProcessPeers, TurnLoop, make_cores
from maslam_testbed.world import load_world

from conftest import WORLDS

C = 0.25


def as_set(cells):
    return {tuple(c) for c in np.asarray(cells).reshape(-1, 2).tolist()}


def held_cells(g, source):
    """Every cell ``g`` holds of ``source`` (its chunks joined)."""
    out = set()
    for s, cells in g.pieces_for(-1, -1)[1]:
        if s == source:
            out |= as_set(cells)
    return out


def square(k, cell=C):
    """View k: a 3 x 3-cell square of its own, apart from every other (a 2 x 2 opening
    keeps all of it, whatever arrives with it)."""
    i, j = 8 * (k % 10), 8 * (k // 10)
    return box(i * cell, j * cell, (i + 3) * cell, (j + 3) * cell), {
        (i + a, j + b) for a in range(3) for b in range(3)
    }


def test_views_are_numbered_and_a_reply_leaves_out_the_chunks_of_views_held():
    g = GridCoverage(2, cell=C)
    (a, _), (b, _) = square(0), square(1)
    assert g.add_view(2, a) and not g.add_view(2, a) and g.add_view(2, b)
    assert g.views_held() == {}  # (never a robot's own: they are never sent to it)
    _, pieces = g.pieces_for(5, -1)
    assert [g.view_of(cells) for _, cells in pieces] == [0, 1]
    assert g.view_of(np.zeros((1, 2), np.int64)) == -1  # not a chunk of the log
    assert [g.view_of(c) for _, c in g.pieces_for(5, -1, {2: 0})[1]] == [1]
    assert g.pieces_for(5, -1, {2: 1})[1] == []
    assert len(g.pieces_for(5, -1, {3: 7})[1]) == 2  # views of another source
    packed = g.serialise(pieces)
    assert packed.source_views.tolist() == [0, 1]  # one polygon per square
    assert len(packed.source_views) == len(packed.source_ids)


def test_a_piece_without_views_makes_its_chunk_unknown_and_always_sent():
    sender, relay = GridCoverage(1, cell=C), GridCoverage(2, cell=C)
    sender.add_view(1, square(0)[0])
    sender.add_view(1, square(1)[0])
    packed = sender.serialise(sender.pieces_for(2, -1)[1])
    bare = PackedPieces(
        packed.source_ids, packed.polygon_offsets, packed.ring_offsets, packed.coords
    )
    relay.note_views(bare)
    relay.merge_received_together([(1, 2, relay.decode(bare, np.zeros(2)))])
    assert relay.views_held() == {}
    ((_, cells),) = relay.pieces_for(5, -1, {1: 100})[1]  # unknown: sent whatever is held
    assert relay.view_of(cells) == -1
    # with views: the newest of them; a later piece without views makes it unknown again
    relay.note_views(packed)
    assert relay.views_held() == {1: 1}
    sender.add_view(1, square(2)[0])
    newer = sender.serialise(sender.pieces_for(2, sender.version - 1)[1])
    relay.note_views(newer)
    relay.note_views(
        PackedPieces(newer.source_ids, newer.polygon_offsets, newer.ring_offsets, newer.coords)
    )
    relay.merge_received_together([(1, 3, relay.decode(newer, np.zeros(2)))])
    assert relay.views_held() == {1: 2}
    assert [relay.view_of(c) for _, c in relay.pieces_for(5, 1)[1]] == [-1]


def test_a_compacted_chunk_has_the_newest_view_of_its_chunks_or_none_known():
    g = GridCoverage(1, cell=C, max_chunks=3)
    for k in range(4):
        g.add_view(1, square(k)[0])
    _, pieces = g.pieces_for(5, -1)
    assert [g.view_of(c) for _, c in pieces] == [1, 2, 3]  # views 0 and 1 in one chunk
    assert as_set(pieces[0][1]) == square(0)[1] | square(1)[1]
    g2 = GridCoverage(3, cell=C, max_chunks=3)
    for k, view in enumerate((4, -1, 6, 7)):
        g2.add_cells(1, np.array(sorted(square(k)[1])), view=view)
    assert [g2.view_of(c) for _, c in g2.pieces_for(5, -1)[1]] == [-1, 6, 7]


def ask(requester, responder, views, origin=(0.0, 0.0)):
    """One exchange as MapExchange makes it: since the version held, the views held."""
    since = requester.received_version(responder.robot_id)
    held = requester.views_held() if views else None
    version, pieces = responder.pieces_for(requester.robot_id, since, held)
    if not pieces:
        return
    packed = responder.serialise(pieces)
    moved = requester.decode(packed, np.asarray(origin))
    requester.note_views(packed)
    requester.merge_received_together([(responder.robot_id, version, moved)])


@pytest.mark.parametrize("seed", range(6))
def test_random_relays_lose_nothing_and_receive_fewer_cells(seed):
    """Five robots, each making views of its own; every turn random pairs exchange
    (some replies lost). With views left out, every robot ends holding exactly what it
    holds without (the union of every view of every other robot, brute force), and it
    received fewer cells."""
    rng = np.random.default_rng(seed)
    robots = range(1, 6)
    truth = {r: set() for r in robots}
    n_views = {r: 0 for r in robots}
    schedule = []
    for turn in range(40):
        made = [r for r in robots if rng.random() < 0.5]
        pairs = [(a, b) for a in robots for b in robots if a != b and rng.random() < 0.25]
        schedule.append((made, pairs))
    schedule += [([], [(a, b) for a in robots for b in robots if a != b])] * 3  # flooded
    out = {}
    for views in (False, True):
        grids = {r: GridCoverage(r, cell=C) for r in robots}
        k = 0
        for made, pairs in schedule:
            for r in made:
                g, cells = square(k)
                k += 1
                assert grids[r].add_view(r, g)
                truth[r] |= cells
                n_views[r] += not views
            for a, b in pairs:
                ask(grids[a], grids[b], views)
        out[views] = grids
    for r in robots:
        for s in robots:
            if s != r:
                assert held_cells(out[True][r], s) == held_cells(out[False][r], s) == truth[s]
                assert out[True][r].views_held()[s] == n_views[s] - 1  # all of them
    received = {v: sum(g.received_cells for g in out[v].values()) for v in (False, True)}
    assert received[True] < received[False]
    assert sum(g.received_cells_added for g in out[True].values()) == sum(
        len(t) for t in truth.values()
    ) * (len(robots) - 1)  # every cell added once by each other robot


def lean_run(world, rounds, sharing="lean"):
    cores = make_cores(world, {"sharing": sharing})
    peers = Recording(cores)
    loop = TurnLoop(world, 0)

    def turn(rid, round_, detections, neighbours, bumped):
        return cores[rid].take_turn(round_, detections, neighbours, peers, previous_bumped=bumped)

    for r in range(rounds):
        loop.play_round(r, turn)
    return cores, peers.requests


class Recording(InProcessPeers):
    def __init__(self, cores):
        super().__init__(cores)
        self.requests = []

    def request(self, target, request):
        self.requests.append((target, request))
        return super().request(target, request)


def test_a_lean_run_asks_with_its_views_and_receives_fewer_cells(monkeypatch):
    """The exchange carries the views (MapRequest.coverage_views: never the requester's
    own, never one its source has not made); the default sends none; and against the
    same run with no views told, the robots receive fewer cells per cell they add."""
    world = load_world(WORLDS / "scale10.yaml")
    _, asked = lean_run(world, 30, "full")
    assert not any(q.coverage_views for _, q in asked)
    cores, asked = lean_run(world, 30)
    with_views = [q for _, q in asked if q.coverage_views]
    assert with_views
    held = {rid: c.coverage.views_held() for rid, c in cores.items()}
    for q in with_views:
        assert q.requester_id not in q.coverage_views
    for rid, views in held.items():
        for s, v in views.items():
            assert 0 <= v < cores[s].coverage.own_views()

    def per_added(cores):
        got = sum(c.coverage.received_cells for c in cores.values())
        return got / sum(c.coverage.received_cells_added for c in cores.values())

    monkeypatch.setattr(MapExchange, "_views_told", lambda self: {})
    blind, _ = lean_run(world, 30)
    assert per_added(cores) < 0.85 * per_added(blind)


def test_views_cross_the_ros_messages_unchanged():
    """GetMap's request and reply (maslam_msgs_py) carry the views as they are."""
    from maslam_msgs_py.msg import MapState
    from maslam_msgs_py.srv import GetMap
    from maslam_robot.exchange import MapReply, MapRequest
    from maslam_robot.ros.conversions import (
        reply_from_msg,
        reply_to_msg,
        request_from_msg,
        request_to_msg,
    )

    request = MapRequest(3, coverage_since=7, coverage_views={5: 2, 1: 0})
    back = request_from_msg(request_to_msg(request, GetMap))
    assert back.coverage_views == {1: 0, 5: 2} and back.coverage_since == 7
    assert request_from_msg(request_to_msg(MapRequest(3), GetMap)).coverage_views == {}
    msg = request_to_msg(request, GetMap)
    msg.coverage_views = [2]
    with pytest.raises(ValueError, match="coverage_view_sources and coverage_views lengths"):
        request_from_msg(msg)
    msg.coverage_view_sources, msg.coverage_views = [5, 5], [1, 2]
    with pytest.raises(ValueError, match="lists a robot twice"):
        request_from_msg(msg)
    g = GridCoverage(2, cell=C)
    g.add_view(2, square(0)[0])
    g.add_view(2, square(1)[0])
    packed = g.serialise(g.pieces_for(3, -1)[1])
    reply = reply_from_msg(
        reply_to_msg(MapReply(True, "", [], packed, g.version), GetMap, MapState)
    )
    assert reply.coverage.source_views.tolist() == [0, 1]
    assert reply.coverage.coords.tolist() == packed.coords.tolist()
