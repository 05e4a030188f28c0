"""Map fusion against an independent reference: generalised least squares (GLS).

Robot maps are independent Gaussian estimates of points in their own frames; frames
differ by the translation t_b = O_b^a. The GLS solution over all maps, with no prior on
the translations, is the exact fused estimate; :func:`fusion.fuse` must equal it.
"""

import copy

import numpy as np
import pytest

from maslam_robot import entries
from maslam_robot.core import RobotConfig, RobotCore
from maslam_robot.exchange import MapReply
from maslam_robot.fusion import GaussianMap, MapError, fuse, fuse_all, how_learned, validate_map
from maslam_robot.models import MotionNoise


def random_spd(rng, n, scale=0.05):
    A = rng.standard_normal((n, n)) * scale
    return A @ A.T + scale**2 * np.eye(n)


def make_map(rng, robot_id, start, pose_truth_world, points_world: dict, kinds: dict):
    """A map of robot `robot_id`: pose + own origin + given points, noisy with a random P.

    The own origin is exact (zero variance, zero correlation), as in a real EKF.
    """
    ids = [entries.origin_id(robot_id)] + sorted(points_world)
    ks = [entries.ORIGIN] + [kinds[e] for e in sorted(points_world)]
    m = len(ids)
    n = 3 + 2 * m
    truth = np.zeros(n)
    truth[:3] = [
        pose_truth_world[0] - start[0],
        pose_truth_world[1] - start[1],
        pose_truth_world[2],
    ]
    for i, e in enumerate(ids[1:], start=1):
        truth[3 + 2 * i : 5 + 2 * i] = np.asarray(points_world[e]) - start
    free = [0, 1, 2] + list(range(5, n))  # everything but the own origin
    P = np.zeros((n, n))
    P[np.ix_(free, free)] = random_spd(rng, len(free))
    x = truth.copy()
    x[free] += np.linalg.cholesky(P[np.ix_(free, free)]) @ rng.standard_normal(len(free))
    return GaussianMap(robot_id, 5, x, P, ids, ks), truth


def gls_reference(maps_and_starts, ids_order):
    """GLS over all maps: unknowns = pose of map 0 + points (in map 0's frame) + origins."""
    own = maps_and_starts[0][0]
    # unknown layout: pose(3), then each id in ids_order (2 each)
    col = {e: 3 + 2 * k for k, e in enumerate(ids_order)}
    nth = 3 + 2 * len(ids_order)
    rows_G, ys, Ws = [], [], []
    for M, _ in maps_and_starts:
        is_own = M.robot_id == own.robot_id
        idx_keep = []
        if is_own:
            idx_keep += [0, 1, 2]
        for i, e in enumerate(M.ids.tolist()):
            if e == entries.origin_id(M.robot_id):
                continue  # exact by definition (0 in its own frame)
            idx_keep += [3 + 2 * i, 4 + 2 * i]
        G = np.zeros((len(idx_keep), nth))
        r = 0
        if is_own:
            G[0:3, 0:3] = np.eye(3)
            r = 3
        for i, e in enumerate(M.ids.tolist()):
            if e == entries.origin_id(M.robot_id):
                continue
            G[r : r + 2, col[e] : col[e] + 2] = np.eye(2)
            if not is_own:  # y_e = e^a - t_b, t_b = position of entry -b
                tb = col[entries.origin_id(M.robot_id)]
                G[r : r + 2, tb : tb + 2] -= np.eye(2)
            r += 2
        rows_G.append(G)
        ys.append(M.x[idx_keep])
        Ws.append(np.linalg.inv(M.P[np.ix_(idx_keep, idx_keep)]))
    info = sum(G.T @ W @ G for G, W in zip(rows_G, Ws))
    vec = sum(G.T @ W @ y for G, W, y in zip(rows_G, Ws, ys))
    cov = np.linalg.inv(info)
    return cov @ vec, cov, col


def compare(fused, ref_x, ref_P, col):
    f_idx = fused.index()
    keep_f, keep_r = [0, 1, 2], [0, 1, 2]
    for e, c in col.items():
        i = f_idx[e]
        keep_f += [3 + 2 * i, 4 + 2 * i]
        keep_r += [c, c + 1]
    np.testing.assert_allclose(fused.x[keep_f], ref_x[keep_r], atol=1e-9, rtol=1e-7)
    np.testing.assert_allclose(
        fused.P[np.ix_(keep_f, keep_f)], ref_P[np.ix_(keep_r, keep_r)], atol=1e-11, rtol=1e-7
    )


