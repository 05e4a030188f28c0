r"""Every fusion checked before it is applied: the constraint residual and the anchors.

Pure numpy/scipy. :func:`maslam_robot.fusion.fuse` conditions the stacked maps ``Z = [F;
y]`` on the constraints ``d = J_D Z = 0`` (common entries coincide once ``b``'s points are
moved by the translation an anchor ``c0`` gives). It computes ``d`` and its exact
covariance ``P_dd`` (the maps are independent), and factors ``P_dd = V w V^T`` on its
support. Before it applies anything it hands them to a :class:`FusionCheck`; a fusion the
check fails raises :class:`FusionRefused` and changes nothing (the caller leaves that map
out, whole).

Two tests, both exact for independent Gaussian maps whose common entries truly coincide:

1. **Residual** (chi-square): ``NIS = d^T P_dd^+ d ~ chi2(r)``, ``r = rank(P_dd)`` (the
   support ``fuse`` keeps), computed from ``fuse``'s own factor ``P_dd^+ = f f^T``:
   ``NIS = |f^T d|^2``. Refused when ``NIS > chi2.ppf(probability, r)``.
2. **Anchors** (pairwise consistency, PCM: Mangelson et al. 2018): each common anchor
   ``c`` (origin, sighting, unique landmark) alone gives the translation
   ``t_c = F_c - y_c``, ``Cov(t_c, t_e) = P_F[c, e] + P_y[c, e]``. Two anchors are
   consistent when ``(t_c - t_e)^T Cov(t_c - t_e)^+ (t_c - t_e) <= chi2.ppf(probability,
   rank)``. PCM keeps the largest set of pairwise consistent anchors (a maximum clique
   of the consistency graph). When the anchors do not all fit, the outliers (the
   anchors outside that set) are marginalised out of ``M`` (their rows and columns
   deleted: the exact marginal of the rest) and the rest is fused, the residual test
   (1) deciding on what is left, if (:meth:`FusionCheck.anchor_outliers`): the largest
   set is the only one of its size (a tie says nothing about which side is wrong); no
   two outliers agree with each other; and the largest set outnumbers them by at least
   :data:`DROP_MARGIN` (3) anchors. The last two rules tell a gross error of one entry
   (a fiducial code on a second post, a sighting of the wrong robot: the outlier agrees
   with nothing, against the many anchors of a shared history) from a fault of a whole
   map: a sensor biased by ``b`` puts every landmark and every sighting that robot
   measures off by ``b``, while its pose and the others' sightings of it are right, so
   the anchors split into two groups, each consistent within itself; fusing either
   would bring in the map's new entries (its landmarks, or its origin) off by ``b`` with
   nothing left to test them against. Early on one group may hold a single anchor, and
   then only the margin keeps it from being outvoted by a group of two or three: with
   no margin (only "at least two anchors kept"), or a margin of 2, robot 2 of
   ``courtyard_biased`` had its landmark or map NEES outside the two-sided 99.9 % bounds
   on 113-131 of 1,000 rounds (seeds 0-9), against 44 when every inconsistent fusion
   was refused whole, and 46 with the margin of 3; the final maps of the other fault
   worlds are the same with every margin tried (``tools/fault_vs_clean.py``). Such a
   fusion is refused whole, and the reason names the anchors outside the largest set. A
   fusion applied without its outliers is counted once per map version and logged
   (``anchors_dropped``).

One anchor is no tie (:attr:`FusionCheck.min_anchors`, the world's ``tie_anchors``). With
hidden ids a fiducial's code and a sighting's identity are measurements that can be wrong
(a code read on a second post, a robot read as another), and a single anchor has nothing
to be checked against: it ties the frame wherever it says, with the confidence of a
correct one. So with ``landmark_ids: hidden`` (and in the fault worlds, which set
``tie_anchors: 2``) :func:`fusion.fuse` ties a map in only through at least two anchors
left pairwise consistent (two fiducials, a fiducial and a sighting, two sightings; a
relay is a map tied to another through two, whose anchors then count for the fused
map): with fewer it returns None, as with no anchor (the map waits; nothing is refused
or counted). Two anchors that disagree are refused (one against one, nothing says which
is wrong). With the oracle's ids one anchor ties (the paper's three ways), and nothing
changes. What it cost and fixed (``courtyard_twin_fiducial``: the honest robots' maps
wrong in rounds 13-19, NEES/dof about 26,000, until a sighting outvoted the code): the
README, "Landmarks without ids". What it does not fix: a biased sensor's anchors that
agree within the PCM gate (two sightings, one by each robot, whose disagreement by the
bias is under the 6.4-sigma gate while the poses are uncertain): the next section.

A biased sensor (:attr:`FusionCheck.bias_probability`, the world's ``bias_test``).
Model: robot ``k``'s sensor adds a constant ``beta`` to every offset it measures. In its
own map (:func:`measured_by_robot`) every entry it measured (landmarks, its sightings of
others) is then off by ``beta`` and every one of its own positions (its origin, another
robot's sighting of it) is not: against its own map alone ``beta`` is invisible (its
pose is right and every landmark agrees with it), and in a fusion it is a shift of the
measured entries against the others, ``d = d_0 + A beta`` with ``A`` stacking ``(s_c -
s_c0) I_2`` (:func:`bias_statistic`). Its generalised likelihood-ratio statistic is the
part of the whitened residual in the span of ``A``, ``chi2(2)`` for consistent maps: the
residual's NIS less the part no shift explains, so a shift is not diluted over the
residual's other dof. Why a test of its own, at the evaluation's level
(:data:`BIAS_PROBABILITY`, 99.9 %, not 1 - 1e-9): what a bias does to the fused map is
far larger than what it shows in the residual. Robot 3's origin against its own
landmarks is known to its map to 0.01 m, while the others see its bias only through
sightings 0.1 m apart (the poses' uncertainty): ``courtyard_biased`` seed 3, round 20,
robot 2 fused robot 3's map through two sightings (NIS 32.8 on 2 dof, tail probability
8e-8, under the gate of 41.4) and its map NEES went from 31 on 32 dof to 1,027 on 46.
Against that bias (noncentrality about 33) the test at 1 - 1e-9 has power 0.26, at 99.9
% 0.98 (the bias it detects with power 0.8, along this one: 0.63 m against 0.39 m). The
evaluation asks the honest maps inside the 99.9 % bounds on every round, so the robot
should refuse what that test would catch; the price, a false refusal in about one of
1,000 fusions where a bias can show, is why the test is a world option (the paper's
worlds do not set it and are bit for bit unchanged) and why it is only this 2-dof test,
not the residual's, that runs at that level.
Where the bias cannot show (``F`` and ``M`` share only what ``k`` measured, or only its
positions: ``A = 0``) the shift is a translation of ``k``'s frame, and its origin or its
landmarks would come in off by ``beta`` with nothing to test them against: like a single
anchor (below), that map waits (:meth:`FusionCheck.bias_observable`, through
:meth:`FusionCheck.ties`), until the two share a measurement of ``k`` and a position of
``k``. The robot's own map is not tested (:attr:`FusionCheck.own_robot`: it trusts its
own sensor), nor a fused map (its entries mix several robots' measurements): the other
robot's map is tested where it joins a held map or ours.

Why two tests: (1) sees every common entry jointly but, with many honest constraints, a
few gross ones are diluted over many degrees of freedom; (2) looks at each pair of
anchors alone (2 dof), so one wrong anchor among many stands out, and it says which. The
bias test, where a world sets it, is a third: the two dof along which one robot's
miscalibrated sensor moves the whole residual.

False alarms: in the paper's default mode (oracle ids, honest robots) nothing may be
refused, and every summary stays bit for bit what it was. A turn of a run fuses a few
maps, a run a few thousand, so the tests use ``probability = 1 - 1e-9``
(:data:`CHECK_PROBABILITY`): a false refusal in about one of 10^5 runs if the maps are
exactly Gaussian. A fault that matters is gross by comparison: a fiducial code on two
posts metres apart, a sensor biased by several sigma, a sighting of the wrong robot
(each far beyond 6 sigma once it is seen more than once).
"""

