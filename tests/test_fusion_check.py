"""Every fusion checked before it is applied (issue 12): the residual's chi-square test and
the anchors' pairwise consistency (PCM).

The residual is checked against a dense construction of d and P_dd from the definitions
and, by sampling consistent maps, against chi-square quantiles; the consistency graph
against a per-pair solve; the maximum clique against an exhaustive search; a refusal
against the fusion without the refused map, bit for bit.
"""

from __future__ import annotations

import contextlib
import itertools

import numpy as np
import pytest
from scipy.stats import binom, chi2, kstest

from test_fusion import compare, gls_reference, make_map, sighting_scene

from maslam_robot import entries
from maslam_robot.fusion import IncrementalFusion, fuse
from maslam_robot.fusion_check import (
    BIAS_PROBABILITY,
    FusionCheck,
    chi2_tail,
    FusionRefused,
    maximum_clique,
    maximum_cliques,
    measured_by_robot,
    pairwise_consistency,
    residual_nis,
)

SID = entries.sighting_id(2, 3, 1)
STARTS = {1: np.array([0.0, 0.0]), 2: np.array([12.0, 4.0])}


def scene_maps(rng, pts, kinds, a_ids, b_ids):
    Ma, _ = make_map(rng, 1, STARTS[1], [2, 2, 0], {e: pts[e] for e in a_ids}, kinds)
    Mb, _ = make_map(rng, 2, STARTS[2], [9, 9, 0], {e: pts[e] for e in b_ids}, kinds)
    return Ma, Mb


def dense_residual(F, M, c0):
    """d and P_dd from their definitions: d_c = (F_c - F_c0) - (y_c - y_c0) for every
    common entry c != c0, J_D applied to blockdiag(P_F, P_M) as a dense matrix."""
    fi, mi = F.index(), M.index()
    common = [e for e in M.ids.tolist() if e in fi and e != c0]
    nF, nM = F.n, M.n
    J = np.zeros((2 * len(common), nF + nM))
    for r, e in enumerate(common):
        rows = slice(2 * r, 2 * r + 2)
        for idx, sign, off in ((fi, 1, 0), (mi, -1, nF)):
            J[rows, off + entries.entry_start(idx[e]) : off + entries.entry_start(idx[e]) + 2] += (
                sign * np.eye(2)
            )
            s0 = off + entries.entry_start(idx[c0])
            J[rows, s0 : s0 + 2] -= sign * np.eye(2)
    Z = np.concatenate([F.x, M.x])
    P = np.zeros((nF + nM, nF + nM))
    P[:nF, :nF], P[nF:, nF:] = F.P, M.P
    return J @ Z, J @ P @ J.T


def test_residual_equals_its_definition_and_is_chi_square():
    """Consistent maps: fuse's residual NIS equals d^T P_dd^-1 d built densely, and over
    1,000 draws it follows chi2(4) (two common landmarks besides the anchor): KS test,
    and a check at probability 0.9 refuses a binomially plausible tenth."""
    rng = np.random.default_rng(11)
    pts, kinds = sighting_scene(rng, 6, SID)
    seen = []
    check = FusionCheck(probability=0.9, pcm_probability=0.9)
    refused = 0
    for k in range(1000):
        Ma, Mb = scene_maps(rng, pts, kinds, [1, 2, 3, 4, SID], [3, 4, 5, 6, SID])

        def record(F, M, c0, d, factor):
            seen.append(residual_nis(d, factor))
            if k < 20:
                d_ref, P_ref = dense_residual(F, M, c0)
                np.testing.assert_allclose(d, d_ref, atol=1e-12)
                nis_ref = float(d_ref @ np.linalg.solve(P_ref, d_ref))
                assert seen[-1][0] == pytest.approx(nis_ref, rel=1e-9)

        fuse(Ma, Mb, check=record)
        try:
            fuse(Ma, Mb, check=check)
        except FusionRefused:
            refused += 1
    nis = np.array([v for v, _ in seen])
    assert {r for _, r in seen} == {4}
    assert kstest(nis, chi2(4).cdf).pvalue > 1e-3
    lo, hi = binom.ppf([0.0005, 0.9995], 1000, 0.1)
    assert lo <= refused <= hi
    assert check.count() == 1  # every draw is robot 2's version 5: refused once, counted once


