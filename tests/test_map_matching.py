"""Hidden ids between robots (issue 12): matching other robots' landmarks in the fused map.

The pair covariance is checked entry by entry against its definition, the incremental JCBB
against an exhaustive search of every matching, the candidate search against a brute-force
gate, the renaming's invariants on random merges, and a CI-sized courtyard_hidden run
against the testbed's truth.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.stats import chi2

from conftest import WORLDS

from maslam_robot import entries
from maslam_robot.fusion import GaussianMap
from maslam_robot.map_matching import (
    MapMatcher,
    candidate_pairs,
    jcbb_pairs,
    joint_d2,
    pair_covariance,
)
from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.world import load_world


def random_state(rng, m: int, clustered: bool = True):
    """A state of ``m`` entries: pairs of nearby points (clustered) and a random PSD P."""
    n = entries.state_dim(m)
    A = rng.normal(size=(n, n)) * 0.05
    P = A @ A.T + 1e-3 * np.eye(n)
    x = rng.normal(size=n) * 5.0
    if clustered:  # groups of three near points: pairs that compete for a partner
        for i in range(m):
            s, t = entries.entry_slice(i - i % 3), entries.entry_slice(i)
            x[t] = x[s] + rng.normal(size=2) * 0.05 * (i % 3 > 0)
    return x, P


def test_pair_covariance_follows_its_definition():
    rng = np.random.default_rng(1)
    x, P = random_state(rng, 6)
    pairs = [(0, 1), (2, 5), (1, 3)]
    S = pair_covariance(P, pairs)

    def blk(i, j):
        return P[entries.entry_slice(i), entries.entry_slice(j)]

    for u, (i, j) in enumerate(pairs):
        for v, (k, l_) in enumerate(pairs):
            want = blk(i, k) - blk(i, l_) - blk(j, k) + blk(j, l_)
            np.testing.assert_allclose(S[2 * u : 2 * u + 2, 2 * v : 2 * v + 2], want, atol=1e-14)
    # and by sampling: the empirical covariance of the differences
    draws = rng.multivariate_normal(x, P, size=200_000)
    d = np.concatenate(
        [draws[:, entries.entry_slice(i)] - draws[:, entries.entry_slice(j)] for i, j in pairs],
        axis=1,
    )
    np.testing.assert_allclose(np.cov(d.T), S, atol=4e-4)


def brute_force(x, P, candidates, probability):
    """Every matching of the candidate edges: most pairs, then least D^2, all JC."""
    edges = [(i, j) for i in candidates for j in candidates[i]]
    best = ([], 0.0)
    for h in range(len(edges), 0, -1):
        for sub in itertools.combinations(edges, h):
            used = [e for p in sub for e in p]
            if len(used) != len(set(used)):
                continue
            d2 = joint_d2(x, P, list(sub))
            if d2 <= chi2.ppf(probability, 2 * h) and (len(best[0]) < h or d2 < best[1]):
                best = (sorted(sub), d2)
        if best[0]:
            return best
    return best


@pytest.mark.parametrize("seed", range(30))
def test_jcbb_pairs_equals_exhaustive_search(seed):
    rng = np.random.default_rng(100 + seed)
    m = int(rng.integers(4, 8))
    x, P = random_state(rng, m, clustered=bool(seed % 3))
    candidates = {}
    for i, j in itertools.combinations(range(m), 2):
        if rng.random() < 0.6:
            candidates.setdefault(i, []).append(j)
    got = jcbb_pairs(x, P, candidates, 0.999)
    want = brute_force(x, P, candidates, 0.999)
    assert sorted(got.pairs) == want[0]
    assert got.d2 == pytest.approx(want[1], rel=1e-9, abs=1e-12)
    if got.pairs:
        assert got.d2 == pytest.approx(joint_d2(x, P, got.pairs), rel=1e-9)


@pytest.mark.parametrize("seed", range(10))
def test_candidate_search_misses_nothing_the_gate_passes(seed):
    rng = np.random.default_rng(200 + seed)
    m = 30
    x, P = random_state(rng, m)
    x[3:] *= 0.2  # crowded
    threshold = chi2.ppf(0.999, 2)
    found = set(candidate_pairs(x, P, list(range(m)), threshold))
    for i, j in itertools.combinations(range(m), 2):
        if joint_d2(x, P, [(i, j)]) <= threshold:
            assert (i, j) in found


def lm_map(robot, ids):
    m = len(ids) + 1
    return GaussianMap(
        robot,
        0,
        np.zeros(entries.state_dim(m)),
        np.eye(entries.state_dim(m)),
        list(ids) + [entries.origin_id(robot)],
        [entries.LANDMARK] * len(ids) + [entries.ORIGIN],
    )


def test_merges_keep_own_names_and_never_give_a_map_one_id_twice():
    """Random merges of disjoint-source classes (as match() makes them): every renamed
    map keeps distinct ids, an own landmark keeps its name, each class has one name."""
    rng = np.random.default_rng(5)
    for trial in range(50):
        robots = [1, 2, 3, 4]
        ids = {r: [entries.track_id(r, n) for n in range(1, 7)] for r in robots}
        own = lm_map(1, ids[1])
        held = [lm_map(r, ids[r]) for r in robots[1:]]
        matcher = MapMatcher(1)
        classes = {e: {e} for r in robots for e in ids[r]}  # the truth of the merges
        for _ in range(15):
            src = matcher.sources(own, held)
            names = sorted(src)
            names = [e for e in names if e > 0]
            a, b = (int(v) for v in rng.choice(names, 2, replace=False))
            if src[a] & src[b]:
                continue
            keep = matcher._merge(a, b, set(own.ids.tolist()))
            if a in ids[1] or b in ids[1]:
                assert keep in (a, b) and keep in ids[1]
            members = classes.pop(a) | classes.pop(b)
            classes[keep] = members
        for M in held:
            R = matcher.renamed(M)
            assert len(set(R.ids.tolist())) == R.m
        for name, members in classes.items():
            for e in members:
                assert matcher.alias.get(e, e) == name


_HIDDEN_RUNS: dict = {}


def _hidden_summary(name: str, rounds: int) -> dict:
    """The summary of world ``name``, seed 0, ``rounds`` rounds in-process (run once for
    the tests below)."""
    if (name, rounds) not in _HIDDEN_RUNS:
        w = load_world(WORLDS / f"{name}.yaml")
        loop, cores = run_in_process(w, 0, rounds)
        results = {rid: core_result(c) for rid, c in cores.items()}
        _HIDDEN_RUNS[name, rounds] = build_summary(w, 0, rounds, "in-process", 0.0, loop, results)
    return _HIDDEN_RUNS[name, rounds]


@pytest.mark.parametrize(
    "name, rounds", [("courtyard_hidden", 60), ("courtyard_hidden_no_compass", 100)]
)
def test_courtyard_hidden_robots_match_each_others_landmarks(name, rounds):
    """CI-sized: courtyard_hidden (p_D 0.9, one false detection per turn), seed 0, with a
    compass (world axes offsets, the compass fusion; 60 rounds) and without (range and
    bearing associated in the sensor's space, matching in the no-compass fusion's map;
    100 rounds): the association holds, every match between robots is right and most
    pairs of two robots' entries of one landmark are joined."""
    summary = _hidden_summary(name, rounds)
    assert sum(r["association"]["between"]["matches"] for r in summary["robots"]) > 0
    for r in summary["robots"]:
        assert r["association"]["precision"] >= 0.995 and r["association"]["recall"] >= 0.95
        between = r["association"]["between"]
        # a frame is tied through two anchors (tie_anchors): in courtyard_hidden, seed 0,
        # robot 1 shares only the unique wall with the others until round 80. A robot that
        # holds the others' origins matches their landmarks if its fused map holds a
        # landmark of theirs that it mapped too (courtyard_hidden_no_compass, seed 0:
        # robot 2 holds both origins and shares no landmark)
        assert between["matches"] > 0 or not (r["origins"] and between["pairs_possible"])
        assert between["matches"] == 0 or between["precision"] == 1.0
        assert between["recall"] is None or between["recall"] >= 0.9


@pytest.mark.parametrize(
    "name, rounds",
    [("courtyard_hidden", 60), ("courtyard_hidden_no_compass", 100)],
)
def test_courtyard_hidden_fused_landmarks_are_consistent(name, rounds):
    """The same runs: every robot's fused landmarks are consistent (NEES inside the
    two-sided 99.9 % bounds) at the end. Without a compass this needs the move predicted
    at the mode (the world's ``move_prediction: mode``): with the moments robot 1's
    heading error of 0.2 rad in rounds 52-60 of seed 0 left its own landmarks' NEES at
    198 for 32 dof at round 99 (README, "Landmarks without ids")."""
    for r in _hidden_summary(name, rounds)["robots"]:
        nees, dof = r["nees"]["landmarks"], r["nees"]["landmarks_dof"]
        assert chi2.ppf(0.0005, dof) <= nees <= chi2.ppf(0.9995, dof)