from __future__ import annotations

import contextlib
import functools
from dataclasses import dataclass, field
from typing import Optional

import numpy as np
from scipy import special
from scipy.stats import chi2

from . import entries
from .fusion import anchor_positions

CHECK_PROBABILITY = 1.0 - 1e-9
PCM_PROBABILITY = 1.0 - 1e-9
# anchors the largest consistent set must outnumber the outliers by to drop them
DROP_MARGIN = 3
# level of the sensor-bias test (bias_probability): the evaluation's, two-sided 99.9 %
BIAS_PROBABILITY = 1.0 - 1e-3


class FusionRefused(ValueError):
    """A fusion its check failed: nothing was changed; ``reason`` says why."""


@functools.lru_cache(maxsize=None)
def chi2_quantile(probability: float, dof: int) -> float:
    return float(chi2.ppf(probability, dof))


def chi2_tail(stat: float, dof: int) -> float:
    """``chi2.sf(stat, dof)``, the same value, without scipy.stats' argument handling
    (40x faster): its ``_sf`` is ``special.chdtrc(dof, stat)``, and below the support
    (``stat < 0``) it gives 1; any other ``dof`` than a positive integer goes to
    ``chi2.sf`` itself."""
    if not (isinstance(dof, (int, np.integer)) and dof > 0):
        return float(chi2.sf(stat, dof))
    return 1.0 if stat < 0.0 else float(special.chdtrc(dof, stat))