@pytest.mark.parametrize("seed", range(20))
def test_maximum_clique_equals_exhaustive_search(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 10))
    ok = rng.random((n, n)) < rng.uniform(0.3, 0.9)
    ok = ok & ok.T
    np.fill_diagonal(ok, True)
    got = maximum_clique(ok)
    assert all(ok[i, j] for i in got for j in got)
    best = max(
        (
            len(c)
            for r in range(n + 1)
            for c in itertools.combinations(range(n), r)
            if all(ok[i, j] for i in c for j in c)
        ),
        default=0,
    )
    assert len(got) == best


def test_pairwise_consistency_equals_a_per_pair_solve():
    rng = np.random.default_rng(3)
    s = 7
    A = rng.normal(size=(2 * s, 2 * s))
    C = A @ A.T * 0.01 + 1e-4 * np.eye(2 * s)
    t = rng.normal(size=(s, 2)) * 0.15
    t[5] += 3.0  # an outlier
    ok = pairwise_consistency(t, C, 0.99)
    q = chi2.ppf(0.99, 2)
    for i, j in itertools.combinations(range(s), 2):
        H = np.zeros((2, 2 * s))
        H[:, 2 * i : 2 * i + 2], H[:, 2 * j : 2 * j + 2] = np.eye(2), -np.eye(2)
        e = t[i] - t[j]
        assert ok[i, j] == (e @ np.linalg.solve(H @ C @ H.T, e) <= q)
    assert not ok[5].sum() == s  # the outlier is inconsistent with someone


def two_fiducials_scene(rng, shift):
    """Robots 1 and 2 share a sighting and a unique landmark (code 100); in robot 2's map
    the post with code 100 is ``shift`` metres from the one robot 1 saw."""
    pts, kinds = sighting_scene(rng, 6, SID)
    pts[100] = np.array([6.0, 7.0])
    kinds[100] = entries.UNIQUE_LANDMARK
    Ma, Mb = scene_maps(rng, pts, kinds, [1, 2, 3, 100, SID], [3, 5, 6, 100, SID])
    i = Mb.index()[100]
    Mb.x[entries.entry_slice(i)] += shift
    return Ma, Mb


def test_a_refused_fusion_changes_nothing_and_is_counted_once():
    rng = np.random.default_rng(8)
    Ma, Mb = two_fiducials_scene(rng, np.array([8.0, -3.0]))
    check = FusionCheck()
    fusion = IncrementalFusion(check=check)
    for _ in range(3):  # fused again and again: refused, counted once
        F = fusion.fused(Ma, [Mb])
        for name in ("x", "P", "ids", "kinds", "shapes"):
            np.testing.assert_array_equal(getattr(F, name), getattr(Ma, name))
    assert check.count() == 1
    assert "PCM" in check.reasons()[0] and "robot 2" in check.reasons()[0]


def test_honest_maps_fuse_as_without_the_check_bit_for_bit():
    rng = np.random.default_rng(9)
    Ma, Mb = two_fiducials_scene(rng, np.zeros(2))
    check = FusionCheck()
    F1 = IncrementalFusion(check=check).fused(Ma, [Mb])
    F0 = IncrementalFusion().fused(Ma, [Mb])
    for name in ("x", "P", "ids", "kinds", "shapes"):
        np.testing.assert_array_equal(getattr(F1, name), getattr(F0, name))
    assert check.count() == 0 and 0.0 < check.worst <= 1.0


@pytest.mark.parametrize("seed", range(20))
def test_maximum_cliques_equal_exhaustive_search(seed):
    """Every largest clique, none missed, none twice: against all subsets."""
    rng = np.random.default_rng(100 + seed)
    n = int(rng.integers(1, 10))
    ok = rng.random((n, n)) < rng.uniform(0.3, 0.9)
    ok = ok & ok.T
    np.fill_diagonal(ok, True)
    cliques = [
        list(c)
        for r in range(n + 1)
        for c in itertools.combinations(range(n), r)
        if all(ok[i, j] for i in c for j in c)
    ]
    best = max(len(c) for c in cliques)
    assert maximum_cliques(ok) == sorted(c for c in cliques if len(c) == best)


