"""The check of the no-compass fusion (fusion_nocompass.py, "The check"), against
independent references: the residual statistic is twice scipy.optimize.least_squares's
cost at the optimum of the stacked problem written out in test_fusion_nocompass.py, and
follows chi2(dof) over draws of the maps' noise; the SE(2) consistency graph equals a
per-pair computation; a planted wrong match is dropped (it then fuses exactly as the map
without it) or, against too few others, refused whole (the fused map is our own, bit for
bit); an error no pair of maps can see is refused by the residual; and honest maps fuse
bit for bit as without the check."""

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import chi2, kstest

from maslam_robot import entries
from maslam_robot.fusion import ANCHOR_KINDS, GaussianMap
from maslam_robot.fusion_check import FusionCheck
from maslam_robot.fusion_nocompass import (
    NEAR,
    _Stacked,
    _join,
    distance_consistency,
    fuse_all_se2,
)
from test_fusion_nocompass import (
    LANDMARK,
    SIGHTING,
    UNIQUE,
    reference,
    relay_maps,
    sample,
    true_map,
    world,
)


def statistic(A, others):
    """The residual statistic and dof the check computes, from the solved problem."""
    order, T0, _, known = _join(A, others, {}, ANCHOR_KINDS)
    problem = _Stacked(A, order, T0, known)
    z, _, _ = problem.solve(50, 1e-10)
    return problem.residual_chi2(z)


def same(F, G):
    return (
        np.array_equal(F.x, G.x)
        and np.array_equal(F.P, G.P)
        and F.ids.tolist() == G.ids.tolist()
        and F.kinds.tolist() == G.kinds.tolist()
    )


def test_the_residual_statistic_is_the_least_squares_cost():
    """Three maps tied by relay: the statistic equals 2 x least_squares' cost (0.5 |r|^2)
    of the stacked whitened residuals at their optimum, dof = residuals - unknowns."""
    rng, pts, frames, poses = world(1)
    A, B, C, _ = relay_maps(rng, pts, frames, poses)
    A, B, C = sample(A, rng), sample(B, rng), sample(C, rng)
    got = fuse_all_se2(A, [B, C])
    q, dof = statistic(A, [B, C])
    residual, ids, nz = reference(A, [B, C])
    z0 = np.zeros(nz)
    z0[:3] = A.x[:3]
    z0[3:6] = got.frames[2][0] + 0.05
    z0[6:9] = got.frames[3][0] - 0.05
    for j, e in enumerate(ids):
        z0[9 + 2 * j : 11 + 2 * j] = got.map.point(e) + 0.02
    sol = least_squares(residual, z0, xtol=1e-15, ftol=1e-15, gtol=1e-15, jac="3-point")
    assert dof == len(sol.fun) - nz > 0
    np.testing.assert_allclose(q, 2.0 * sol.cost, rtol=1e-8)


def test_the_residual_statistic_follows_chi2_over_draws():
    """150 draws of the three maps' noise: the statistic is chi2(dof) (KS test), and a
    check at 0.9 refuses a binomially plausible tenth of the draws."""
    rng, pts, frames, poses = world(2)
    A0, B0, C0, _ = relay_maps(rng, pts, frames, poses)
    qs, dofs, refused = [], set(), 0
    for _ in range(150):
        A, B, C = sample(A0, rng), sample(B0, rng), sample(C0, rng)
        q, dof = statistic(A, [B, C])
        qs.append(q)
        dofs.add(dof)
        check = FusionCheck(probability=0.9, pcm_probability=1.0 - 1e-9)
        fuse_all_se2(A, [B, C], check=check)
        refused += int(check.count() > 0)
    (dof,) = dofs
    assert kstest(qs, chi2(dof).cdf).pvalue > 1e-3
    assert 5 <= refused <= 28  # Binomial(150, 0.1): mean 15, std 3.7 (a map refused)


