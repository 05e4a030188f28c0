"""The incremental fused map (fusion.IncrementalFusion) against the batch rebuild
(fusion.fuse_all) over random sequences of map updates: new held maps, newer versions
of held maps (more entries, other numbers), a new own map, a sighting that ties two
groups of maps together, maps that anchor to nothing. After every update both give the
same entries in the same order and the same mean and covariance to 1e-9; and the
incremental one only fuses again what changed."""

import numpy as np
import pytest

from maslam_robot import entries
from maslam_robot.fusion import IncrementalFusion, LazyCovarianceMap, _entries_at, fuse, fuse_all

LM, ULM, SIGHT = entries.LANDMARK, entries.UNIQUE_LANDMARK, entries.SIGHTING
ROBOTS = (1, 2, 3, 4, 5, 6)
UNIQUE = (7, 8)  # landmark ids that are unique


def spd(rng, n, scale):
    A = rng.standard_normal((n, n)) * scale
    return A @ A.T + scale**2 * np.eye(n)


class World:
    """Points of a shared world; a robot's map is a noisy view of some of them."""

    def __init__(self, rng):
        self.rng = rng
        self.points = {e: rng.uniform(0, 30, 2) for e in range(1, 41)}
        self.starts = {r: rng.uniform(0, 30, 2) for r in ROBOTS}
        self.version = 0

    def sighting(self, seen, observer):
        self.version += 1
        sid = entries.sighting_id(seen, self.version, observer)
        self.points[sid] = self.rng.uniform(0, 30, 2)
        return sid

    def robot_map(self, rid, ids):
        """Robot rid's map of ``ids`` (its origin first, exact), random full P."""
        from maslam_robot.fusion import GaussianMap

        self.version += 1
        ids = [entries.origin_id(rid)] + sorted(set(ids))
        kinds = [entries.ORIGIN] + [
            SIGHT if e < 0 else (ULM if e in UNIQUE else LM) for e in ids[1:]
        ]
        n = entries.state_dim(len(ids))
        x = np.zeros(n)
        x[:3] = self.rng.normal(size=3)
        for i, e in enumerate(ids[1:], start=1):
            x[entries.entry_slice(i)] = self.points[e] - self.starts[rid]
        free = [0, 1, 2] + list(range(entries.entry_start(1), n))
        P = np.zeros((n, n))
        P[np.ix_(free, free)] = spd(self.rng, len(free), 0.03)
        x[free] += np.linalg.cholesky(P[np.ix_(free, free)]) @ self.rng.standard_normal(len(free))
        shapes = np.zeros((len(ids), 3))
        shapes[1:, 0] = self.rng.uniform(0.1, 0.5, len(ids) - 1)
        return GaussianMap(rid, self.version, x, P, ids, kinds, shapes)


def assert_same_as_batch(inc, own, held):
    ref, _ = fuse_all(own, list(held.values()))
    got = inc.fused(own, list(held.values()))
    if isinstance(got, LazyCovarianceMap):  # the marginals, before P is formed
        assert not got.formed
        assert np.max(np.abs(got.entry_blocks() - ref.entry_blocks())) <= 1e-9
        assert np.max(np.abs(got.pose_block() - ref.pose_block())) <= 1e-9
    assert got.ids.tolist() == ref.ids.tolist()
    np.testing.assert_array_equal(got.kinds, ref.kinds)
    np.testing.assert_array_equal(got.shapes, ref.shapes)
    assert (got.robot_id, got.version) == (ref.robot_id, ref.version)
    assert np.max(np.abs(got.x - ref.x)) <= 1e-9
    assert np.max(np.abs(got.P - ref.P)) <= 1e-9
    return got, ref


@pytest.mark.parametrize("stable_order, lazy", [(False, False), (True, False), (True, True)])
@pytest.mark.parametrize("seed", range(12))
def test_incremental_fusion_equals_the_batch_rebuild(seed, stable_order, lazy):
    rng = np.random.default_rng(seed)
    world = World(rng)
    seen = {r: set(rng.choice(range(1, 41), 6, replace=False).tolist()) for r in ROBOTS}
    own_id = 1
    held = {}
    own = world.robot_map(own_id, seen[own_id])
    inc = IncrementalFusion(stable_order=stable_order, lazy_covariance=lazy)
    for step in range(25):
        what = rng.choice(["held", "held", "own", "sight", "new"])
        if what == "sight" or not held:
            a, b = (int(v) for v in rng.choice(ROBOTS, 2, replace=False))
            sid = world.sighting(b, a)
            seen[a].add(sid)
            seen[b].add(sid)
            for r in (a, b):
                if r == own_id:
                    own = world.robot_map(r, seen[r])
                elif r in held or rng.random() < 0.5:
                    held[r] = world.robot_map(r, seen[r])
        elif what == "own":
            seen[own_id] |= set(rng.choice(range(1, 41), 2).tolist())
            own = world.robot_map(own_id, seen[own_id])
        else:  # a newer (or a first) map of another robot
            r = int(rng.choice([r for r in ROBOTS if r != own_id]))
            if what == "held":
                seen[r] |= set(rng.choice(range(1, 41), 2).tolist())
            held[r] = world.robot_map(r, seen[r])
        assert_same_as_batch(inc, own, held)