def fiducials_scene(rng, shifts: dict):
    """Robots 1 and 2 share a sighting and unique landmarks 100-103; in robot 2's map the
    posts ``shifts`` names are moved by the given offsets (codes read on other posts)."""
    pts, kinds = sighting_scene(rng, 6, SID)
    for k, e in enumerate((100, 101, 102, 103)):
        pts[e] = np.array([4.0 + 3.0 * k, 7.0 + k])
        kinds[e] = entries.UNIQUE_LANDMARK
    anchors = [100, 101, 102, 103, SID]
    Ma, Mb = scene_maps(rng, pts, kinds, [1, 2, 3] + anchors, [3, 5, 6] + anchors)
    for e, shift in shifts.items():
        Mb.x[entries.entry_slice(Mb.index()[e])] += shift
    return Ma, Mb


def test_an_outlier_anchor_is_dropped_and_the_rest_fused_as_without_it():
    """One post's code read on another post 8 m away (robot 2's 102): the largest
    consistent set is the other four anchors, brute force over every subset (per-pair
    solves of the definition); the fusion equals the GLS estimate of robot 1's map and
    robot 2's map with entry 102 deleted (its exact marginal), and is counted once."""
    rng = np.random.default_rng(21)
    Ma, Mb = fiducials_scene(rng, {102: np.array([8.0, -3.0])})
    anchors = [100, 101, 102, 103, SID]
    q = chi2.ppf(fusion_check_probability(), 2)

    def fits(e, f):
        ia, ib = Ma.index(), Mb.index()
        cols = [entries.entry_columns(ix[x]) for ix in (ia, ib) for x in (e, f)]
        t_e = Ma.x[cols[0]] - Mb.x[cols[2]]
        t_f = Ma.x[cols[1]] - Mb.x[cols[3]]
        H = np.hstack([np.eye(2), -np.eye(2)])
        C = Ma.P[np.ix_(cols[0] + cols[1], cols[0] + cols[1])]
        C = C + Mb.P[np.ix_(cols[2] + cols[3], cols[2] + cols[3])]
        r = t_e - t_f
        return r @ np.linalg.solve(H @ C @ H.T, r) <= q

    subsets = [
        set(c)
        for n in range(len(anchors), 0, -1)
        for c in itertools.combinations(anchors, n)
        if all(fits(e, f) for e, f in itertools.combinations(c, 2))
    ]
    best = [c for c in subsets if len(c) == len(subsets[0])]
    assert best == [{100, 101, 103, SID}]
    check = FusionCheck()
    fused, _ = fuse(Ma, Mb, check=check)
    keep = [i for i, e in enumerate(Mb.ids.tolist()) if e != 102]
    cols = [0, 1, 2] + [c for i in keep for c in (3 + 2 * i, 4 + 2 * i)]
    Mb_ref = type(Mb)(
        Mb.robot_id, Mb.version, Mb.x[cols], Mb.P[np.ix_(cols, cols)], Mb.ids[keep], Mb.kinds[keep]
    )
    order = [e for e in Ma.ids.tolist() if e != entries.origin_id(1)]
    order += [e for e in Mb_ref.ids.tolist() if e not in Ma.index()]
    ref_x, ref_P, col = gls_reference([(Ma, STARTS[1]), (Mb_ref, STARTS[2])], order)
    compare(fused, ref_x, ref_P, col)
    assert check.count() == 0 and check.dropped_count() == 1
    assert "[102]" in check.dropped_reasons()[0] and "robot 2" in check.dropped_reasons()[0]
    fuse(Ma, Mb, check=check)  # the same map version again: counted once
    assert check.dropped_count() == 1


class EveryTime(FusionCheck):
    """A check that builds every anchor graph it is asked for (no one_fusion scope)."""

    def one_fusion(self):
        return contextlib.nullcontext()