def world_points(rng, n):
    return {i: rng.uniform(0, 20, 2) for i in range(1, n + 1)}


def sighting_scene(rng, n_landmarks, sighting):
    """n landmarks plus one robot-robot sighting point: (points_world, kinds)."""
    pts = world_points(rng, n_landmarks)
    pts[sighting] = rng.uniform(0, 20, 2)
    kinds = {e: entries.LANDMARK for e in pts}
    kinds[sighting] = entries.SIGHTING
    return pts, kinds


@pytest.mark.parametrize("anchor_kind", [entries.SIGHTING, entries.UNIQUE_LANDMARK])
def test_two_maps_equal_gls(anchor_kind):
    rng = np.random.default_rng(1)
    pts = world_points(rng, 8)
    anchor = entries.sighting_id(2, 7, 1) if anchor_kind == entries.SIGHTING else 100
    pts[anchor] = rng.uniform(0, 20, 2)
    start_a, start_b = np.array([1.0, 2.0]), np.array([15.0, 3.0])
    kinds = {e: entries.LANDMARK for e in pts}
    kinds[anchor] = anchor_kind
    a_pts = {e: pts[e] for e in [1, 2, 3, 4, 5, anchor]}
    b_pts = {e: pts[e] for e in [4, 5, 6, 7, 8, anchor]}
    Ma, _ = make_map(rng, 1, start_a, [3, 3, 0.1], a_pts, kinds)
    Mb, _ = make_map(rng, 2, start_b, [10, 4, 1.0], b_pts, kinds)
    fused, c0 = fuse(Ma, Mb)
    assert c0 == anchor
    order = [1, 2, 3, 4, 5, anchor, 6, 7, 8, entries.origin_id(2)]
    ref_x, ref_P, col = gls_reference([(Ma, start_a), (Mb, start_b)], order)
    compare(fused, ref_x, ref_P, col)
    assert how_learned(c0, Ma) == ("sight" if anchor_kind == entries.SIGHTING else "landmark")


def test_no_anchor_means_no_fusion():
    """Ordinary landmarks in common are not enough to tie two frames (paper 2.2.1)."""
    rng = np.random.default_rng(2)
    pts = world_points(rng, 5)
    kinds = {e: entries.LANDMARK for e in pts}
    Ma, _ = make_map(rng, 1, np.zeros(2), [1, 1, 0], {e: pts[e] for e in [1, 2, 3]}, kinds)
    Mb, _ = make_map(rng, 2, np.ones(2), [2, 2, 0], {e: pts[e] for e in [2, 3, 4]}, kinds)
    assert fuse(Ma, Mb) is None


def test_relay_through_third_map_equals_gls():
    """a meets c, c meets b: a learns O_b only through c's map (second way)."""
    rng = np.random.default_rng(3)
    pts = world_points(rng, 9)
    s_ac, s_cb = entries.sighting_id(3, 4, 1), entries.sighting_id(2, 9, 3)
    pts[s_ac] = rng.uniform(0, 20, 2)
    pts[s_cb] = rng.uniform(0, 20, 2)
    kinds = {e: entries.LANDMARK for e in pts}
    kinds[s_ac] = kinds[s_cb] = entries.SIGHTING
    starts = {1: np.array([0.0, 0.0]), 2: np.array([18.0, 1.0]), 3: np.array([9.0, 12.0])}
    Ma, _ = make_map(rng, 1, starts[1], [2, 2, 0], {e: pts[e] for e in [1, 2, 3, s_ac]}, kinds)
    Mc, _ = make_map(
        rng, 3, starts[3], [8, 8, 0], {e: pts[e] for e in [3, 4, 5, s_ac, s_cb]}, kinds
    )
    Mb, _ = make_map(rng, 2, starts[2], [15, 5, 0], {e: pts[e] for e in [5, 6, 7, s_cb]}, kinds)
    fused, anchors = fuse_all(Ma, [Mb, Mc])
    assert anchors == {3: s_ac, 2: s_cb}
    assert how_learned(anchors[3], Ma) == "sight"
    assert how_learned(anchors[2], Ma) == "relay"
    order = [1, 2, 3, s_ac, 4, 5, s_cb, entries.origin_id(3), 6, 7, entries.origin_id(2)]
    ref_x, ref_P, col = gls_reference([(Ma, starts[1]), (Mc, starts[3]), (Mb, starts[2])], order)
    compare(fused, ref_x, ref_P, col)