def test_only_what_changed_is_fused_again():
    """Robots 2, 3, 4 tied in a row by sightings (2-3, 3-4) and to us (1-2): one chain
    2 -> 3 -> 4, then our map. A new own map costs one fusion, a new map of robot 4
    (last in the chain) two, of robot 2 (its frame) three; no change, one."""
    world = World(np.random.default_rng(5))
    s12, s23, s34 = world.sighting(2, 1), world.sighting(3, 2), world.sighting(4, 3)
    own = world.robot_map(1, {1, 2, 3, s12})
    held = {
        2: world.robot_map(2, {2, 3, 4, s12, s23}),
        3: world.robot_map(3, {4, 5, s23, s34}),
        4: world.robot_map(4, {5, 6, s34}),
    }
    inc = IncrementalFusion()

    def calls_for(update):
        update()
        before = inc.fuse_calls
        got, ref = assert_same_as_batch(inc, own, held)
        return inc.fuse_calls - before

    assert calls_for(lambda: None) == 3  # first time: 2 steps of the chain, then own
    assert calls_for(lambda: None) == 1
    assert calls_for(lambda: held.update({4: world.robot_map(4, {5, 6, 7, s34})})) == 2
    assert calls_for(lambda: held.update({2: world.robot_map(2, {2, 3, 9, s12, s23})})) == 3
    own = world.robot_map(1, {1, 2, 3, 10, s12})
    assert calls_for(lambda: None) == 1
    assert calls_for(lambda: held.update({3: world.robot_map(3, {4, 5, 8, s23, s34})})) == 3


def test_maps_tied_only_through_ours_and_maps_tied_to_nothing():
    """Robots 2 and 3 share nothing but each saw us: two chains, both fused into ours.
    Robot 4 shares only a plain landmark: never fused, as in the batch."""
    world = World(np.random.default_rng(8))
    s12, s13 = world.sighting(2, 1), world.sighting(3, 1)
    own = world.robot_map(1, {1, 2, s12, s13})
    held = {
        2: world.robot_map(2, {1, 3, s12}),
        3: world.robot_map(3, {2, 4, s13}),
        4: world.robot_map(4, {1, 2, 5}),
    }
    inc = IncrementalFusion()
    got, ref = assert_same_as_batch(inc, own, held)
    assert entries.origin_id(4) not in got.index()
    assert {entries.origin_id(r) for r in (2, 3)} <= set(got.index())
    assert sorted(inc._chains) == [2, 3, 4]  # three chains of one map each
    # two fusions (2 and 3 into ours); robot 4, sharing no anchor with what is fused,
    # is never handed to fuse (which would only find no anchor, in every pass)
    assert inc.fuse_calls == 2


def test_the_cache_is_not_state_a_copy_fuses_the_same_bits():
    """A copied (or pickled) robot starts with an empty cache; fusing everything again
    gives bit for bit what the warm cache gives."""
    import copy
    import pickle

    world = World(np.random.default_rng(11))
    s12, s23 = world.sighting(2, 1), world.sighting(3, 2)
    own = world.robot_map(1, {1, 2, s12})
    held = {2: world.robot_map(2, {2, 3, s12, s23}), 3: world.robot_map(3, {3, 4, s23})}
    inc = IncrementalFusion()
    inc.fused(own, list(held.values()))
    held[3] = world.robot_map(3, {3, 4, 5, s23})
    warm = inc.fused(own, list(held.values()))  # chain step 0 kept
    for cold in (copy.deepcopy(inc), pickle.loads(pickle.dumps(inc))):
        assert cold._chains == {} and cold.fuse_calls == 0
        again = cold.fused(own, list(held.values()))
        assert cold.fuse_calls == 2
        np.testing.assert_array_equal(again.x, warm.x)
        np.testing.assert_array_equal(again.P, warm.P)
    assert pickle.dumps(inc) == pickle.dumps(IncrementalFusion())