@pytest.mark.parametrize(
    "shifts, min_anchors",
    [
        ({}, 1),
        ({}, 2),
        ({102: np.array([8.0, -3.0])}, 1),  # an outlier dropped
        ({102: np.array([8.0, -3.0])}, 2),
        ({101: np.array([8.0, -3.0]), 102: np.array([8.0, -3.0])}, 1),  # refused whole
    ],
)
def test_one_fusion_builds_each_anchor_graph_once_and_changes_nothing(
    monkeypatch, shifts, min_anchors
):
    """In one fuse call the consistency graph of a pair of maps is built once (the
    outliers, the tie and the check read the same): the fused map, the refusals, the
    dropped anchors and the worst tail probability are bit for bit a check's that builds
    it every time it is asked, and no map is held after the call."""
    built = []
    original = FusionCheck._anchor_graph

    def counted(self, F, M):
        built.append((type(self).__name__, id(F), id(M)))
        return original(self, F, M)

    monkeypatch.setattr(FusionCheck, "_anchor_graph", counted)
    out = {}
    for cls in (FusionCheck, EveryTime):
        rng = np.random.default_rng(21)
        Ma, Mb = fiducials_scene(rng, shifts)
        check = cls(min_anchors=min_anchors)
        try:
            result = fuse(Ma, Mb, check=check)
        except FusionRefused as exc:
            result = str(exc)
        out[cls] = (result, check.reasons(), check.dropped_reasons(), check.worst)
        assert getattr(check, "_graphs", None) is None
    (a, *rest_a), (b, *rest_b) = out[FusionCheck], out[EveryTime]
    assert rest_a == rest_b
    if isinstance(a, str) or a is None:
        assert a == b
    else:
        assert a[1] == b[1]
        for name in ("x", "P", "ids", "kinds", "shapes"):
            np.testing.assert_array_equal(getattr(a[0], name), getattr(b[0], name))
    once = [k for k in built if k[0] == "FusionCheck"]
    every = [k for k in built if k[0] == "EveryTime"]
    assert len(once) == len(set(once)) == len(set(every)) <= len(every)
    if not shifts:  # nothing dropped: the outliers and the check ask for the same pair
        assert len(every) > len(once)


def test_chi2_tail_is_chi2_sf_bit_for_bit():
    rng = np.random.default_rng(3)
    stats = [0.0, -1e-12, -3.0, 1e-300, 1e6, np.inf, np.nan]
    for dof in (1, 2, 3, 7, 40, 399, np.int64(5)):
        for x in stats + list(rng.uniform(0.0, 3.0 * dof, 50)) + list(rng.exponential(dof, 50)):
            want, got = float(chi2.sf(x, dof)), chi2_tail(float(x), dof)
            assert got == want or (np.isnan(got) and np.isnan(want)), (x, dof)
    assert np.isnan(chi2_tail(1.0, 0)) == np.isnan(float(chi2.sf(1.0, 0)))


def test_outliers_that_agree_with_each_other_refuse_the_map_whole():
    """Two posts off by one offset (as a biased sensor would put them) against three
    anchors that agree: a second explanation, not one gross error: refused whole."""
    rng = np.random.default_rng(22)
    shift = np.array([8.0, -3.0])
    Ma, Mb = fiducials_scene(rng, {101: shift, 102: shift})
    check = FusionCheck()
    with pytest.raises(FusionRefused, match="PCM"):
        fuse(Ma, Mb, check=check)
    assert check.count() == 1 and check.dropped_count() == 0
    old_rule = FusionCheck(drop_outliers=False)  # one outlier, the first version's rule
    Ma, Mb = fiducials_scene(rng, {102: np.array([8.0, -3.0])})
    with pytest.raises(FusionRefused, match=r"\[102\]"):
        fuse(Ma, Mb, check=old_rule)


def fusion_check_probability() -> float:
    return FusionCheck().pcm_probability


def one_fiducial_scene(rng, shift, with_sighting: bool):
    """Robots 1 and 2 share unique landmark 100 (robot 2 reads its code on a post
    ``shift`` metres off) and, if ``with_sighting``, a sighting."""
    pts, kinds = sighting_scene(rng, 6, SID)
    pts[100] = np.array([6.0, 7.0])
    kinds[100] = entries.UNIQUE_LANDMARK
    shared = [100] + ([SID] if with_sighting else [])
    Ma, Mb = scene_maps(rng, pts, kinds, [1, 2, 3] + shared, [5, 6] + shared)
    Mb.x[entries.entry_slice(Mb.index()[100])] += shift
    return Ma, Mb