def test_fused_estimate_is_consistent_monte_carlo():
    """Average NEES of the fused map over independent draws ~ its dimension."""
    rng = np.random.default_rng(4)
    sid = entries.sighting_id(2, 3, 1)
    pts, kinds = sighting_scene(rng, 6, sid)
    starts = {1: np.array([0.0, 0.0]), 2: np.array([12.0, 4.0])}
    values = []
    for _ in range(300):
        Ma, _ = make_map(
            rng, 1, starts[1], [2, 2, 0], {e: pts[e] for e in [1, 2, 3, 4, sid]}, kinds
        )
        Mb, _ = make_map(
            rng, 2, starts[2], [9, 9, 0], {e: pts[e] for e in [3, 4, 5, 6, sid]}, kinds
        )
        fused, _ = fuse(Ma, Mb)
        idx = fused.index()
        cols, err = [], []
        for e in [1, 2, 3, 4, 5, 6, entries.origin_id(2)]:
            i = idx[e]
            truth = (starts[2] if e == entries.origin_id(2) else pts[e]) - starts[1]
            cols += [3 + 2 * i, 4 + 2 * i]
            err += list(fused.x[3 + 2 * i : 5 + 2 * i] - truth)
        err = np.array(err)
        values.append(err @ np.linalg.solve(fused.P[np.ix_(cols, cols)], err))
    dim = 14
    mean = np.mean(values) / dim
    # 300 runs: two-sided 99.9% interval of chi2(300*14)/(300*14) is about [0.94, 1.06]
    assert 0.93 < mean < 1.07, mean


def test_naive_double_fusion_is_over_confident():
    rng = np.random.default_rng(5)
    sid = entries.sighting_id(2, 1, 1)
    pts, kinds = sighting_scene(rng, 5, sid)
    Ma, _ = make_map(rng, 1, np.zeros(2), [1, 1, 0], {e: pts[e] for e in [1, 2, 3, sid]}, kinds)
    Mb, _ = make_map(rng, 2, np.ones(2), [2, 2, 0], {e: pts[e] for e in [2, 3, 4, sid]}, kinds)
    once, _ = fuse(Ma, Mb)
    twice, _ = fuse(once, Mb)  # the same reply fused again, as the naive policy does
    i = once.index()[2]
    s = slice(3 + 2 * i, 5 + 2 * i)
    assert np.trace(twice.P[s, s]) < 0.95 * np.trace(once.P[s, s])