def residual_nis(d: np.ndarray, factor: np.ndarray) -> tuple[float, int]:
    """``(d^T P_dd^+ d, rank)`` from a factor ``P_dd^+ = factor factor^T``."""
    q = factor.T @ d
    return float(q @ q), int(factor.shape[1])


def _entry_columns_of(positions: list) -> np.ndarray:
    """:func:`entries.entry_columns` of every entry at ``positions``, concatenated."""
    starts = entries.POSE_DIM + entries.POINT_DIM * np.asarray(positions, dtype=np.intp)
    return (starts[:, None] + np.arange(entries.POINT_DIM)).ravel()


def pairwise_consistency(t: np.ndarray, C: np.ndarray, probability: float) -> np.ndarray:
    """Consistency graph of anchors: ``t`` (s, 2) their translations, ``C`` (2s, 2s) the
    covariance of the stacked ``t``. Returns a boolean (s, s) matrix, True on the
    diagonal."""
    s = t.shape[0]
    Cb = C.reshape(s, 2, s, 2).transpose(0, 2, 1, 3)  # Cb[i, j]: Cov(t_i, t_j)
    diag = Cb[np.arange(s), np.arange(s)]
    S = diag[:, None] + diag[None, :] - Cb - Cb.transpose(1, 0, 3, 2)  # Cov(t_i - t_j)
    e = t[:, None, :] - t[None, :, :]
    a, b, c = S[..., 0, 0], 0.5 * (S[..., 0, 1] + S[..., 1, 0]), S[..., 1, 1]
    det = a * c - b * b
    tr = a + c
    regular = det > 1e-12 * tr * tr  # both eigenvalues well above rounding: 2 dof
    safe = np.where(regular, det, 1.0)
    d2 = (c * e[..., 0] ** 2 - 2.0 * b * e[..., 0] * e[..., 1] + a * e[..., 1] ** 2) / safe
    ok = np.where(regular, d2 <= chi2_quantile(probability, 2), True)
    for i, j in zip(*np.nonzero(~regular)):  # rank-deficient pairs (rare): on the support
        if i < j:
            d2_ij, r = _pinv_d2(e[i, j], S[i, j])
            ok[i, j] = ok[j, i] = r == 0 or d2_ij <= chi2_quantile(probability, r)
    np.fill_diagonal(ok, True)
    return ok


def _pinv_d2(e: np.ndarray, S: np.ndarray) -> tuple[float, int]:
    """``e^T S^+ e`` and the rank of ``S`` (2x2, PSD), on its support; a direction of no
    variance must then hold exactly (to rounding)."""
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    keep = w > 1e-12 * max(float(w[-1]), 1e-300)
    q = V[:, keep].T @ e
    d2 = float(np.sum(q * q / w[keep]))
    off = V[:, ~keep].T @ e
    if off.size and float(np.max(np.abs(off))) > 1e-6:
        return float("inf"), max(int(keep.sum()), 1)
    return d2, int(keep.sum())


def measured_by_robot(X) -> Optional[dict]:
    """For a map built from one robot's sensors alone (its only origin its own): ``{entry
    id: 1 if the robot measured it (a landmark, its sighting of another robot), 0 if it is
    one of its own positions (its origin, another robot's sighting of it)}``; None for a
    fused map (another robot's origin in it)."""
    own = entries.origin_id(int(X.robot_id))
    out = {}
    for e, k in zip(X.ids.tolist(), X.kinds.tolist()):
        if k == entries.ORIGIN:
            if e != own:
                return None
            out[e] = 0
        elif k == entries.SIGHTING:
            out[e] = 0 if entries.sighting_robot(e) == X.robot_id else 1
        else:
            out[e] = 1
    return out