def test_one_anchor_is_no_tie_with_min_anchors_two():
    """A single anchor cannot be checked: a code read on a post 8 m off ties robot 2's
    frame 8 m off (its origin error then 8 m, against a covariance of centimetres) unless
    two pairwise-consistent anchors are asked for; then nothing is fused, nothing is
    refused, and the map waits as one without any anchor would."""
    rng = np.random.default_rng(31)
    shift = np.array([8.0, -3.0])
    Ma, Mb = one_fiducial_scene(rng, shift, with_sighting=False)
    old = fuse(Ma, Mb, check=FusionCheck())  # the rule of the oracle's ids: one is enough
    assert old is not None and old[1] == 100
    F = old[0]
    origin_err = F.point(entries.origin_id(2)) - (STARTS[2] - STARTS[1])
    nees = origin_err @ np.linalg.solve(F.block(entries.origin_id(2)), origin_err)
    assert nees > chi2.ppf(1 - 1e-9, 2)  # tied 8 m off, confidently: the window
    check = FusionCheck(min_anchors=2)
    assert fuse(Ma, Mb, check=check) is None
    assert check.count() == 0 and check.dropped_count() == 0
    fusion = IncrementalFusion(check=check)
    G = fusion.fused(Ma, [Mb])
    for name in ("x", "P", "ids", "kinds", "shapes"):
        np.testing.assert_array_equal(getattr(G, name), getattr(Ma, name))


def test_two_consistent_anchors_tie_as_one_did_and_two_inconsistent_are_refused():
    """The same scene with a sighting as well: honest, the two anchors fuse bit for bit as
    without the rule; with the code on the wrong post, the two disagree and the map is
    refused (one against one: nothing says which is wrong)."""
    rng = np.random.default_rng(32)
    Ma, Mb = one_fiducial_scene(rng, np.zeros(2), with_sighting=True)
    two, one = fuse(Ma, Mb, check=FusionCheck(min_anchors=2)), fuse(Ma, Mb, check=FusionCheck())
    assert two is not None and one is not None
    for name in ("x", "P", "ids", "kinds", "shapes"):
        np.testing.assert_array_equal(getattr(two[0], name), getattr(one[0], name))
    Ma, Mb = one_fiducial_scene(rng, np.array([8.0, -3.0]), with_sighting=True)
    check = FusionCheck(min_anchors=2)
    with pytest.raises(FusionRefused, match="PCM"):
        fuse(Ma, Mb, check=check)


def test_a_map_one_anchor_from_its_chain_joins_through_ours():
    """Robot 3's map shares one anchor with robot 2's (so the held maps' chain leaves it
    out) and two with ours: it is fused after robot 2's, exactly as fusing the three maps
    one after the other (the generalised least squares of all three: fuse is exact)."""
    rng = np.random.default_rng(33)
    starts = {1: np.zeros(2), 2: np.array([12.0, 4.0]), 3: np.array([3.0, 14.0])}
    s21, s12 = entries.sighting_id(2, 3, 1), entries.sighting_id(1, 3, 2)
    s31, s13 = entries.sighting_id(3, 4, 1), entries.sighting_id(1, 4, 3)
    s32 = entries.sighting_id(3, 5, 2)
    pts = {e: rng.uniform(0, 15, 2) for e in (1, 2, 3, 4, 5, s21, s12, s31, s13, s32)}
    kinds = {e: entries.LANDMARK if e > 0 else entries.SIGHTING for e in pts}
    own_ids = [1, 2, s21, s12, s31, s13]
    maps = {
        1: make_map(rng, 1, starts[1], [2, 2, 0], {e: pts[e] for e in own_ids}, kinds)[0],
        2: make_map(
            rng, 2, starts[2], [9, 9, 0], {e: pts[e] for e in (2, 3, s21, s12, s32)}, kinds
        )[0],
        3: make_map(
            rng, 3, starts[3], [5, 12, 0], {e: pts[e] for e in (4, 5, s31, s13, s32)}, kinds
        )[0],
    }
    check = FusionCheck(min_anchors=2)
    assert fuse(maps[2], maps[3], check=check) is None  # one anchor (s32) between them
    F = IncrementalFusion(check=check).fused(maps[1], [maps[2], maps[3]])
    ref = fuse(fuse(maps[1], maps[2], check=check)[0], maps[3], check=check)[0]
    assert sorted(F.ids.tolist()) == sorted(ref.ids.tolist())
    order = [F.index()[e] for e in ref.ids.tolist()]
    cols = np.concatenate([[0, 1, 2]] + [entries.entry_columns(i) for i in order])
    np.testing.assert_allclose(F.x[cols], ref.x, atol=1e-9)
    np.testing.assert_allclose(F.P[np.ix_(cols, cols)], ref.P, atol=1e-9)
    assert check.count() == 0