def test_core_keeps_only_the_newest_map_of_each_robot():
    """RobotCore (policy exact) holds one copy of robot b's map, the newest (a higher
    version, or the same version with more entries), and fuses that copy alone.

    What each check catches: an older reply taken in (last one wins, or more entries
    beating a lower version); a newer one ignored, or added to the held one instead of
    replacing it (its points counted twice: the GLS of own + newer differs); a stale
    fused map (the cache not invalidated); a repeated reply fused again."""
    rng = np.random.default_rng(7)
    sid = entries.sighting_id(2, 3, 1)  # robot 1 saw robot 2 in round 3: the anchor
    pts, kinds = sighting_scene(rng, 8, sid)
    start_a, start_b = np.array([0.0, 0.0]), np.array([12.0, 4.0])
    Ma, _ = make_map(rng, 1, start_a, [2, 2, 0.3], {e: pts[e] for e in [1, 2, 3, sid]}, kinds)

    def b_map(version, lids):
        M, _ = make_map(rng, 2, start_b, [9, 9, -0.5], {e: pts[e] for e in lids + [sid]}, kinds)
        M.version = version
        return M

    held_first = b_map(10, [3, 4, 5])
    older = b_map(5, [3, 4, 5, 6, 7])  # lower version, yet more entries: still older
    newer = b_map(15, [3, 4, 5, 6])
    same_fewer = b_map(15, [3, 4])  # the newer one's version, fewer entries: ignored
    same_more = b_map(15, [3, 4, 5, 6, 7, 8])  # the newer one's version, more: replaces

    a = RobotCore(RobotConfig(1, 0.0, MotionNoise(0.05, 0.02), sensor_sigma=0.05))
    a.ekf.set_state(Ma.x, Ma.P, Ma.ids, Ma.kinds)
    a.round, a.neighbours = 20, (2,)
    own = a.own_map()

    def receive(M):
        a.receive(2, MapReply(True, "", [M.copy()]))
        assert a.stats.rejected == 0, a.stats.rejected_reasons
        return a.held[2].map, a.fused_map()

    def assert_fused_from(fused, M):
        """fused == GLS over own map and M alone."""
        ids = [e for e in own.ids.tolist() if e != entries.origin_id(1)]
        order = ids + [e for e in M.ids.tolist() if e not in ids]
        ref_x, ref_P, col = gls_reference([(own, start_a), (M, start_b)], order)
        assert sorted(fused.ids.tolist()) == sorted(order + [entries.origin_id(1)])
        compare(fused, ref_x, ref_P, col)

    def assert_same(a_map, b_map_):
        for name in ("x", "P", "ids", "kinds", "shapes"):
            np.testing.assert_array_equal(getattr(a_map, name), getattr(b_map_, name))
        assert a_map.version == b_map_.version

    def snapshot():
        return a.held[2].map.copy(), a.fused_map().copy()

    held, fused = receive(held_first)
    assert_same(held, held_first)
    assert_fused_from(fused, held_first)
    before = snapshot()

    held, fused = receive(older)  # ignored: held and fused map unchanged, bit for bit
    assert_same(held, before[0])
    assert_same(fused, before[1])

    held, fused = receive(newer)  # replaces: the fused map is built from it alone
    assert_same(held, newer)
    assert_fused_from(fused, newer)
    with pytest.raises(AssertionError):  # (the check tells the two apart)
        assert_fused_from(fused, held_first)

    reply = MapReply(True, "", [newer.copy()])
    before = snapshot()
    for _ in range(2):  # the same reply again, twice: nothing changes
        a.receive(2, copy.deepcopy(reply))
        assert_same(a.held[2].map, before[0])
        assert_same(a.fused_map(), before[1])

    held, fused = receive(same_fewer)
    assert_same(held, before[0])
    assert_same(fused, before[1])
    held, fused = receive(same_more)
    assert_same(held, same_more)
    assert_fused_from(fused, same_more)
    assert sorted(a.held) == [2] and a.stats.rejected == 0


def test_validate_map_rejects_bad_maps():
    rng = np.random.default_rng(6)
    M, _ = make_map(rng, 2, np.zeros(2), [0, 0, 0], {1: [1.0, 1.0]}, {1: entries.LANDMARK})
    validate_map(M)
    bad = M.copy()
    bad.x = bad.x[:-1]
    with pytest.raises(MapError, match="x has"):
        validate_map(bad)
    bad = M.copy()
    bad.P[3, 4] += 1.0
    with pytest.raises(MapError, match="symmetric"):
        validate_map(bad)
    bad = M.copy()
    bad.P[5, 5] = -1.0
    with pytest.raises(MapError, match="positive semi-definite"):
        validate_map(bad)
    bad = M.copy()
    bad.x[0] = np.nan
    with pytest.raises(MapError, match="non-finite"):
        validate_map(bad)
    bad = M.copy()
    bad.ids[1] = -bad.ids[1]
    with pytest.raises(MapError, match="must be > 0"):
        validate_map(bad)


def test_a_maps_index_is_always_what_a_new_one_would_be():
    """GaussianMap.index is kept between calls, yet after an in-place change of the ids,
    another ids array, a copy or a pickle it equals the index built from scratch; it
    cannot be changed through what it returns."""
    import pickle

    def fresh(M):
        return {int(e): i for i, e in enumerate(np.asarray(M.ids).tolist())}

    m = 40
    M = GaussianMap(1, 0, np.zeros(3 + 2 * m), np.eye(3 + 2 * m), np.arange(1, m + 1), [0] * m)
    first = M.index()
    assert dict(first) == fresh(M) and M.index() == first
    M.ids[7] = 999  # in place
    assert M.index().get(999) == 7 and 8 not in M.index() and dict(M.index()) == fresh(M)
    M.ids = np.arange(100, 100 + m)  # another array
    assert dict(M.index()) == fresh(M)
    M.ids = list(range(5, 5 + m))  # not an array at all
    assert dict(M.index()) == fresh(M)
    M.ids = np.arange(1, m + 1)
    M.index()
    for other in (copy.deepcopy(M), pickle.loads(pickle.dumps(M)), M.copy()):
        other.ids[0] = -3
        assert dict(other.index()) == fresh(other) and M.index()[1] == 0
    with pytest.raises(TypeError):
        M.index()[12345] = 0  # type: ignore[index]


