"""Mutation-testing kills for maslam_robot.fusion (tools/mutation.py, docs/mutation.md).

References: generalised least squares written out here (the exact fused estimate, no
prior on the translation), invariances the exact fusion must have (scaling every
covariance by a constant scales the fused covariance and leaves the mean; a constraint
both maps already satisfy exactly changes nothing), the byte sizes numpy reports for
the arrays a map sends, and the rules of validate_map's docstring.
"""

import copy
import pickle
import signal
from contextlib import contextmanager

import numpy as np
import pytest

from maslam_robot import entries, fusion
from maslam_robot.fusion import (
    GaussianMap,
    IncrementalFusion,
    MapError,
    _block_diag,
    _columns,
    choose_anchor,
    fuse,
    fuse_all,
    how_learned,
    validate_map,
)

LM, ULM, ORIGIN, SIGHT = (
    entries.LANDMARK,
    entries.UNIQUE_LANDMARK,
    entries.ORIGIN,
    entries.SIGHTING,
)
S12 = entries.sighting_id(2, 7, 1)  # robot 2 seen by robot 1 in round 7
S12B = entries.sighting_id(2, 9, 1)


def spd(rng, n, scale):
    A = rng.standard_normal((n, n)) * scale
    return A @ A.T + scale**2 * np.eye(n)


def robot_map(rng, rid, start, points, kinds, version=5, scale=0.05):
    """Robot rid's map of world points (its origin exact), noisy, random full P."""
    ids = [entries.origin_id(rid)] + list(points)
    ks = [ORIGIN] + [kinds[e] for e in points]
    n = 3 + 2 * len(ids)
    x = np.zeros(n)
    x[:3] = [1.0, 0.5, 0.2]
    for i, e in enumerate(points, start=1):
        x[3 + 2 * i : 5 + 2 * i] = np.asarray(points[e]) - start
    free = [0, 1, 2] + list(range(5, n))
    P = np.zeros((n, n))
    P[np.ix_(free, free)] = spd(rng, len(free), scale)
    x[free] += np.linalg.cholesky(P[np.ix_(free, free)]) @ rng.standard_normal(len(free))
    shapes = np.zeros((len(ids), 3))
    shapes[1:, 0] = 0.1 * np.arange(1, len(ids))
    return GaussianMap(rid, version, x, P, ids, ks, shapes)


def scene(seed=0, anchor=S12, anchor_kind=SIGHT, shared=(1, 2, 3), own_only=(4,), new=(5, 6)):
    rng = np.random.default_rng(seed)
    pts = {e: rng.uniform(0, 20, 2) for e in set(shared) | set(own_only) | set(new)}
    pts[anchor] = rng.uniform(0, 20, 2)
    kinds = {e: LM for e in pts}
    kinds[anchor] = anchor_kind
    a_pts = {e: pts[e] for e in [*shared, *own_only, anchor]}
    b_pts = {e: pts[e] for e in [anchor, *shared, *new]}
    F = robot_map(rng, 1, np.array([1.0, 2.0]), a_pts, kinds)
    M = robot_map(rng, 2, np.array([15.0, 3.0]), b_pts, kinds, version=8)
    return F, M


def gls(F, M):
    """Exact fused mean and covariance: unknowns = F's pose, every entry in a's frame
    (b's origin among them); F observes its entries, M observes y_e = e^a - O_b."""
    ids = [e for e in F.ids.tolist()] + [e for e in M.ids.tolist() if e not in F.index()]
    col = {e: 3 + 2 * k for k, e in enumerate(ids)}
    nth = 3 + 2 * len(ids)
    blocks = []
    for Mp, own in ((F, True), (M, False)):
        keep, G_rows = [], []
        if own:
            keep += [0, 1, 2]
            g = np.zeros((3, nth))
            g[:, :3] = np.eye(3)
            G_rows.append(g)
        for i, e in enumerate(Mp.ids.tolist()):
            if e == entries.origin_id(Mp.robot_id):
                continue
            keep += [3 + 2 * i, 4 + 2 * i]
            g = np.zeros((2, nth))
            g[:, col[e] : col[e] + 2] = np.eye(2)
            if not own:
                t = col[entries.origin_id(Mp.robot_id)]
                g[:, t : t + 2] -= np.eye(2)
            G_rows.append(g)
        G = np.vstack(G_rows)
        W = np.linalg.inv(Mp.P[np.ix_(keep, keep)])
        blocks.append((G, W, Mp.x[keep]))
    info = sum(G.T @ W @ G for G, W, _ in blocks)
    vec = sum(G.T @ W @ y for G, W, y in blocks)
    # the own origin is exact: fix it at 0 (drop its columns)
    o = col[entries.origin_id(F.robot_id)]
    free = [c for c in range(nth) if c not in (o, o + 1)]
    cov = np.zeros((nth, nth))
    cov[np.ix_(free, free)] = np.linalg.inv(info[np.ix_(free, free)])
    return cov @ vec, cov, ids