# Robot 2 seen by robot 1 (in robot 2's map one of its own positions) and robot 1 seen by
# robot 2 (a measurement of robot 2's sensor, like every landmark in its map).
SEEN_BY_1 = SID
SEEN_BY_2 = entries.sighting_id(1, 4, 2)


def bias_scene(rng, beta, b_ids=(3, 4, 5, 6, SEEN_BY_1, SEEN_BY_2)):
    """Robots 1 and 2 share landmarks 3 and 4 and both sightings; robot 2's sensor adds
    ``beta`` to everything it measured (its landmarks and its sighting of robot 1), not to
    its own positions (its origin, robot 1's sighting of it)."""
    pts, kinds = sighting_scene(rng, 6, SEEN_BY_1)
    pts[SEEN_BY_2] = rng.uniform(0, 20, 2)
    kinds[SEEN_BY_2] = entries.SIGHTING
    Ma, Mb = scene_maps(rng, pts, kinds, [1, 2, 3, 4, SEEN_BY_1, SEEN_BY_2], list(b_ids))
    for i, e in enumerate(Mb.ids.tolist()):
        if e > 0 or e == SEEN_BY_2:  # what robot 2 measured
            Mb.x[entries.entry_columns(i)] += beta
    return Ma, Mb


def reference_bias_statistic(F, M, c0):
    """The likelihood-ratio statistic of a shift beta of robot 2's measurements, from the
    definitions: d and P_dd built densely, d's change under beta by shifting the map's
    measured entries themselves (so A is never written down), and
    ``d^T P^-1 d - min_beta (d - A beta)^T P^-1 (d - A beta)`` by least squares."""
    d, P = dense_residual(F, M, c0)
    A = np.zeros((len(d), 2))
    for k in range(2):
        shifted = M.copy()
        for i, e in enumerate(M.ids.tolist()):
            if e > 0 or e == SEEN_BY_2:
                shifted.x[entries.entry_columns(i)] += np.eye(2)[k]
        A[:, k] = dense_residual(F, shifted, c0)[0] - d
    L = np.linalg.cholesky(P)
    dw, Aw = np.linalg.solve(L, d), np.linalg.solve(L, A)
    beta = np.linalg.lstsq(Aw, dw, rcond=None)[0]
    return float(dw @ dw - (dw - Aw @ beta) @ (dw - Aw @ beta))


def test_bias_statistic_equals_a_least_squares_fit_and_is_chi_square():
    """Consistent maps: the check's bias statistic equals the likelihood ratio of a shift
    of robot 2's measurements fitted by least squares from the definitions, and over 500
    draws follows chi2(2) (KS); its refusals at 0.9 are a binomially plausible tenth."""
    rng = np.random.default_rng(5)
    seen, refused = [], 0
    check = FusionCheck(bias_probability=0.9, own_robot=1)
    for k in range(500):
        Ma, Mb = bias_scene(rng, np.zeros(2))

        def record(F, M, c0, d, factor):
            stats = check.bias_statistics(F, M, c0, d, factor)
            assert [(r, dof) for r, _, dof in stats] == [(2, 2)]
            seen.append(stats[0][1])
            if k < 20:
                assert seen[-1] == pytest.approx(reference_bias_statistic(F, M, c0), rel=1e-8)
            assert seen[-1] <= residual_nis(d, factor)[0] + 1e-9

        fuse(Ma, Mb, check=record)
        try:
            fuse(Ma, Mb, check=check)
        except FusionRefused as exc:
            assert "sensor bias" in str(exc)
            refused += 1
    assert kstest(seen, chi2(2).cdf).pvalue > 1e-3
    lo, hi = binom.ppf([0.0005, 0.9995], 500, 0.1)
    assert lo <= refused <= hi