def bias_statistic(
    d: np.ndarray, factor: np.ndarray, measured: list, measured_c0: int
) -> tuple[float, int]:
    """The generalised likelihood-ratio statistic of a constant shift ``beta`` of one
    robot's measurements against its positions, and its dof (the rank of the shift's
    columns in the whitened residual, 0 or 2).

    ``d`` stacks ``d_c`` (2 rows per common entry but the anchor), ``measured[c]`` (0 or
    1) says whether that robot measured entry ``c``, ``measured_c0`` the anchor. A shift
    adds ``beta`` to every measured entry, so ``d_c`` moves by ``+-(s_c - s_c0) beta``:
    ``d = d_0 + A beta``, ``A`` stacking ``(s_c - s_c0) I_2`` (the sign is immaterial).
    Whitened (``q = f^T d``, ``a = f^T A``, ``P_dd^+ = f f^T``) the statistic is the part
    of ``|q|^2`` in the span of ``a``: ``q^T a (a^T a)^+ a^T q ~ chi2(rank a)`` when the
    maps are consistent (and never more than the residual's NIS)."""
    s = np.asarray(measured, dtype=float) - float(measured_c0)
    A = np.kron(s[:, None], np.eye(2))  # (2 nc, 2)
    a = factor.T @ A
    q = factor.T @ d
    u, sv, _ = np.linalg.svd(a, full_matrices=False)
    keep = sv > 1e-9 * max(float(sv[0]) if sv.size else 0.0, 1e-300)
    proj = u[:, keep].T @ q
    return float(proj @ proj), int(keep.sum())


def maximum_clique(ok: np.ndarray) -> list:
    """A largest set of vertices pairwise joined in ``ok`` (the lowest-numbered one among
    the largest, so deterministic)."""
    return maximum_cliques(ok)[0]


def maximum_cliques(ok: np.ndarray) -> list:
    """Every largest set of vertices pairwise joined in ``ok``, each sorted, in order
    (Bron-Kerbosch with pivoting enumerates every maximal clique once)."""
    n = ok.shape[0]
    nbr = [set(np.flatnonzero(ok[i]).tolist()) - {i} for i in range(n)]
    found: list = []

    def expand(R, P, X):
        if not P and not X:
            if not found or len(R) > len(found[0]):
                found[:] = [sorted(R)]
            elif len(R) == len(found[0]):
                found.append(sorted(R))
            return
        if found and len(R) + len(P) < len(found[0]):
            return
        pivot = max(P | X, key=lambda u: len(nbr[u] & P))
        for v in sorted(P - nbr[pivot]):
            expand(R | {v}, P & nbr[v], X & nbr[v])
            P = P - {v}
            X = X | {v}

    expand(set(), set(range(n)), set())
    return sorted(found)