def test_distance_graph_equals_a_per_pair_computation():
    rng = np.random.default_rng(7)
    k = 7
    for _ in range(20):
        pa = rng.uniform(-5, 5, (k, 2))
        pa[1] = pa[0] + rng.normal(0, 0.01, 2)  # a near pair: the bound's branch
        Ga, Gb = rng.normal(size=(2 * k, 2 * k)) * 0.01, rng.normal(size=(2 * k, 2 * k)) * 0.01
        Ca, Cb = Ga @ Ga.T, Gb @ Gb.T
        th = rng.uniform(-3, 3)
        R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
        pb = (pa - 1.0) @ R + rng.normal(0, 0.02, (k, 2))
        pb[3] += 1.0  # one entry off by a metre
        got = distance_consistency(pa, Ca, pb, Cb, 0.999)
        gate = chi2.ppf(0.999, 1)
        for c in range(k):
            for e in range(k):
                if c == e:
                    assert got[c, e]
                    continue
                v = 0.0
                s = []
                for p, C in ((pa, Ca), (pb, Cb)):
                    J = np.zeros((2, 2 * k))  # d = p_c - p_e
                    J[:, 2 * c : 2 * c + 2] = np.eye(2)
                    J[:, 2 * e : 2 * e + 2] = -np.eye(2)
                    d = p[c] - p[e]
                    S = J @ C @ J.T
                    if d @ d > NEAR**2 * np.trace(S):
                        u = d / np.linalg.norm(d)
                        v += u @ S @ u
                    else:
                        v += np.trace(S)
                    s.append(np.linalg.norm(d))
                assert got[c, e] == ((s[0] - s[1]) ** 2 <= gate * v)
        assert not got[3].all()  # the metre shows


def two_maps(seed, shared, wrong):
    """Map A and map B sharing the unique landmarks ``shared`` (true, noisy) plus, if
    ``wrong``, B's landmark at post 10 named as A's landmark 1, 4-10 m away: a wrong
    match between robots, renamed into one id."""
    rng, pts, frames, poses = world(seed)
    a_ids = [(1, LANDMARK), (2, LANDMARK)] + [(e, UNIQUE) for e in shared]
    A = true_map(1, a_ids, pts, frames, poses, rng)
    b_ids = [(e, UNIQUE) for e in shared] + [(6, LANDMARK), (10, LANDMARK)]
    B = true_map(2, b_ids, pts, frames, poses, rng)
    A, B = sample(A, rng), sample(B, rng)
    if wrong:
        B.ids[B.ids.tolist().index(10)] = 1
    assert np.linalg.norm(pts[10] - pts[1]) > 4.0
    return A, B


def test_a_wrong_match_among_many_is_dropped():
    """Five true anchors and one wrong match: the wrong entry alone is left out of B,
    and the fusion is exactly the one of B without it; counted as dropped, not refused."""
    A, B = two_maps(8, [3, 4, 5, 7, 8], wrong=True)
    check = FusionCheck()
    got = fuse_all_se2(A, [B], check=check)
    keep = [i for i, e in enumerate(B.ids.tolist()) if e != 1]
    cols = [0, 1, 2] + [c for i in keep for c in entries.entry_columns(i)]

    B_without = GaussianMap(
        2,
        B.version,
        B.x[cols],
        B.P[np.ix_(cols, cols)],
        B.ids[keep],
        B.kinds[keep],
        B.shapes[keep],
    )
    ref = fuse_all_se2(A, [B_without])
    assert same(got.map, ref.map) and set(got.frames) == {2}
    assert check.count() == 0 and check.dropped_count() == 1
    assert "[1]" in check.dropped_reasons()[0]
    # without the check the wrong match pulls the frame off
    unchecked = fuse_all_se2(A, [B])
    assert not same(unchecked.map, ref.map)


def test_a_wrong_match_against_few_is_refused_whole():
    """Three true anchors and one wrong match (three do not outnumber one by 3): B is
    refused whole, the fused map is our own bit for bit, counted once per version."""
    A, B = two_maps(9, [3, 4, 5], wrong=True)
    check = FusionCheck()
    got = fuse_all_se2(A, [B], check=check)
    assert same(got.map, A) and got.frames == {}
    fuse_all_se2(A, [B], check=check)
    assert check.count() == 1 and "PCM in SE(2)" in check.reasons()[0]


def test_honest_maps_fuse_bit_for_bit_as_without_the_check():
    A, B = two_maps(10, [3, 4, 5, 7], wrong=False)
    check = FusionCheck()
    got, ref = fuse_all_se2(A, [B], check=check), fuse_all_se2(A, [B])
    assert same(got.map, ref.map) and check.count() == 0 and check.dropped_count() == 0
    rng, pts, frames, poses = world(11)
    A, B, C, _ = relay_maps(rng, pts, frames, poses)
    A, B, C = sample(A, rng), sample(B, rng), sample(C, rng)
    got, ref = fuse_all_se2(A, [B, C], check=check), fuse_all_se2(A, [B, C])
    assert same(got.map, ref.map) and check.count() == 0
    for b in (2, 3):
        assert np.array_equal(got.frames[b][0], ref.frames[b][0])