def test_a_biased_map_the_residual_passes_is_refused_by_the_bias_test():
    """A shift of robot 2's measurements by 6 of its own sigmas (noncentrality 36 in the
    bias statistic): the residual's test at 1 - 1e-9 passes most draws (77 of 100: the shift
    is spread over its 6 dof, against a gate of 52.5), the bias test at 99.9 % (2 dof, a
    gate of 13.8) refuses every one."""
    rng = np.random.default_rng(8)
    by_residual = by_bias = 0
    for _ in range(100):
        Ma, Mb = bias_scene(rng, np.zeros(2))
        info = {}

        def record(F, M, c0, d, factor):
            info["N"] = None
            # the shift's columns in the whitened residual: A^T P^+ A = N
            common = [e for e in M.ids.tolist() if e in F.index() and e != c0]
            s = np.array([1.0 if (e > 0 or e == SEEN_BY_2) else 0.0 for e in common])
            s -= 1.0 if (c0 > 0 or c0 == SEEN_BY_2) else 0.0
            a = factor.T @ np.kron(s[:, None], np.eye(2))
            info["N"] = a.T @ a

        fuse(Ma, Mb, check=record)
        w, V = np.linalg.eigh(info["N"])
        beta = V[:, 0] * 6.0 / np.sqrt(w[0])  # its least visible direction, 6 sigma
        for i, e in enumerate(Mb.ids.tolist()):
            if e > 0 or e == SEEN_BY_2:
                Mb.x[entries.entry_columns(i)] += beta
        for probability, counter in ((None, "residual"), (BIAS_PROBABILITY, "bias")):
            try:
                fuse(Ma, Mb, check=FusionCheck(bias_probability=probability, own_robot=1))
            except FusionRefused:
                if counter == "residual":
                    by_residual += 1
                else:
                    by_bias += 1
    assert by_residual <= 30 and by_bias >= 95, (by_residual, by_bias)


def test_a_map_whose_bias_cannot_show_waits():
    """Robot 2's map shares only what robot 2 measured (landmarks, its sighting of robot
    1): a shift of its sensor is then a translation of its frame, and its origin would
    come in off by it, untested. With the bias test it does not tie (fuse returns None,
    nothing refused); with robot 1's sighting of it also shared it fuses, bit for bit as
    without the test when the test passes; without the test it fuses as before."""
    rng = np.random.default_rng(2)
    Ma, Mb = bias_scene(rng, np.zeros(2), b_ids=(3, 4, 5, 6, SEEN_BY_2))
    check = FusionCheck(bias_probability=BIAS_PROBABILITY, own_robot=1)
    assert fuse(Ma, Mb, check=check) is None and check.count() == 0
    assert fuse(Ma, Mb, check=FusionCheck(own_robot=1)) is not None
    Ma, Mb = bias_scene(rng, np.zeros(2))
    fused, _ = fuse(Ma, Mb, check=check)
    plain, _ = fuse(Ma, Mb)
    assert np.array_equal(fused.x, plain.x) and np.array_equal(fused.P, plain.P)


def test_measured_by_robot_splits_one_robots_map_and_skips_a_fused_one():
    rng = np.random.default_rng(4)
    Ma, Mb = bias_scene(rng, np.zeros(2))
    measured = measured_by_robot(Mb)
    own = {entries.origin_id(2): 0, SEEN_BY_1: 0}  # its positions
    assert measured == {**own, SEEN_BY_2: 1, 3: 1, 4: 1, 5: 1, 6: 1}
    assert measured_by_robot(fuse(Ma, Mb)[0]) is None  # robot 2's origin in robot 1's map
