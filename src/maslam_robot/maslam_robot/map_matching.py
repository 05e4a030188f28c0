r"""Hidden ids between robots: matching another robot's landmarks to ours before fusion.

Pure numpy/scipy. Used by the robot core only when the world hides landmark ids
(``landmark_ids: hidden``) and the fusion is ``exact``; with the oracle's ids none of it
runs.

Why
---
With hidden ids every robot names the landmarks it finds itself
(:func:`maslam_robot.entries.track_id`, one block of ids per robot), so two robots'
maps of one courtyard share no landmark id: the exact fusion (:mod:`maslam_robot.fusion`)
keeps one landmark seen by two robots as two entries, each tied to the other robot's
frame only through the anchors (sightings, unique landmarks). With the oracle's ids the
shared landmarks tie the maps together themselves.

Model and notation
------------------
Let ``F`` be the fused map of robot ``a`` (its frame), built from our own map and the
held maps of the other robots that an anchor ties in (:class:`fusion.IncrementalFusion`).
Every landmark entry ``i`` of ``F`` is the fusion of one or more *source entries* (a
robot's own landmark, under the name the robot gave it); ``src(i)`` is the set of robots
they come from. ``F`` is a joint Gaussian ``(x_F, P_F)`` in ``a``'s frame with exact
cross-covariances (the relative origins' uncertainty is in it), so the hypothesis "entries
``i`` and ``j`` are one landmark" is the linear constraint ``d_ij = p_i - p_j = 0`` with

    d_ij ~ N(0, S_ij),   S_ij = P_ii + P_jj - P_ij - P_ji      (if the hypothesis holds)

and a set ``H`` of such hypotheses is jointly compatible (JC) when ``D^2_H = d_H^T
S_H^-1 d_H <= chi2(a, 2h)``, ``S_H[u, v] = Cov(d_u, d_v) = P_ik - P_il - P_jk + P_jl``
for ``u = (i, j)``, ``v = (k, l)``. This is exactly the residual and covariance that the
fusion conditions on once the two entries carry one id (its ``d`` and ``P_dd``): matching
in the fused map asks the question fusion will answer, with the same numbers.

- A pair ``(i, j)`` is a candidate when ``src(i)`` and ``src(j)`` are disjoint (a robot's
  own association already decided that two of its landmarks are two: a robot's map never
  gives two entries one name), both are plain landmarks (``unique`` ones keep their
  code and match by it), an own one only once confirmed (tentative ones are mostly false
  detections, :mod:`maslam_robot.association`), the kinds and sizes agree
  (:func:`association.shapes_compatible` with one measurement each, which widens the
  size gate: a held map does not say how often its robot measured a size), and
  individually ``d_ij^T S_ij^-1 d_ij <= chi2(a, 2)``.
- Candidate search: ``S_ij <= 2 P_ii + 2 P_jj`` in the PSD order, so
  ``|d_ij|^2 <= tr(S_ij) chi2 <= 4 max_k tr(P_kk) chi2(a, 2) = rho^2``: a cKDTree's
  pairs within ``rho`` hold every pair that passes the gate (tested against brute force).
- JCBB over the candidate pairs (Neira and Tardos 2001, as in
  :func:`association.jcbb`): depth-first over the entries in ``F``'s order, each paired
  with one later entry (its candidates best first) or left alone, every entry in at most
  one pair, only jointly compatible partial hypotheses kept; the answer has the most
  pairs and among those the least ``D^2``, ``D^2`` grown by the block inverse.

Identities (why the receiver renames)
-------------------------------------
Maps travel under their builder's names and are relayed unchanged (nothing in the
exchange changes). Each receiver keeps its own table ``alias: source id -> name`` and
renames the held maps' entries by it before it fuses them (:meth:`MapMatcher.renamed`):
the matched entries then share one id and the exact fusion conditions on ``d = 0``. A
matched pair's two classes merge under one name: ours if one of them is our own landmark
(so our map's names stay), else the lower id, and every alias of the other class moves to
it. Because only classes with disjoint sources merge, a renamed map never holds one id
twice. A match is kept for the rest of the run (it is the next fusion's constraint, and
the next fused map is matched again for what is left); a source entry its robot drops
(an expired tentative landmark) simply no longer appears.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy.spatial import cKDTree

from . import entries
from .association import MAX_NODES, chi2_threshold, jcbb_search, shapes_compatible
from .fusion import GaussianMap

MAX_PASSES = 4  # match, fuse again, match what is left (the core's turn): rarely two


@dataclass
class MatchResult:
    pairs: list  # [(entry index i, entry index j)] of F, i < j
    d2: float
    nodes: int
    capped: bool


def pair_covariance(P: np.ndarray, pairs) -> np.ndarray:
    """``S_H``: covariance of the stacked ``d_u = p_i - p_j`` over ``pairs`` (entry
    indices), (2h, 2h), from ``P`` alone."""
    h = len(pairs)
    if h == 0:
        return np.zeros((0, 0))
    idx = sorted({i for p in pairs for i in p})
    where = {e: q for q, e in enumerate(idx)}
    cols = np.concatenate([entries.entry_columns(i) for i in idx]).astype(np.intp)
    A = np.zeros((2 * h, 2 * len(idx)))
    for u, (i, j) in enumerate(pairs):
        A[2 * u : 2 * u + 2, 2 * where[i] : 2 * where[i] + 2] += np.eye(2)
        A[2 * u : 2 * u + 2, 2 * where[j] : 2 * where[j] + 2] -= np.eye(2)
    S = A @ P[np.ix_(cols, cols)] @ A.T
    return 0.5 * (S + S.T)


def joint_d2(x: np.ndarray, P: np.ndarray, pairs) -> float:
    """``D^2_H`` of ``pairs`` directly (a reference for the incremental form)."""
    if not pairs:
        return 0.0
    d = np.concatenate([x[entries.entry_slice(i)] - x[entries.entry_slice(j)] for i, j in pairs])
    return float(d @ np.linalg.solve(pair_covariance(P, pairs), d))


def candidate_pairs(x: np.ndarray, P: np.ndarray, eligible: list, threshold: float) -> list:
    """Pairs ``(i, j)``, ``i < j`` among the ``eligible`` entry indices, within the
    provable radius ``rho`` (module docstring) of each other."""
    if len(eligible) < 2:
        return []
    idx = np.asarray(eligible, dtype=np.intp)
    cols = entries.POSE_DIM + entries.POINT_DIM * idx
    points = np.stack([x[cols], x[cols + 1]], axis=1)
    var_tr = P[cols, cols] + P[cols + 1, cols + 1]
    rho = math.sqrt(4.0 * float(np.max(var_tr)) * threshold)
    found = cKDTree(points).query_pairs(rho, output_type="ndarray")
    out = [(int(idx[a]), int(idx[b])) for a, b in found.tolist()]
    return sorted((min(p), max(p)) for p in out)


def jcbb_pairs(
    x: np.ndarray,
    P: np.ndarray,
    candidates: dict,
    probability: float,
    max_nodes: int = MAX_NODES,
) -> MatchResult:
    """JCBB over pairs of entries of one map (module docstring).

    ``candidates[i]``: the partners ``j > i`` entry ``i`` is individually compatible with,
    best first. Every entry is in at most one pair of the answer."""
    items = sorted(candidates)
    edges = [(i, j) for i in items for j in candidates[i]]
    if not edges:
        return MatchResult([], 0.0, 0, False)
    S_all = pair_covariance(P, edges)
    E = len(edges)
    Sb = S_all.reshape(E, 2, E, 2).transpose(0, 2, 1, 3)
    nu = np.stack([x[entries.entry_slice(i)] - x[entries.entry_slice(j)] for i, j in edges])
    # an option (i, j) takes both entries: each entry in at most one pair
    edge_of = {e: u for u, e in enumerate(edges)}
    options = [
        [(edge_of[(i, j)], nu[edge_of[(i, j)]], frozenset((i, j)), (i, j)) for j in candidates[i]]
        for i in items
    ]
    result = jcbb_search(options, Sb, None, probability, max_nodes)
    return MatchResult(result.pairs, result.d2, result.nodes, result.capped)


@dataclass
class MapMatcher:
    """One robot's matching of the fused map's landmarks across robots (module docstring)."""

    robot_id: int
    gate_probability: float = 0.999
    size_sigma: float = 0.05
    alias: dict = field(default_factory=dict)  # source entry id -> its name here
    log: list = field(default_factory=list)  # [round, id i, id j, name] per match
    nodes: int = 0
    capped: int = 0
    _renamed: dict = field(default_factory=dict)  # robot -> (raw map, renamed map)

    def __post_init__(self):
        self.threshold2 = chi2_threshold(self.gate_probability, 2)
        self.threshold1 = chi2_threshold(self.gate_probability, 1)

    def renamed(self, M: GaussianMap) -> GaussianMap:
        """Held map ``M`` under this robot's names (the same object while nothing changed,
        so the incremental fusion keeps its steps)."""
        if not self.alias:
            return M
        ids = np.array([self.alias.get(e, e) for e in M.ids.tolist()], dtype=np.int64)
        kept = self._renamed.get(int(M.robot_id))
        if kept is not None and kept[0] is M and np.array_equal(kept[1].ids, ids):
            return kept[1]
        out = (
            M
            if np.array_equal(ids, M.ids)
            else GaussianMap(M.robot_id, M.version, M.x, M.P, ids, M.kinds, M.shapes)
        )
        self._renamed[int(M.robot_id)] = (M, out)
        return out

    def sources(self, own: GaussianMap, held: list) -> dict:
        """``{name: set of robots}`` whose (renamed) maps hold it."""
        src: dict[int, set] = {}
        for e in own.ids.tolist():
            src.setdefault(e, set()).add(int(own.robot_id))
        for M in held:
            for e in self.renamed(M).ids.tolist():
                src.setdefault(e, set()).add(int(M.robot_id))
        return src

    def match(self, F: GaussianMap, own: GaussianMap, held: list, confirmed, round_: int) -> int:
        """Match ``F``'s landmarks across robots; record the new aliases; return how many
        pairs matched."""
        src = self.sources(own, held)
        own_ids = set(own.ids.tolist())
        eligible = [
            i
            for i, (e, k) in enumerate(zip(F.ids.tolist(), F.kinds.tolist()))
            if k == entries.LANDMARK and (e not in own_ids or confirmed(e))
        ]
        ids = F.ids.tolist()
        assert F.shapes is not None
        candidates: dict[int, list] = {}
        for i, j in candidate_pairs(F.x, F.P, eligible, self.threshold2):
            if src.get(ids[i], set()) & src.get(ids[j], set()):
                continue
            size_sigma, t1 = self.size_sigma, self.threshold1
            if not shapes_compatible(F.shapes[i], F.shapes[j], 1, size_sigma, t1):
                continue
            S = pair_covariance(F.P, [(i, j)])
            d = F.x[entries.entry_slice(i)] - F.x[entries.entry_slice(j)]
            try:
                d2 = float(d @ np.linalg.solve(S, d))
            except np.linalg.LinAlgError:
                continue
            if d2 <= self.threshold2:
                candidates.setdefault(i, []).append((d2, j))
        if not candidates:
            return 0
        ordered = {i: [j for _, j in sorted(c)] for i, c in candidates.items()}
        result = jcbb_pairs(F.x, F.P, ordered, self.gate_probability)
        self.nodes += result.nodes
        self.capped += int(result.capped)
        for i, j in result.pairs:
            a, b = ids[i], ids[j]
            name = self._merge(a, b, own_ids)
            self.log.append([int(round_), int(a), int(b), int(name)])
        return len(result.pairs)

    def _merge(self, a: int, b: int, own_ids: set) -> int:
        """Merge the classes named ``a`` and ``b``: ours keeps its name, else the lower."""
        if a in own_ids:
            keep, lose = a, b
        elif b in own_ids:
            keep, lose = b, a
        else:
            keep, lose = min(a, b), max(a, b)
        for e, name in list(self.alias.items()):
            if name == lose:
                self.alias[e] = keep
        self.alias[lose] = keep
        return keep

    def report(self) -> dict:
        return {
            "log": [list(r) for r in self.log],
            "alias": [[int(e), int(n)] for e, n in sorted(self.alias.items())],
            "jcbb_nodes": self.nodes,
            "jcbb_capped": self.capped,
        }


def renamed_maps(matcher: Optional[MapMatcher], held: list) -> list:
    """The held maps as the fusion takes them: renamed by ``matcher`` (hidden ids)."""
    return held if matcher is None else [matcher.renamed(M) for M in held]