@pytest.mark.parametrize("lazy", [False, True])
def test_a_fused_maps_kept_index_is_what_a_new_one_would_be(lazy):
    """fuse hands its result the index it extends from F's (F's entries, then M's new
    ones): equal to one built from the fused ids, and still renewed when they change."""
    rng = np.random.default_rng(5)
    pts, kinds = sighting_scene(rng, 12, entries.sighting_id(2, 3, 1))
    s = entries.sighting_id(2, 3, 1)
    Ma, _ = make_map(rng, 1, np.zeros(2), [2, 2, 0], {e: pts[e] for e in [1, 2, 3, 4, s]}, kinds)
    Mb, _ = make_map(
        rng, 2, np.ones(2), [9, 9, 0], {e: pts[e] for e in [3, 4, 5, 6, 7, 8, s]}, kinds
    )
    G, _ = fuse(Ma, Mb, lazy=lazy)
    assert "_index" in G.__dict__  # kept from the fusion, not built on first use

    def fresh(M):
        return {int(e): i for i, e in enumerate(np.asarray(M.ids).tolist())}

    assert dict(G.index()) == fresh(G) and len(G.index()) == G.m == Ma.m + 5
    G.ids[-1] = 12345  # changed in place: indexed anew
    assert G.index()[12345] == G.m - 1 and dict(G.index()) == fresh(G)


def test_choose_anchor_is_the_per_entry_rule():
    """choose_anchor against its rule written entry by entry: among the entries both maps
    hold with one allowed kind, the least (kind priority, trace of both 2 x 2 blocks by
    np.trace, id); None without one. Random maps, ties of the spread included."""
    from maslam_robot.fusion import ANCHOR_KINDS, choose_anchor

    priority = {entries.ORIGIN: 0, entries.SIGHTING: 1, entries.UNIQUE_LANDMARK: 2}

    def rule(F, M, allowed):
        best = None
        fi = {int(e): i for i, e in enumerate(F.ids)}
        for j, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
            i = fi.get(e)
            if i is None or k not in allowed or int(F.kinds[i]) != k:
                continue
            sf, sm = entries.entry_slice(i), entries.entry_slice(j)
            key = (priority[k], float(np.trace(F.P[sf, sf]) + np.trace(M.P[sm, sm])), e)
            if best is None or key < best[0]:
                best = (key, e, k)
        return None if best is None else (best[1], best[2])

    rng = np.random.default_rng(11)
    kinds_of = {}
    found = 0
    for trial in range(300):
        m = int(rng.integers(1, 30))
        pool = rng.choice(np.arange(1, 60), size=m, replace=False)
        maps = []
        for _ in range(2):
            ids = rng.choice(pool, size=int(rng.integers(1, m + 1)), replace=False)
            ks = [kinds_of.setdefault(int(e), int(rng.choice([0, 1, 2, 3]))) for e in ids]
            n = 3 + 2 * len(ids)
            A = rng.normal(size=(n, n))
            P = A @ A.T if trial % 3 else np.eye(n)  # identity: every spread ties
            kinds = [entries.ORIGIN, entries.SIGHTING, entries.UNIQUE_LANDMARK, entries.LANDMARK]
            M = GaussianMap(1, 0, np.zeros(n), P, ids, [kinds[k] for k in ks])  # (unchecked)
            maps.append(M)
        F, M = maps
        for allowed in (ANCHOR_KINDS, (entries.SIGHTING,), ()):
            got = choose_anchor(F, M, allowed)
            assert got == rule(F, M, allowed)
            found += got is not None
    assert found > 100


def test_symmetrised_is_the_mean_of_a_matrix_and_its_transpose_bit_for_bit():
    from maslam_robot.fusion import _symmetrised

    rng = np.random.default_rng(5)
    for n in (1, 2, 7, 40):
        P = rng.normal(size=(n, n))
        S = _symmetrised(P)
        assert np.array_equal(S, 0.5 * (P + P.T))
        assert np.array_equal(S, S.T)
        assert not np.shares_memory(S, P)