def test_an_error_no_pair_of_maps_sees_is_refused_by_the_residual():
    """C shares one unique landmark with A and another with B, so no two maps share two
    of C's entries and the pairwise test sees nothing; C's second one is 8 m off. The
    residual at the optimum fails, fusing map by map names C, and the fused map is A
    and B's alone, bit for bit."""
    rng, pts, frames, poses = world(12)
    s1, s2 = -(10**18) - 1, -(10**18) - 2
    pts = dict(pts)
    pts[s1], pts[s2] = poses[2][:2], poses[1][:2]
    A = true_map(
        1, [(1, LANDMARK), (s1, SIGHTING), (s2, SIGHTING), (8, UNIQUE)], pts, frames, poses, rng
    )
    B = true_map(
        2, [(s1, SIGHTING), (s2, SIGHTING), (9, UNIQUE), (6, LANDMARK)], pts, frames, poses, rng
    )
    C = true_map(3, [(8, UNIQUE), (9, UNIQUE), (10, LANDMARK)], pts, frames, poses, rng)
    A, B, C = sample(A, rng), sample(B, rng), sample(C, rng)
    honest = FusionCheck()
    assert set(fuse_all_se2(A, [B, C], check=honest).frames) == {2, 3} and honest.count() == 0
    C.x[entries.entry_slice(1)] += np.array([8.0, 0.0])  # entry 9
    check = FusionCheck()
    got = fuse_all_se2(A, [B, C], check=check)
    assert same(got.map, fuse_all_se2(A, [B]).map) and set(got.frames) == {2}
    assert check.count() == 1 and "robot 3's map" in check.reasons()[0]
    assert "MAP residual" in check.reasons()[0]


def test_a_wrong_match_planted_in_a_run_is_dropped():
    """courtyard_hidden_no_compass, seed 0: in the first round from 60 on in which robot 1
    has matched two of robot 2's landmarks to its own (PCM needs a consistent majority
    to tell the outlier), robot 1 is made to match one more of robot 2's landmarks to
    one of its own more than 2 m away (the nearest such pair). Its next fused map leaves
    that entry out (PCM: one outlier against robot 2's other common entries) and stays
    consistent (map NEES inside the 99.9 % bounds); the same fusion without the check
    takes it and is far outside them."""
    from conftest import WORLDS
    from maslam_testbed.association_metrics import track_robot
    from maslam_testbed.montecarlo import _evaluate_fused, _label_new_tracks
    from maslam_testbed.runner import run_in_process
    from maslam_testbed.world import load_world

    w = load_world(WORLDS / "courtyard_hidden_no_compass.yaml")
    labels: dict = {}
    seen = {s.id: 0 for s in w.robots}
    got: dict = {}

    def map_nees(core, loop):
        ev = _evaluate_fused(core, core.fused_map(), w, 1, loop, labels)
        return ev["nees"]["map"], ev["nees"]["map_dof"]

    def on_round(r, loop, cores):
        _label_new_tracks(labels, seen, loop, cores)
        core = cores[1]
        common = [a for a in core.map_matcher.alias if track_robot(a) == 2]
        if r < 60 or "e1" in got or len(common) < 2:
            return
        own, F = core.own_map(), core.fused_map()
        held = core.map_matcher.renamed(core.held[2].map)
        confirmed = [
            e
            for e, k in zip(own.ids.tolist(), own.kinds.tolist())
            if k == LANDMARK
            and e in core.associator.tracks
            and core.associator.tracks[e].confirmed
        ]
        pairs = sorted(
            (float(np.linalg.norm(F.point(e2) - own.point(e1))), e2, e1)
            for e2, k in zip(held.ids.tolist(), held.kinds.tolist())
            if k == LANDMARK and e2 not in own.index() and e2 not in core.map_matcher.alias
            for e1 in confirmed
            if e1 not in held.index()
        )
        _, e2, e1 = next(p for p in pairs if p[0] > 2.0)
        core.map_matcher.alias[e2] = e1  # a wrong match between robots
        core.invalidate_fused()
        got["checked"] = map_nees(core, loop)
        got["dropped"] = core.fusion_check.dropped_reasons()
        got["refused"] = core.fusion_check.count()
        core.fusion.check = None
        core.invalidate_fused()
        got["unchecked"] = map_nees(core, loop)
        core.fusion.check = core.fusion_check
        core.invalidate_fused()
        got["e1"] = e1

    run_in_process(w, 0, 100, on_round=on_round, track_coverage=False)
    assert "e1" in got, "robot 1 never matched two of robot 2's landmarks"
    nees, dof = got["checked"]
    assert chi2.ppf(0.0005, dof) <= nees <= chi2.ppf(0.9995, dof)
    assert got["refused"] == 0 and len(got["dropped"]) == 1 and str(got["e1"]) in got["dropped"][0]
    nees, dof = got["unchecked"]
    assert nees > chi2.ppf(0.9995, dof)