def test_in_arrival_order_a_map_replaced_again_costs_its_own_step():
    """stable_order (sharing lean): robots 3, 4, 5 each tied to robot 2 (the chain's
    frame) by a sighting, 2 to us. Replaced once, robot 3's map moves behind 4 and 5
    (the steps after its old place fused again, as in robot-id order); replaced again,
    only its own step and ours, where robot-id order fuses 3, 4 and 5 again."""
    world = World(np.random.default_rng(6))
    s12, s23, s24, s25 = (world.sighting(b, a) for a, b in ((1, 2), (2, 3), (2, 4), (2, 5)))
    own = world.robot_map(1, {1, 2, s12})

    def held_maps():
        return {
            2: world.robot_map(2, {2, 3, s12, s23, s24, s25}),
            3: world.robot_map(3, {4, s23}),
            4: world.robot_map(4, {5, s24}),
            5: world.robot_map(5, {6, s25}),
        }

    for stable, second in ((True, 2), (False, 4)):
        held = held_maps()
        inc = IncrementalFusion(stable_order=stable)

        def calls_for(update):
            update()
            before = inc.fuse_calls
            assert_same_as_batch(inc, own, held)
            return inc.fuse_calls - before

        assert calls_for(lambda: None) == 4  # 3 steps of the chain, then own
        assert calls_for(lambda: held.update({3: world.robot_map(3, {4, 7, s23})})) == 4
        assert calls_for(lambda: held.update({3: world.robot_map(3, {4, 8, s23})})) == second


def test_a_lazy_fusion_forms_the_same_covariance_bit_for_bit_when_read():
    world = World(np.random.default_rng(9))
    s12, s23 = world.sighting(2, 1), world.sighting(3, 2)
    own = world.robot_map(1, {1, 2, 3, s12})
    other = world.robot_map(2, {2, 3, 4, 5, s12, s23})
    eager, a = fuse(own, other)
    lazy, b = fuse(own, other, lazy=True)
    assert a == b and not lazy.formed
    np.testing.assert_array_equal(lazy.x, eager.x)
    np.testing.assert_allclose(lazy.entry_blocks(), eager.entry_blocks(), rtol=0, atol=1e-12)
    np.testing.assert_allclose(lazy.pose_block(), eager.pose_block(), rtol=0, atol=1e-12)
    # a permutation stays lazy, and forms the permuted matrix
    order = np.array([3, 0, 2, 1] + list(range(4, eager.m)))
    perm_lazy = _entries_at(lazy, order, eager.shapes[order])
    perm_eager = _entries_at(eager, order, eager.shapes[order])
    assert isinstance(perm_lazy, LazyCovarianceMap) and not perm_lazy.formed
    np.testing.assert_allclose(perm_lazy.entry_blocks(), perm_eager.entry_blocks(), atol=1e-12)
    np.testing.assert_array_equal(perm_lazy.P, perm_eager.P)
    np.testing.assert_array_equal(lazy.P, eager.P)  # read: the very matrix
    assert lazy.formed
    np.testing.assert_array_equal(lazy.entry_blocks(), eager.entry_blocks())
    copy = lazy.copy()
    assert type(copy) is not LazyCovarianceMap or copy.formed
    np.testing.assert_array_equal(copy.P, eager.P)


def test_in_arrival_order_a_copy_of_a_held_map_keeps_its_place_bit_for_bit():
    """stable_order: a reply over DDS brings a new object of a map version held already
    (in-process, the same object): the chain order is by robot and version, so the copy
    keeps its place and the fused map is the same bits either way."""
    world = World(np.random.default_rng(8))
    s12, s23, s24 = (world.sighting(b, a) for a, b in ((1, 2), (2, 3), (2, 4)))
    own = world.robot_map(1, {1, 2, s12})
    held = {
        2: world.robot_map(2, {2, 3, s12, s23, s24}),
        3: world.robot_map(3, {4, 5, s23}),
        4: world.robot_map(4, {4, 5, 6, s24}),  # landmarks in common with 3: order shows
    }
    same, copies = IncrementalFusion(stable_order=True), IncrementalFusion(stable_order=True)
    for inc in (same, copies):
        inc.fused(own, list(held.values()))
    held[3] = world.robot_map(3, {4, 5, 7, s23})  # replaced: to the end of the chain
    a = same.fused(own, list(held.values()))
    b = copies.fused(own, list(held.values()))
    np.testing.assert_array_equal(a.P, b.P)
    # (robot-id order, 3 before 4, is the same map only up to rounding: not the same bits)
    c = IncrementalFusion().fused(own, list(held.values()))
    assert np.max(np.abs(c.P - a.P)) <= 1e-9 and not np.array_equal(c.P, a.P)
    for _ in range(2):  # then the same versions again, as the objects or as copies
        a = same.fused(own, list(held.values()))
        b = copies.fused(own, [M.copy() for M in held.values()])
        assert b.ids.tolist() == a.ids.tolist()
        np.testing.assert_array_equal(b.x, a.x)
        np.testing.assert_array_equal(b.P, a.P)