def assert_equals_gls(fused, F, M, rtol=1e-7):
    x, P, ids = gls(F, M)
    assert fused.ids.tolist() == ids
    np.testing.assert_allclose(fused.x, x, rtol=rtol, atol=1e-9)
    np.testing.assert_allclose(fused.P, P, rtol=rtol, atol=1e-12)


@contextmanager
def time_limit(seconds):
    """Fail (not hang) if the body runs longer than ``seconds``."""

    def alarm(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


# ---------------------------------------------------------------- fuse
def test_fuse_equals_gls_and_keeps_frame_version_shapes():
    F, M = scene()
    fused, anchor = fuse(F, M)
    assert anchor == S12
    assert_equals_gls(fused, F, M)
    assert fused.robot_id == F.robot_id and fused.version == F.version
    new = [j for j, e in enumerate(M.ids.tolist()) if e not in F.index()]
    np.testing.assert_array_equal(fused.shapes, np.vstack([F.shapes, M.shapes[new]]))
    np.testing.assert_array_equal(fused.kinds, np.concatenate([F.kinds, M.kinds[new]]))


@pytest.mark.parametrize("lam", [1e-14, 1e-6, 1e6])
def test_fuse_is_scale_invariant(lam):
    """All covariances times lam: the same fused mean, the fused covariance times lam."""
    F, M = scene(seed=2)
    ref, _ = fuse(F, M)
    Fs, Ms = F.copy(), M.copy()
    Fs.P, Ms.P = F.P * lam, M.P * lam
    scaled, _ = fuse(Fs, Ms)
    np.testing.assert_allclose(scaled.x, ref.x, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(scaled.P / lam, ref.P, rtol=1e-6, atol=1e-12)


def duplicate_entry(Mp, src, new_id):
    """Mp with an extra entry new_id that is exactly entry src (same rows of P)."""
    i = Mp.index()[src]
    s = [3 + 2 * i, 4 + 2 * i]
    n = Mp.n
    T = np.zeros((n + 2, n))
    T[:n, :n] = np.eye(n)
    T[n:, s] = np.eye(2)
    kinds = np.concatenate([Mp.kinds, [Mp.kinds[i]]])
    shapes = np.vstack([Mp.shapes, Mp.shapes[i]])
    return GaussianMap(
        Mp.robot_id, Mp.version, T @ Mp.x, T @ Mp.P @ T.T, [*Mp.ids, new_id], kinds, shapes
    )


@pytest.mark.parametrize("lam", [1.0, 1e4])
def test_a_constraint_both_maps_already_satisfy_changes_nothing(lam):
    """A second sighting that is an exact copy of the first in both maps: its constraint
    has zero variance and carries nothing; the result is the fusion without it."""
    F, M = scene(seed=3, shared=(1, 2, 3, 7, 8))
    F.P, M.P = F.P * lam, M.P * lam
    ref, _ = fuse(F, M)
    F2, M2 = duplicate_entry(F, S12, S12B), duplicate_entry(M, S12, S12B)
    fused, _ = fuse(F2, M2)
    keep = [fused.index()[e] for e in ref.ids.tolist()]
    cols = [0, 1, 2] + [c for i in keep for c in (3 + 2 * i, 4 + 2 * i)]
    np.testing.assert_allclose(fused.x[cols], ref.x, rtol=1e-6, atol=1e-7 * lam**0.5)
    np.testing.assert_allclose(fused.P[np.ix_(cols, cols)], ref.P, rtol=1e-6, atol=1e-9 * lam)
    assert np.all(np.isfinite(fused.P))


def test_fuse_respects_anchor_kinds():
    F, M = scene(anchor=100, anchor_kind=ULM)
    assert fuse(F, M, anchor_kinds=(SIGHT,)) is None
    assert fuse(F, M, anchor_kinds=(ULM,))[1] == 100
    with time_limit(10):
        fused, anchors = fuse_all(F, [M], anchor_kinds=(SIGHT,))
    assert anchors == {} and fused.ids.tolist() == F.ids.tolist()
    with time_limit(10):
        fused, anchors = fuse_all(F, [M], anchor_kinds=(ULM,))
    assert anchors == {2: 100}


def test_fuse_refuses_an_entry_of_two_kinds():
    F, M = scene()
    k = M.kinds.copy()
    k[M.index()[2]] = ULM  # landmark 2 is plain in F, unique in M
    M.kinds = k
    with pytest.raises(MapError, match="entry 2 is a landmark here but a unique_landmark"):
        fuse(F, M)


def test_fuse_all_leaves_out_a_map_that_never_anchors():
    F, M = scene()
    rng = np.random.default_rng(9)
    lonely = robot_map(rng, 3, np.zeros(2), {200: (1.0, 1.0)}, {200: LM})
    with time_limit(10):
        fused, anchors = fuse_all(F, [lonely, M])
    assert anchors == {2: S12}
    assert entries.origin_id(3) not in fused.index()
    assert_equals_gls(fused, F, M)


# ---------------------------------------------------------------- anchors
def _spread(Mp, e):
    i = Mp.index()[e]
    s = slice(3 + 2 * i, 5 + 2 * i)
    return float(np.trace(Mp.P[s, s]))


def test_choose_anchor_prefers_kind_then_smallest_spread():
    rng = np.random.default_rng(4)
    pts = {S12: (3.0, 3.0), S12B: (5.0, 5.0), 100: (8.0, 1.0)}
    kinds = {S12: SIGHT, S12B: SIGHT, 100: ULM}
    F = robot_map(rng, 1, np.zeros(2), pts, kinds)
    M = robot_map(rng, 2, np.ones(2), pts, kinds)
    for vague in (S12, S12B):
        # vague: very uncertain in M: the sum of the two spreads decides against it (their
        # difference, F's minus M's, would pick it)
        M2 = M.copy()
        j = M2.index()[vague]
        M2.P[3 + 2 * j : 5 + 2 * j, 3 + 2 * j : 5 + 2 * j] += 4.0 * np.eye(2)
        sharp = S12B if vague == S12 else S12
        assert _spread(F, sharp) + _spread(M2, sharp) < _spread(F, vague) + _spread(M2, vague)
        assert _spread(F, sharp) - _spread(M2, sharp) > _spread(F, vague) - _spread(M2, vague)
        assert choose_anchor(F, M2) == (sharp, SIGHT)
    assert choose_anchor(F, M, allowed=(ULM,)) == (100, ULM)


def test_how_learned_names_the_three_ways():
    F, _ = scene()
    assert how_learned(S12, F) == "sight"
    own = F.copy()
    assert how_learned(entries.origin_id(1), own) == "relay"  # an origin entry we hold
    assert how_learned(1, own) == "relay"  # a plain landmark
    assert how_learned(12345, own) == "relay"  # not ours at all
    k = own.kinds.copy()
    k[own.index()[1]] = ULM
    own.kinds = k
    assert how_learned(1, own) == "landmark"


# ---------------------------------------------------------------- GaussianMap
def test_gaussian_map_normalises_its_arrays():
    n = entries.state_dim(2)
    M = GaussianMap(
        1,
        0,
        [0, 0, 0, 0, 0, 1, 2],
        np.eye(n, dtype=int),
        np.array([[-1.0], [5.0]]),
        [ORIGIN, LM],
        [[0, 0, 0], [1, 0, 0]],
    )
    assert M.x.dtype == float and M.P.dtype == float and M.shapes.dtype == float
    assert M.ids.dtype == np.int64 and M.ids.shape == (2,)
    assert M.kinds.dtype == np.uint8 and M.kinds.shape == (2,)
    K = GaussianMap(1, 0, np.zeros(n), np.zeros((n, n)), [-1, 5], np.array([[2], [0]]))
    assert K.kinds.shape == (2,) and K.shapes.shape == (2, 3)


def test_point_block_copy_and_payload_bytes():
    F, _ = scene()
    for e in F.ids.tolist():
        i = F.index()[e]
        s = slice(3 + 2 * i, 5 + 2 * i)
        np.testing.assert_array_equal(F.point(e), F.x[s])
        np.testing.assert_array_equal(F.block(e), F.P[s, s])
    c = F.copy()
    np.testing.assert_array_equal(c.shapes, F.shapes)
    assert c.shapes is not F.shapes and c.shapes.any()
    # the arrays on the wire (x, P float64; ids int64; kinds uint8; shapes float64 (m, 3))
    # plus robot_id and version (8 bytes each)
    wire = F.x.nbytes + F.P.nbytes + F.ids.nbytes + F.kinds.nbytes + F.shapes.nbytes + 16
    assert F.payload_bytes() == wire
    small = GaussianMap(1, 0, np.zeros(5), np.zeros((5, 5)), [-1], [ORIGIN])
    assert small.payload_bytes() == 5 * 8 + 25 * 8 + 8 + 1 + 24 + 16


# ---------------------------------------------------------------- validate_map
def good_map(scale=1.0):
    F, _ = scene()
    G = F.copy()
    G.P = F.P * scale
    return G


def test_validate_map_accepts_a_good_one():
    validate_map(good_map())


def _with(M, **changes):
    N = M.copy()
    for k, v in changes.items():
        setattr(N, k, v)
    return N


def test_validate_map_shape_rules():
    M = good_map()
    with pytest.raises(MapError, match=r"covariance is \(2, 2\)"):
        validate_map(_with(M, P=np.eye(2)))
    with pytest.raises(MapError, match="lengths differ"):
        validate_map(_with(M, kinds=M.kinds[:-1]))
    with pytest.raises(MapError, match="lengths differ"):
        validate_map(_with(M, shapes=M.shapes[:-1]))
    with pytest.raises(MapError, match="duplicate entry ids"):
        ids = M.ids.copy()
        ids[-1] = ids[-2]
        validate_map(_with(M, ids=ids))


@pytest.mark.parametrize("kind, eid", [(7, -300), (7, 300), (4, -300)])
def test_validate_map_unknown_kind(kind, eid):
    M = good_map()
    ids, kinds = M.ids.copy(), M.kinds.copy()
    ids[-1], kinds[-1] = eid, kind
    with pytest.raises(MapError, match="unknown entry kind"):
        validate_map(_with(M, ids=ids, kinds=kinds))


@pytest.mark.parametrize(
    "kind, eid, reason",
    [
        (LM, 0, "landmark id 0 must be > 0"),
        (ULM, 0, "> 0"),
        (SIGHT, 0, "sighting id 0 must be < 0"),
        (ORIGIN, 0, "origin id 0"),
        (ORIGIN, 5, "origin id 5 must be < 0"),
    ],
)
def test_validate_map_id_signs(kind, eid, reason):
    M = good_map()
    ids, kinds = M.ids.copy(), M.kinds.copy()
    i = M.index()[4]
    ids[i], kinds[i] = eid, kind
    with pytest.raises(MapError, match=reason):
        validate_map(_with(M, ids=ids, kinds=kinds))


def test_validate_map_missing_own_origin():
    M = good_map()
    M.robot_id = 3
    with pytest.raises(MapError, match="lacks its own origin entry -3"):
        validate_map(M)


def test_validate_map_refuses_absurd_magnitudes():
    M = good_map(scale=1e152)
    with pytest.raises(MapError, match="magnitude"):
        validate_map(M)


def asym(M, eps):
    P = M.P.copy()
    P[0, 1] += eps
    return _with(M, P=P)


def shift_min_eigenvalue(M, target):
    """M with P = P - (w_min - target) v v^T: its smallest eigenvalue becomes target."""
    w, V = np.linalg.eigh(M.P)
    v = V[:, 0]
    return _with(M, P=M.P + (target - w[0]) * np.outer(v, v))


def test_validate_map_tolerances_are_relative_with_floor_one():
    small = good_map(scale=1e-3)  # max|P| < 1: tolerance 1e-9 absolute
    big = good_map(scale=1e4)  # max|P| ~ 1e2: tolerance 1e-9 * max|P|
    big_scale = float(np.abs(big.P).max())
    assert big_scale > 10.0 and float(np.abs(small.P).max()) < 1.0
    validate_map(asym(big, 1e-9 * big_scale * 0.1))
    with pytest.raises(MapError, match="not symmetric"):
        validate_map(asym(small, 1.5e-9))
    with pytest.raises(MapError, match="not symmetric"):
        validate_map(asym(big, 1e-9 * big_scale * 2.0))
    validate_map(shift_min_eigenvalue(big, -0.1e-9 * big_scale))
    validate_map(shift_min_eigenvalue(small, -0.5e-9))
    with pytest.raises(MapError, match="not positive semi-definite"):
        validate_map(shift_min_eigenvalue(small, -2e-9))
    with pytest.raises(MapError, match="not positive semi-definite"):
        validate_map(shift_min_eigenvalue(big, -3e-9 * big_scale))


# ---------------------------------------------------------------- helpers
def test_columns_of_no_points_index_nothing():
    """No starts: no columns, still an integer index (it indexes states)."""
    cols = _columns([])
    assert cols.shape == (0,) and cols.dtype.kind == "i"
    assert np.arange(5.0)[cols].shape == (0,)
    np.testing.assert_array_equal(_columns([3, 7]), [3, 4, 7, 8])


def test_block_diag_places_every_block_on_the_diagonal():
    A, B, C = np.full((2, 2), 1.0), np.full((1, 1), 2.0), np.full((3, 3), 3.0)
    ref = np.zeros((6, 6))
    ref[0:2, 0:2], ref[2:3, 2:3], ref[3:6, 3:6] = A, B, C
    np.testing.assert_array_equal(_block_diag([A, B, C]), ref)


# ---------------------------------------------------------------- IncrementalFusion
A13 = entries.sighting_id(3, 1, 1)  # robot 3 seen by robot 1: ties our map to 3's
A23 = entries.sighting_id(3, 2, 2)  # robot 3 seen by robot 2: ties 2's map to 3's
# who knows what: plain landmarks (1..9: common ones are constraints), sightings and
# unique landmarks (100..): 1 ties to 3 (A13) and to 4 (100); 2 only to 3 (A23), so it
# joins in fuse_all's second pass; 4 - 5 - 7 a chain of unique landmarks; 6 - 8 tied to
# each other only; 9 to nobody.
WORLD = {
    1: (1, 2, A13, 100),
    2: (3, 4, A23),
    3: (2, 5, A13, A23),
    4: (6, 100, 101),
    5: (7, 101, 102),
    7: (8, 102, 1),
    6: (9, 200),
    8: (200, 3),
    9: (4,),
}
WORLD_KINDS = {e: LM for e in range(1, 10)} | {A13: SIGHT, A23: SIGHT}
WORLD_KINDS |= {e: ULM for e in (100, 101, 102, 200)}


def world_maps(seed=0, robots=tuple(WORLD), version=5):
    """Each robot's own-sensor map of WORLD; shapes that tell the maps apart."""
    rng = np.random.default_rng(seed)
    pts = {e: rng.uniform(0, 20, 2) for e in WORLD_KINDS}
    maps = {}
    for rid in robots:
        start = rng.uniform(0, 20, 2)
        M = robot_map(rng, rid, start, {e: pts[e] for e in WORLD[rid]}, WORLD_KINDS, version + rid)
        M.shapes[:, 1] = rid
        M.shapes[:, 2] = np.arange(M.m)
        maps[rid] = M
    return maps


def assert_same_map(got, ref, rtol=1e-7):
    """The same map: frame, version, entries in order, kinds, shapes; x, P to rounding."""
    assert got.robot_id == ref.robot_id and got.version == ref.version
    assert got.ids.tolist() == ref.ids.tolist()
    np.testing.assert_array_equal(got.kinds, ref.kinds)
    np.testing.assert_array_equal(got.shapes, ref.shapes)
    np.testing.assert_allclose(got.x, ref.x, rtol=rtol, atol=1e-9)
    np.testing.assert_allclose(got.P, ref.P, rtol=rtol, atol=1e-12)


def others_of(maps, rids):
    return [maps[r] for r in rids]


HELD = (2, 3, 4, 5, 7, 6, 8, 9)


@pytest.mark.parametrize(
    "held",
    [
        HELD,
        tuple(reversed(HELD)),  # given in any order: fuse_all's order is by robot id
        (3,),  # one chain, nothing to reorder
        (3, 4, 5, 7),  # two chains, joined in fuse_all's order already
        (9, 6, 8),  # nothing ties to us
        (7, 2, 5, 3),  # 7 and 5 tie to us only through 4, which is not held
    ],
)
def test_incremental_equals_fuse_all(held):
    maps = world_maps(seed=1)
    own, others = maps[1], others_of(maps, held)
    with time_limit(20):
        ref, _ = fuse_all(own, others)
        got = IncrementalFusion().fused(own, others)
    assert_same_map(got, ref)
    if held == HELD:  # the check of the reference itself: everything but 6, 8, 9
        missing = {entries.origin_id(r) for r in (6, 8, 9)} | {9, 200}
        assert missing.isdisjoint(ref.ids.tolist())
        assert set(ref.ids.tolist()) == set().union(*(WORLD[r] for r in WORLD)) - missing | {
            entries.origin_id(r) for r in (1, 2, 3, 4, 5, 7)
        }


def test_incremental_follows_replacements_with_the_documented_costs():
    """Kept chains: a new own map costs one fuse per component that shares an anchor with
    what is fused (the component that never anchors is not handed to fuse, in no pass);
    a replaced held map the steps of its chain from its own on. The result is always
    fuse_all's."""
    maps = world_maps(seed=2)
    later = world_maps(seed=3)  # other snapshots of the same robots
    own = maps[1]
    held = dict((r, maps[r]) for r in HELD if r != 9)
    inc = IncrementalFusion()
    assert inc.fuse_calls == 0
    # components [2, 3], [4, 5, 7], [6, 8]: two join us; [6, 8] shares no anchor with us
    own_level = 2
    steps = [
        (None, None, 1 + 2 + 1 + own_level),  # every chain, then our map
        (None, None, own_level),  # the same held maps
        (1, later[1], own_level),  # a new own map
        (7, later[7], 1 + own_level),  # last step of [4, 5, 7]
        (5, later[5], 2 + own_level),  # its middle step: 5, then 7 again
        (4, later[4], 2 + own_level),  # its first: the chain again
        (3, later[3], 1 + own_level),  # last of [2, 3]
        (8, later[8], 1 + own_level),  # [6, 8]: never joins us, still kept fused
        (2, "drop", own_level),  # [3] alone now: nothing to fuse in its chain
        (2, later[2], 1 + own_level),  # [2, 3] again, from its first step
    ]
    for rid, new, cost in steps:
        if rid == 1:
            own = new
        elif new == "drop":
            del held[rid]
        elif rid is not None:
            held[rid] = new
        others = list(held.values())
        before = inc.fuse_calls
        with time_limit(20):
            got = inc.fused(own, others)
            ref, _ = fuse_all(own, others)
        assert inc.fuse_calls - before == cost, (rid, inc.fuse_calls - before, cost)
        assert_same_map(got, ref)


def test_incremental_chain_is_from_its_lowest_numbered_map():
    """Held maps given in any order: the chain starts at 4 (fuse_all's order), so a new
    map 7, its last step, costs one chain fuse (from 7, it would cost the whole chain)."""
    maps = world_maps(seed=4)
    later = world_maps(seed=5)
    inc = IncrementalFusion()
    inc.fused(maps[1], [maps[7], maps[5], maps[4]])
    before = inc.fuse_calls
    got = inc.fused(maps[1], [later[7], maps[5], maps[4]])
    assert inc.fuse_calls - before == 1 + 1
    ref, _ = fuse_all(maps[1], [later[7], maps[5], maps[4]])
    assert_same_map(got, ref)


def test_incremental_keeps_anchor_sets_of_held_maps(monkeypatch):
    """:func:`_anchor_entries` of a held map is computed once while it is held; ours,
    which changes every turn, once per call."""
    calls = []
    real = fusion._anchor_entries

    def counting(M, kinds):
        calls.append(M.robot_id)
        return real(M, kinds)

    monkeypatch.setattr(fusion, "_anchor_entries", counting)
    maps = world_maps(seed=6)
    later = world_maps(seed=7)
    held = [maps[r] for r in HELD]
    inc = IncrementalFusion()
    inc.fused(maps[1], held)
    assert sorted(calls) == sorted([1, *HELD])
    calls.clear()
    inc.fused(later[1], held)
    assert calls == [1]
    calls.clear()
    held[HELD.index(5)] = later[5]
    inc.fused(maps[1], held)
    assert sorted(calls) == [1, 5]
    calls.clear()
    inc.fused(maps[1], held)
    assert calls == [1]


def test_incremental_respects_anchor_kinds():
    """Sightings only: the chain of unique landmarks ties nothing, as in fuse_all."""
    maps = world_maps(seed=8)
    kinds = (ORIGIN, SIGHT)
    others = others_of(maps, HELD)
    with time_limit(20):
        ref, anchors = fuse_all(maps[1], others, anchor_kinds=kinds)
        got = IncrementalFusion(anchor_kinds=kinds).fused(maps[1], others)
    assert set(anchors) == {2, 3}
    assert_same_map(got, ref)
    only_ulm = [maps[4]]  # 4 ties to us by unique landmark 100 only
    got = IncrementalFusion(anchor_kinds=kinds).fused(maps[1], only_ulm)
    assert_same_map(got, maps[1])


@pytest.mark.parametrize(
    "clone", [copy.copy, copy.deepcopy, lambda f: pickle.loads(pickle.dumps(f))]
)
def test_incremental_copy_or_pickle_starts_empty(clone):
    """A copy or a pickle keeps the anchor kinds and nothing else: it fuses everything
    again on first use, the same fuse calls, bit for bit the same map."""
    maps = world_maps(seed=9)
    kinds = (ORIGIN, SIGHT)
    others = others_of(maps, HELD)
    inc = IncrementalFusion(anchor_kinds=kinds)
    inc.fused(maps[1], others)
    c = clone(inc)
    assert c.anchor_kinds == kinds and c.fuse_calls == 0
    fresh = IncrementalFusion(anchor_kinds=kinds)
    with time_limit(20):
        got, want = c.fused(maps[1], others), fresh.fused(maps[1], others)
    assert c.fuse_calls == fresh.fuse_calls
    np.testing.assert_array_equal(got.x, want.x)
    np.testing.assert_array_equal(got.P, want.P)
    assert got.ids.tolist() == want.ids.tolist()
    ref, _ = fuse_all(maps[1], others, anchor_kinds=kinds)
    assert_same_map(got, ref)


def test_of_two_entries_of_two_kinds_the_first_in_the_other_map_is_named():
    F, M = scene()
    f_index = F.index()
    common = [j for j, e in enumerate(M.ids.tolist()) if e in f_index and e > 0]
    assert len(common) >= 2
    k = M.kinds.copy()
    k[common[-1]] = k[common[0]] = ULM  # both plain in F, unique in M
    M.kinds = k
    first = int(M.ids[common[0]])
    with pytest.raises(MapError, match=f"^entry {first} is a landmark here but a unique_landmark"):
        fuse(F, M)