@dataclass
class FusionCheck:
    """The check :func:`fusion.fuse` calls before it applies a fusion (module docstring).

    ``refused``: ``{(robot, version): reason}`` of the maps refused so far (a map is
    refused once however often it is fused again); ``worst``: the smallest tail
    probability seen by either test (how close an accepted fusion came)."""

    probability: float = CHECK_PROBABILITY
    pcm_probability: float = PCM_PROBABILITY
    refused: dict = field(default_factory=dict)
    worst: float = 1.0
    # True: fuse without the anchors outside the one largest consistent set
    # (anchor_outliers); False: refuse such a fusion whole (the first version's rule)
    drop_outliers: bool = True
    drop_margin: int = DROP_MARGIN
    dropped: dict = field(default_factory=dict)  # {(robot, version): reason}
    # anchors (pairwise consistent, after the outliers are left out) a fusion needs to
    # tie two frames: 1 with the oracle's ids (the paper's three ways), 2 with hidden ids
    # (module docstring, "One anchor is no tie")
    min_anchors: int = 1
    # the sensor-bias test (module docstring, "A biased sensor"): its level, None: off
    bias_probability: Optional[float] = None
    # whose map the robot holds as its own (trusted: its bias is not tested); None: none
    own_robot: Optional[int] = None

    def __call__(self, F, M, c0: int, d: np.ndarray, factor: np.ndarray) -> None:
        """Raise :class:`FusionRefused` if fusing ``M`` into ``F`` (anchor ``c0``, residual
        ``d`` with ``P_dd^+ = factor factor^T``) fails a test."""
        reason = (
            self.anchor_reason(F, M)
            or self.residual_reason(d, factor)
            or self.bias_reason(F, M, c0, d, factor)
        )
        if reason is not None:
            self._refuse(M, reason)

    def _bias_sources(self, F, M) -> list:
        """``[(map, measured_by_robot(map))]`` of the maps whose robot's bias is tested:
        those of ``F`` and ``M`` built from one robot's sensors, but the robot's own."""
        if self.bias_probability is None:
            return []
        out = []
        for X in (M, F):
            if self.own_robot is not None and int(X.robot_id) == self.own_robot:
                continue
            measured = measured_by_robot(X)
            if measured is not None:
                out.append((X, measured))
        return out

    def bias_statistics(self, F, M, c0: int, d: np.ndarray, factor: np.ndarray) -> list:
        """``[(robot, statistic, dof)]``: :func:`bias_statistic` of each tested robot."""
        sources = self._bias_sources(F, M)
        if not sources or factor.shape[1] == 0:
            return []
        f_index = F.index()
        common = [e for e in M.ids.tolist() if e in f_index and e != c0]
        return [
            (int(X.robot_id),)
            + bias_statistic(d, factor, [measured[e] for e in common], measured[c0])
            for X, measured in sources
        ]

    def bias_reason(self, F, M, c0: int, d: np.ndarray, factor: np.ndarray) -> Optional[str]:
        """Why a robot's measurements look shifted against its positions (None when they do
        not): :func:`bias_statistic` over ``chi2(bias_probability, rank)``."""
        for robot, stat, dof in self.bias_statistics(F, M, c0, d, factor):
            if dof == 0:
                continue
            assert self.bias_probability is not None
            why = self.chi2_failure(
                stat,
                dof,
                self.bias_probability,
                f"robot {robot}'s measurements shifted against its positions (sensor bias):",
            )
            if why is not None:
                return why
        return None

    def bias_observable(self, F, M) -> bool:
        """Whether every tested robot's bias shows in the residual: ``F`` and ``M`` share
        both an entry that robot measured and one of its positions (else a shift of its
        measurements is a translation of its frame, and its origin would come in off by
        it, untested)."""
        sources = self._bias_sources(F, M)
        if not sources:
            return True
        f_index = F.index()
        common = [e for e in M.ids.tolist() if e in f_index]
        for _, measured in sources:
            if len({measured[e] for e in common}) < 2:
                return False
        return True

    def chi2_failure(self, stat: float, dof: int, probability: float, what: str) -> Optional[str]:
        """``what`` with ``stat`` over ``chi2(probability, dof)`` when ``stat`` exceeds that
        quantile, else None; the tail probability is kept in ``worst`` either way."""
        self.worst = min(self.worst, chi2_tail(stat, dof))
        if stat > chi2_quantile(probability, dof):
            return f"{what} {stat:.4g} over chi2({probability:.10g}, {dof})"
        return None

    def _refuse(self, M, reason: str) -> None:
        raise FusionRefused(self.record_refused(M, reason))

    def record_refused(self, M, reason: str) -> str:
        """Count and keep a refusal of ``M`` (once per map version); the full reason."""
        key = (int(M.robot_id), int(M.version))
        full = f"fusion of robot {M.robot_id}'s map (version {M.version}) refused: {reason}"
        self.refused.setdefault(key, full)  # in order of first refusal (new_reasons)
        return full

    def residual_reason(self, d: np.ndarray, factor: np.ndarray) -> Optional[str]:
        nis, dof = residual_nis(d, factor)
        if dof == 0:
            return None
        return self.chi2_failure(nis, dof, self.probability, "constraint residual NIS")

    @contextlib.contextmanager
    def one_fusion(self):
        """The scope of one :func:`maslam_robot.fusion.fuse` call: it reads its maps and
        changes none, so :meth:`anchor_graph` of a pair of them (the outliers, the tie,
        the check of the same ``F`` and ``M``) is computed once in it, the same result."""
        self._graphs: Optional[dict] = {}
        try:
            yield
        finally:
            self._graphs = None

    def anchor_graph(self, F, M) -> tuple[list, Optional[np.ndarray]]:
        """The anchors ``F`` and ``M`` share and their consistency graph (None when there
        are fewer than two); within :meth:`one_fusion`, once per pair of maps."""
        graphs = getattr(self, "_graphs", None)
        if graphs is None:
            return self._anchor_graph(F, M)
        kept = graphs.get((id(F), id(M)))  # the maps are held: their ids stay theirs
        if kept is None:
            kept = graphs[(id(F), id(M))] = (F, M, self._anchor_graph(F, M))
        return kept[2]

    def _anchor_graph(self, F, M) -> tuple[list, Optional[np.ndarray]]:
        f_index, m_index = F.index(), M.index()
        # M's entries of an anchor kind (a few of its landmarks), in M's order
        at = anchor_positions(M.kinds)  # origins, sightings, unique landmarks
        common = [
            e
            for e, k in zip(M.ids[at].tolist(), M.kinds[at].tolist())
            if e in f_index and int(F.kinds[f_index[e]]) == k
        ]
        if len(common) < 2:
            return common, None
        # the entry_columns of each common entry, in F and in M
        fc = _entry_columns_of([f_index[e] for e in common])
        mc = _entry_columns_of([m_index[e] for e in common])
        t = (F.x[fc] - M.x[mc]).reshape(-1, 2)
        C = F.P[fc[:, None], fc] + M.P[mc[:, None], mc]
        return common, pairwise_consistency(t, C, self.pcm_probability)

    def anchor_reason(self, F, M) -> Optional[str]:
        """Why the anchors do not all fit (None when they do)."""
        common, ok = self.anchor_graph(F, M)
        if ok is None or ok.all():
            return None
        clique = set(maximum_clique(ok))
        out = [common[i] for i in range(len(common)) if i not in clique]
        return (
            f"anchors pairwise inconsistent (PCM): {len(out)} of {len(common)} outside the "
            f"largest consistent set, e.g. {out[:3]}"
        )

    def anchor_outliers(self, F, M) -> list:
        """The anchors to leave out of fusing ``M`` into ``F``: those outside the largest
        pairwise-consistent set, when there is exactly one such set, it outnumbers them
        by at least ``drop_margin``, and no two of them agree with each other (module
        docstring). Otherwise, if the anchors do not all fit, the fusion is refused whole
        (:class:`FusionRefused`, counted and logged as usual)."""
        if not self.drop_outliers:
            return []
        common, ok = self.anchor_graph(F, M)
        if ok is None or ok.all():
            return []
        out, droppable, cliques = self.outliers(ok)
        if droppable:
            return [common[i] for i in out]
        reason = self.anchor_reason(F, M)
        assert reason is not None
        if len(cliques) > 1:
            reason += f" (and {len(cliques)} sets of {len(cliques[0])} tie)"
        self._refuse(M, reason)
        return []  # not reached

    def outliers(self, ok: np.ndarray) -> tuple[list, bool, list]:
        """For the consistency graph ``ok`` of some common entries: ``(out, droppable,
        cliques)``, the indices outside the largest pairwise-consistent set, whether
        they may be left out (exactly one such set, outnumbering them by at least
        ``drop_margin``, and no two of them agreeing with each other; else the fusion
        is refused whole) and the maximum cliques."""
        cliques = maximum_cliques(ok)
        out = [i for i in range(len(ok)) if i not in set(cliques[0])]
        # Outliers that agree with each other are a second explanation of the
        # translation (a biased sensor splits the anchors into two such groups: its own
        # measurements and the others' of it), not a gross error of one entry.
        agree = any(ok[i, j] for n, i in enumerate(out) for j in out[n + 1 :])
        droppable = (
            len(cliques) == 1 and len(cliques[0]) >= len(out) + self.drop_margin and not agree
        )
        return out, droppable, cliques

    def ties(self, F, M) -> bool:
        """Whether ``F`` and ``M`` share the :attr:`min_anchors` anchors a fusion needs
        (called on ``M`` without its outliers, so those left are pairwise consistent)."""
        if self.min_anchors > 1 and len(self.anchor_graph(F, M)[0]) < self.min_anchors:
            return False
        return self.bias_observable(F, M)

    def record_dropped(self, M, dropped: list) -> None:
        """A fusion applied without the anchors ``dropped`` (counted once per map
        version, like a refusal)."""
        key = (int(M.robot_id), int(M.version))
        self.dropped.setdefault(
            key,
            f"fusion of robot {M.robot_id}'s map (version {M.version}) without anchors "
            f"{sorted(dropped)[:3]}: outside the largest pairwise-consistent set (PCM)",
        )

    def dropped_count(self) -> int:
        return len(self.dropped)

    def dropped_reasons(self) -> list:
        return [self.dropped[k] for k in sorted(self.dropped)][:100]

    def new_dropped(self, since: int) -> list:
        return list(self.dropped.values())[since:]

    def count(self) -> int:
        return len(self.refused)

    def new_reasons(self, since: int) -> list:
        """Reasons of the maps refused after the first ``since`` (to log them)."""
        return list(self.refused.values())[since:]

    def reasons(self) -> list:
        return [self.refused[k] for k in sorted(self.refused)][:100]
