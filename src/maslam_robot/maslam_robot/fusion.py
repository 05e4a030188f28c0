"""Fusing another robot's map into ours: exact change of frame, exact covariances.

Frames and notation
-------------------
Every robot ``a`` estimates in its own frame: origin at its true start, axes
world-aligned (compass assumption), so frames differ by a translation only.
The translation is ``t_b = O_b^a``: robot ``b``'s origin in ``a``'s frame. Any point
``e`` satisfies ``e^a = e^b + t_b`` exactly.

A map is a :class:`GaussianMap`: ``x = [pose (3); p_1 (2); p_2 (2) ...]`` with entry ids
and kinds (see :mod:`maslam_robot.entries`) and the full covariance ``P``.
Robot ``b``'s own origin is an entry of its map (id ``-b``, at 0 with zero variance),
so ``t_b`` is simply the position of entry ``-b`` in ``a``'s frame.

Fusion of map ``M_b`` into estimate ``F`` (in ``a``'s frame), when the two are
independent (``M_b`` built from ``b``'s sensors only, ``F`` from others)
-----------------------------------------------------------------------------------
Stack ``Z = [F; y]`` with ``y`` = ``b``'s points (pose dropped: it moves), covariance
``blockdiag(P_F, P_y)``. Pick an *anchor* ``c0``, an entry both know that may tie two
frames together (``b``'s origin, a robot-robot sighting, or a ``unique`` landmark;
paper 2.2.1, the three ways). Then, linearly in ``Z``:

- new entries ``e`` (only ``b`` knows them, its origin among them):
  ``e^a = y_e + t``, with ``t = c0^a - y_c0`` (paper 3.3.3, corrected: no ``s_b^b`` term,
  and the correlation inside ``P_b`` is carried, not dropped);
- every other common entry ``c`` gives a constraint that is zero in truth:
  ``d_c = (c^a - y_c) - (c0^a - y_c0)``.

So ``U = J_U Z`` (our entries, then the new ones) and ``d = J_D Z``; their joint
covariance follows from ``J blockdiag(P_F, P_y) J^T`` (no hand-derived entries), and
conditioning ``U`` on ``d = 0`` is the exact Bayesian fusion (flat prior on ``t``):
``U+ = U - P_Ud P_dd^-1 d``, ``P_U+ = P_UU - P_Ud P_dd^-1 P_dU``.
With ``c0`` a sighting this is the paper's ``O_b = s_a + m - s_b`` (3.3.2), with exact
cross-covariances; with ``-b`` already in ``F`` (a later exchange) it is the paper's
2.2.3 measurement ``y_c = c^a - O_b``, with ``R`` = ``b``'s correlated covariance,
refining both the landmarks and ``O_b``.

The result is exact only if ``F`` and ``M_b`` are independent. The default policy
(``exact``, see :mod:`maslam_robot.core`) guarantees that: each robot only sends maps
built from one robot's sensors, and a receiver replaces, never adds, its copy, then
fuses the pieces again (:func:`fuse_all`; :class:`IncrementalFusion` keeps what did
not change fused, and gives the same map up to rounding). The ``naive`` policy (the
paper's) fuses each reply into a running estimate that is itself sent on: the same
information is counted again and again (data incest), and the map becomes
over-confident.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping, Optional

import numpy as np

from . import entries

ANCHOR_KINDS = (entries.ORIGIN, entries.SIGHTING, entries.UNIQUE_LANDMARK)
_ANCHOR_PRIORITY = {entries.ORIGIN: 0, entries.SIGHTING: 1, entries.UNIQUE_LANDMARK: 2}


@dataclass
class GaussianMap:
    """A map in one robot's frame: pose, 2-D entries, full covariance.

    ``robot_id`` is whose frame (and, for exchanged maps, whose sensors);
    ``version`` the round at which this snapshot was taken.
    """

    robot_id: int
    version: int
    x: np.ndarray  # (3 + 2m,)
    P: np.ndarray  # (n, n)
    ids: np.ndarray  # (m,) int64
    kinds: np.ndarray  # (m,) uint8
    # (m, 3): radius, half_extent_x, half_extent_y; None: zeros (set by __post_init__)
    shapes: Optional[np.ndarray] = field(default=None)

    def __post_init__(self):
        self.x = np.asarray(self.x, dtype=float)
        self.P = np.asarray(self.P, dtype=float)
        self.ids = np.asarray(self.ids, dtype=np.int64).reshape(-1)
        self.kinds = np.asarray(self.kinds, dtype=np.uint8).reshape(-1)
        if self.shapes is None:
            self.shapes = np.zeros((len(self.ids), 3))
        self.shapes = np.asarray(self.shapes, dtype=float).reshape(-1, 3)

    @property
    def m(self) -> int:
        return len(self.ids)

    @property
    def n(self) -> int:
        return entries.state_dim(len(self.ids))

    def index(self) -> Mapping[int, int]:
        """``{entry id: position}``, read-only. Kept while ``ids`` is the same array
        holding the same values (compared byte for byte: an array changed in place, or
        another one assigned, is indexed anew), so always what a new index would be."""
        ids = self.ids
        if not isinstance(ids, np.ndarray):
            return MappingProxyType({int(e): i for i, e in enumerate(ids)})
        kept = self.__dict__.get("_index")
        if kept is None or kept[0] is not ids or kept[1] != ids.tobytes():
            kept = (ids, ids.tobytes(), {int(e): i for i, e in enumerate(ids)})
            self.__dict__["_index"] = kept  # (a plain dict: copies and pickles of the map)
        return MappingProxyType(kept[2])

    def _keep_index(self, index: dict) -> None:
        """Keep ``index`` (what :meth:`index` would build: the caller's word) as this map's
        index, so that a fused map extending another's does not index every entry anew."""
        self.__dict__["_index"] = (self.ids, self.ids.tobytes(), index)

    def __getstate__(self):
        """Copies and pickles without the kept index (a cache: built again when asked)."""
        state = dict(self.__dict__)
        state.pop("_index", None)
        return state

    def point(self, entry_id: int) -> np.ndarray:
        i = self.index()[int(entry_id)]
        return self.x[entries.entry_slice(i)]

    def block(self, entry_id: int) -> np.ndarray:
        i = self.index()[int(entry_id)]
        s = entries.entry_slice(i)
        return self.P[s, s]

    def entry_blocks(self) -> np.ndarray:
        """``(m, 2, 2)``: the covariance block of every entry (its marginal)."""
        two = _entry_rows(self.m)
        return self.P[two[:, :, None], two[:, None, :]]

    def pose_block(self) -> np.ndarray:
        """``(3, 3)``: the pose's covariance."""
        return self.P[: entries.POSE_DIM, : entries.POSE_DIM]

    def copy(self) -> "GaussianMap":
        assert self.shapes is not None  # __post_init__ made it an array
        return GaussianMap(
            self.robot_id,
            self.version,
            self.x.copy(),
            self.P.copy(),
            self.ids.copy(),
            self.kinds.copy(),
            self.shapes.copy(),
        )

    def payload_bytes(self) -> int:
        """Bytes of the arrays this map puts on the wire (x, P, ids, kinds, shapes)."""
        return 8 * (self.n + self.n * self.n + self.m + 3 * self.m) + self.m + 16


def _entry_rows(m: int) -> np.ndarray:
    """``(m, 2)``: the state rows of each of ``m`` entries."""
    return entries.POSE_DIM + entries.POINT_DIM * np.arange(m)[:, None] + np.arange(2)


class LazyCovarianceMap(GaussianMap):
    """A fused map whose full covariance is formed only when first read (``P``), its
    marginals (:meth:`entry_blocks`, :meth:`pose_block`) without it (``sharing:
    lean``: a turn reads only those). ``P`` is then the very matrix the eager fusion
    forms; the blocks equal its blocks up to rounding."""

    def __init__(self, robot_id, version, x, ids, kinds, shapes, make_P, pose, blocks):
        self._make_P = make_P
        self._P: Optional[np.ndarray] = None
        self._pose = np.asarray(pose, dtype=float)
        self._blocks = np.asarray(blocks, dtype=float)
        self.robot_id = robot_id
        self.version = version
        self.x = np.asarray(x, dtype=float)
        self.ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        self.kinds = np.asarray(kinds, dtype=np.uint8).reshape(-1)
        self.shapes = np.asarray(shapes, dtype=float).reshape(-1, 3)

    @property
    def P(self) -> np.ndarray:
        if self._P is None:
            self._P = np.asarray(self._make_P(), dtype=float)
            self._make_P = None
        return self._P

    @P.setter
    def P(self, value) -> None:
        self._P = np.asarray(value, dtype=float)

    @property
    def formed(self) -> bool:
        """Whether the full covariance was formed (read) yet."""
        return self._P is not None

    def entry_blocks(self) -> np.ndarray:
        if self._P is not None:
            return GaussianMap.entry_blocks(self)
        return self._blocks

    def pose_block(self) -> np.ndarray:
        if self._P is not None:
            return GaussianMap.pose_block(self)
        return self._pose

    def permuted(self, positions: np.ndarray, shapes: np.ndarray) -> "LazyCovarianceMap":
        """:func:`_entries_at` of this map, lazily too."""
        positions = np.asarray(positions, dtype=np.intp)
        cols = _state_columns(positions)
        base = self
        same = bool(np.array_equal(positions, np.arange(self.m)))  # no copy of P then
        return LazyCovarianceMap(
            self.robot_id, self.version, self.x[cols], self.ids[positions],
            self.kinds[positions], shapes,
            (lambda: base.P) if same else (lambda: base.P[np.ix_(cols, cols)]),
            self._pose, self._blocks[positions],
        )  # fmt: skip


class MapError(ValueError):
    """A map that must not be fused (inconsistent sizes, non-finite, not PSD, ...)."""


def validate_map(M: GaussianMap, psd_tol: float = 1e-9) -> None:
    """Raise :class:`MapError` with a reason if ``M`` is not a well-formed Gaussian map."""
    n = M.n
    if M.x.shape != (n,):
        raise MapError(f"x has {M.x.size} values, {n} expected for {M.m} entries")
    if M.P.shape != (n, n):
        raise MapError(f"covariance is {M.P.shape}, ({n}, {n}) expected")
    assert M.shapes is not None  # __post_init__ made it an array
    if M.kinds.shape != M.ids.shape or M.shapes.shape != (M.m, 3):
        raise MapError("ids, kinds and shapes lengths differ")
    if not (
        np.all(np.isfinite(M.x)) and np.all(np.isfinite(M.P)) and np.all(np.isfinite(M.shapes))
    ):
        raise MapError("non-finite value")
    if len(set(M.ids.tolist())) != M.m:
        raise MapError("duplicate entry ids")
    if np.any(M.kinds > entries.SIGHTING):
        raise MapError("unknown entry kind")
    for e, k in zip(M.ids.tolist(), M.kinds.tolist()):
        if entries.is_landmark_kind(k) and e <= 0:
            raise MapError(f"landmark id {e} must be > 0")
        if not entries.is_landmark_kind(k) and e >= 0:
            raise MapError(f"{entries.KIND_NAMES[k]} id {e} must be < 0")
    scale = max(1.0, float(np.max(np.abs(M.P)))) if n else 1.0
    if scale > 1e150:  # no real map is that uncertain; and P + P^T would overflow below
        raise MapError(f"covariance entries of magnitude {scale:.3g}")
    if np.max(np.abs(M.P - M.P.T)) > psd_tol * scale:
        raise MapError("covariance not symmetric")
    if n:
        w_min = float(np.linalg.eigvalsh(0.5 * (M.P + M.P.T))[0])
        if w_min < -psd_tol * scale:
            raise MapError(f"covariance not positive semi-definite (eigenvalue {w_min:.3g})")
    own = entries.origin_id(M.robot_id)
    idx = M.index()
    if own not in idx:
        raise MapError(f"map of robot {M.robot_id} lacks its own origin entry {own}")


def choose_anchor(F: GaussianMap, M: GaussianMap, allowed=ANCHOR_KINDS, f_index=None):
    """Common entry to tie the frames (id, kind), or None. Deterministic.

    ``f_index``: ``F.index()`` when the caller has it already."""
    f_index = F.index() if f_index is None else f_index
    best = None
    # only entries of an allowed kind can anchor (a few among the landmarks)
    candidates = anchor_positions(M.kinds, allowed).tolist()
    hits = []  # (position in M, position in F, id, kind) of the common anchors
    for j, e, k in zip(candidates, M.ids[candidates].tolist(), M.kinds[candidates].tolist()):
        i = f_index.get(e)
        if i is None or k not in allowed or F.kinds[i] != k:
            continue
        hits.append((j, i, e, k))
    if not hits:
        return None
    # spread: the traces of both 2 x 2 blocks, each its two variances added (as np.trace
    # adds them), then the two added; for all common anchors at once
    starts = np.array([(entries.entry_start(i), entries.entry_start(j)) for j, i, _, _ in hits])
    f_diag, m_diag = np.diagonal(F.P), np.diagonal(M.P)
    f_trace = f_diag[starts[:, 0]] + f_diag[starts[:, 0] + 1]
    m_trace = m_diag[starts[:, 1]] + m_diag[starts[:, 1] + 1]
    for (_, _, e, k), spread in zip(hits, (f_trace + m_trace).tolist()):
        key = (_ANCHOR_PRIORITY[k], spread, e)
        if best is None or key < best[0]:
            best = (key, e, k)
    assert best is not None
    return best[1], best[2]


def anchor_positions(kinds, allowed=ANCHOR_KINDS) -> np.ndarray:
    """Positions of the entries whose kind is one of ``allowed``, in order (uint8 kinds,
    as maps hold them, by table, not entry by entry)."""
    kinds = np.asarray(kinds)
    if kinds.dtype == np.uint8:
        return np.flatnonzero(_kind_table(tuple(allowed))[kinds])
    return np.flatnonzero(np.isin(kinds, list(allowed)))


@functools.lru_cache(maxsize=None)
def _kind_table(kinds: tuple) -> np.ndarray:
    """``table[k]``: whether entry kind ``k`` (uint8) is one of ``kinds``."""
    table = np.zeros(256, dtype=bool)
    table[[k for k in kinds if 0 <= k < 256]] = True
    table.flags.writeable = False
    return table


def _columns(starts) -> np.ndarray:
    """State columns of 2-D points that start at ``starts``: [s0, s0 + 1, s1, s1 + 1, ...]."""
    return (np.asarray(starts, dtype=np.intp)[:, None] + np.arange(2)).ravel()


def _block_diag(blocks: list) -> np.ndarray:
    """The square blocks on the diagonal of a zero matrix."""
    n = sum(len(b) for b in blocks)
    out = np.zeros((n, n))
    i = 0
    for b in blocks:
        out[i : i + len(b), i : i + len(b)] = b
        i += len(b)
    return out


def without_entries(M: GaussianMap, drop) -> GaussianMap:
    """``M`` with the entries ``drop`` marginalised out (a Gaussian's marginal: their rows
    and columns deleted); the same robot and version."""
    drop = set(int(e) for e in drop)
    keep = np.array([i for i, e in enumerate(M.ids.tolist()) if e not in drop], dtype=np.intp)
    assert M.shapes is not None  # __post_init__ made it an array
    return _entries_at(M, keep, M.shapes[keep])


def _state_columns(positions) -> np.ndarray:
    """State columns of the pose and of the entries at ``positions`` (0-based)."""
    starts = [entries.entry_start(i) for i in positions]
    return np.concatenate([np.arange(entries.POSE_DIM), _columns(starts)]).astype(np.intp)


def _entries_at(M: GaussianMap, positions: np.ndarray, shapes: np.ndarray) -> GaussianMap:
    """The pose and ``M``'s entries at ``positions`` (0-based entry indices), in that
    order, with ``shapes``: rows and columns picked, so a marginal or a permutation."""
    if isinstance(M, LazyCovarianceMap) and not M.formed:
        return M.permuted(positions, shapes)
    cols = _state_columns(positions)
    return GaussianMap(
        M.robot_id,
        M.version,
        M.x[cols],
        M.P[np.ix_(cols, cols)],
        M.ids[positions],
        M.kinds[positions],
        shapes,
    )


def fuse(F: GaussianMap, M: GaussianMap, anchor_kinds=ANCHOR_KINDS, check=None, lazy=False):
    """Fuse independent map ``M`` (``b``'s frame) into ``F`` (``a``'s frame).

    Returns ``(fused, anchor_id)`` or ``None`` when no anchor ties the frames yet.
    ``fused`` keeps ``F``'s pose and entries first, in order, then ``M``'s new entries
    (``b``'s origin among them) in ``M``'s order.

    The linear maps ``J_U``, ``J_D`` of the module docstring are applied by their
    structure, never built: every row of them copies one entry or takes a difference of
    two, so ``J P_Z J^T`` is read off ``P_F`` and ``P_y`` block by block (``P_y``
    symmetric, as :func:`validate_map` checks). With ``y_rel_j = y_j - y_c0`` (b's
    entries seen from the anchor):

    - ``U = [F.x; F_c0 + y_rel_new]``, ``P_UU = blockdiag(P_F, P_y[new, new])`` plus a
      rank-4 term (the anchor's covariance, repeated on every new entry);
    - ``d_c = (F_c - F_c0) - y_rel_c``; ``K = Cov(F.x, F_c - F_c0)``;
      ``P_dd = K[c] - K[c0] + Cov(y_rel_c)``; ``P_Ud = [K; K[c0] - Cov(y_rel_new, y_rel_c)]``;
    - ``P_U+ = P_UU - W W^T`` with ``W = P_Ud P_dd^{-1/2}``, added with the rank-4 term
      in one product.

    Cost O(n_U^2 r) for ``r`` constraint rows, not the O(n_U (n_F + n_y)^2) of the dense
    products.

    ``check(F, M, c0, d, factor)`` (:class:`maslam_robot.fusion_check.FusionCheck`), when
    given, sees the residual ``d`` and the factor of ``P_dd^+`` before anything is applied,
    and may raise to refuse the fusion. If it has ``anchor_outliers(F, M)`` (the
    anchors outside the largest pairwise-consistent set), those entries of ``M`` are
    marginalised out first, the rest is fused and checked as usual, and
    ``check.record_dropped`` is told once the fusion passed. A check with
    ``one_fusion()`` (a context manager) has the call run inside it.

    ``lazy``: the fused map is a :class:`LazyCovarianceMap`: its marginals at once, in
    O(n_U q^2) for the q columns of the update, its full covariance (the same matrix)
    when first read.
    """
    scope = getattr(check, "one_fusion", None)
    if scope is None:
        return _fuse_maps(F, M, anchor_kinds, check, lazy)
    with scope():
        return _fuse_maps(F, M, anchor_kinds, check, lazy)


def _fuse_maps(F: GaussianMap, M: GaussianMap, anchor_kinds, check, lazy):
    """The body of :func:`fuse`."""
    f_index = F.index()
    dropped: list = []
    outliers = getattr(check, "anchor_outliers", None)
    if outliers is not None:
        # The anchors outside the one largest pairwise-consistent set are left out of this
        # fusion (marginalised from M: their rows and columns deleted); ambiguity raises.
        dropped = outliers(F, M)
        if dropped:
            M = without_entries(M, dropped)
    ties = getattr(check, "ties", None)
    if ties is not None and not ties(F, M):
        return None  # fewer anchors than the check asks for (min_anchors): no tie yet
    anchor = choose_anchor(F, M, anchor_kinds, f_index)
    if anchor is None:
        return None
    c0 = anchor[0]
    nF = F.n
    # Which of b's entries we know (common) and which are new to us.
    m_ids = M.ids.tolist()
    at_f = np.array([f_index.get(e, -1) for e in m_ids], dtype=np.intp)  # -1: new to F
    known = at_f >= 0
    new = np.flatnonzero(~known)
    clash = np.flatnonzero(known)
    clash = clash[F.kinds[at_f[clash]] != M.kinds[clash]]
    if len(clash):  # the first entry (in M's order) whose kinds differ
        j = int(clash[0])
        i, e, k = int(at_f[j]), m_ids[j], int(M.kinds[j])
        raise MapError(
            f"entry {e} is a {entries.KIND_NAMES[int(F.kinds[i])]} here "
            f"but a {entries.KIND_NAMES[k]} in robot {M.robot_id}'s map"
        )
    common_m = np.flatnonzero(known & (M.ids != c0))  # b's common entries but c0 ...
    common_f = at_f[common_m]  # ... and where F holds them
    j0 = M.index()[c0]
    i0 = f_index[c0]
    a0 = _columns([entries.entry_start(i0)])  # c0 in F's state
    b0 = _columns([2 * j0])  # c0 in y = M.x[3:]
    y = M.x[3:]
    P_y = M.P[3:, 3:]
    nn, nc = len(new), len(common_f)
    yn = _columns(2 * new)  # b's new entries in y
    yc = _columns(2 * common_m)  # b's common ones
    fc = _columns(entries.POSE_DIM + entries.POINT_DIM * common_f)  # ... and in F
    nU = nF + 2 * nn
    F_P = F.P
    F_a0 = F_P[:, a0]
    P00 = P_y[b0[:, None], b0]
    # U = [F.x; F_c0 + y_rel_new] with y_rel = y_j - y_c0 (b's entries seen from the
    # anchor). Its covariance is blockdiag(P_F, P_y[new, new]) plus
    # G L^T + L G^T + L (P_F[c0, c0] + P_y[c0, c0]) L^T, where L (nU x 2) repeats I_2
    # on every new entry's rows and G = [P_F[:, c0]; -P_y[new, c0]]: the anchor's part,
    # a rank-4 term added below together with the rank-r update of the conditioning.
    U = np.empty(nU)
    U[:nF] = F.x
    U[nF:] = (y[yn].reshape(nn, 2) - y[b0] + F.x[a0]).ravel()

    def base_covariance() -> np.ndarray:  # blockdiag(P_F, P_y[new, new])
        P_U = np.empty((nU, nU))  # every element written once (no zeroing of all first)
        P_U[:nF, :nF] = F_P
        P_U[:nF, nF:] = 0.0
        P_U[nF:, :nF] = 0.0
        P_U[nF:, nF:] = P_y[yn[:, None], yn]
        return P_U

    c_n = P_y[yn[:, None], b0]  # Cov(y_new, y_c0)
    G = np.concatenate([F_a0, -c_n])
    L = np.zeros((nU, 2))
    L[nF:].reshape(nn, 2, 2)[...] = np.eye(2)  # I_2 on every new entry's rows
    Z = [G, L]
    S0 = np.zeros((4, 4))  # [[0, I], [I, P_F[c0, c0] + P_y[c0, c0]]]
    S0[0, 2] = S0[1, 3] = S0[2, 0] = S0[3, 1] = 1.0
    S0[2:, 2:] = F_P[a0[:, None], a0] + P00
    S = [S0]
    if nc:
        # d_c = (F_c - F_c0) - (y_c - y_c0); K = Cov(F.x, F_c - F_c0); Q = Cov(y_rel).
        # (The subtractions broadcast what np.tile would repeat: the same operations,
        # in the same order, on the same values.)
        K = F_P[:, fc]
        K.reshape(nF, nc, 2)[...] -= F_a0[:, None, :]
        c_c = P_y[yc[:, None], b0]  # Cov(y_c, y_c0)
        Q_cc = P_y[yc[:, None], yc]
        Q_cc.reshape(2 * nc, nc, 2)[...] -= c_c[:, None, :]
        Q_cc.reshape(nc, 2, 2 * nc)[...] -= c_c.T[None]
        Q_cc.reshape(nc, 2, nc, 2)[...] += P00[None, :, None, :]
        Q_nc = P_y[yn[:, None], yc]
        Q_nc.reshape(2 * nn, nc, 2)[...] -= c_n[:, None, :]
        Q_nc.reshape(nn, 2, 2 * nc)[...] -= c_c.T[None]
        Q_nc.reshape(nn, 2, nc, 2)[...] += P00[None, :, None, :]
        d = (F.x[fc].reshape(nc, 2) - F.x[a0]).ravel() - (y[yc].reshape(nc, 2) - y[b0]).ravel()
        P_dd = K[fc]
        P_dd.reshape(nc, 2, nc, 2)[...] -= K[a0].reshape(2, nc, 2)[None]
        P_dd += Q_cc
        P_Ud = np.empty((nU, 2 * nc))
        P_Ud[:nF] = K
        P_Ud[nF:].reshape(nn, 2, 2 * nc)[...] = K[a0][None] - Q_nc.reshape(nn, 2, 2 * nc)
        # Gain through a square-root factor of P_dd = V w V^T, on its support: a
        # direction of d with zero variance is a constraint both maps already satisfy
        # exactly (e.g. a point both copied from the same source), and carries nothing.
        w, V = np.linalg.eigh(0.5 * (P_dd + P_dd.T))
        keep = w > 1e-12 * max(float(w[-1]), 1e-300)
        factor = V[:, keep] / np.sqrt(w[keep])  # P_dd^+ = factor factor^T
        if check is not None:
            check(F, M, c0, d, factor)
            if dropped:
                check.record_dropped(M, dropped)  # applied: counted and logged
        W = P_Ud @ factor
        U -= W @ (factor.T @ d)
        Z.append(W)
        S.append(-np.eye(W.shape[1]))
    Zs = np.concatenate(Z, axis=1)
    assert M.shapes is not None  # __post_init__ made it an array
    ids = np.concatenate([F.ids, M.ids[new]])
    # F's index and M's new entries after its own (fused keeps F's entries first, in order)
    index = dict(f_index)
    index.update((e, F.m + q) for q, e in enumerate(ids[F.m :].tolist()))
    kinds = np.concatenate([F.kinds, M.kinds[new]])
    shapes = np.concatenate([F.shapes, M.shapes[new]])
    ZS = Zs @ _block_diag(S)
    if lazy:

        def make_P():
            P = base_covariance()
            P += ZS @ Zs.T
            return _symmetrised(P)

        # The marginals: the base's blocks (P_F's of F's entries, P_y's of the new ones:
        # read off them, the base itself is formed only with P) plus each row pair's
        # part of ZS Zs^T.
        two = _entry_rows(len(ids))
        two_f, two_y = _entry_rows(F.m), yn.reshape(nn, 2)
        base = np.empty((len(ids), 2, 2))
        base[: F.m] = F_P[two_f[:, :, None], two_f[:, None, :]]
        base[F.m :] = P_y[two_y[:, :, None], two_y[:, None, :]]
        blocks = base + np.einsum("kiq,kjq->kij", ZS[two], Zs[two])
        blocks = 0.5 * (blocks + blocks.transpose(0, 2, 1))
        pose = F_P[:3, :3] + ZS[:3] @ Zs[:3].T
        pose = 0.5 * (pose + pose.T)
        lazy_map = LazyCovarianceMap(
            F.robot_id, F.version, U, ids, kinds, shapes, make_P, pose, blocks
        )
        lazy_map._keep_index(index)
        return lazy_map, c0
    P_U = base_covariance()
    P_U += ZS @ Zs.T
    P_U = _symmetrised(P_U)
    fused = GaussianMap(F.robot_id, F.version, U, P_U, ids, kinds, shapes)
    fused._keep_index(index)
    return fused, c0


def _symmetrised(P: np.ndarray) -> np.ndarray:
    """``0.5 * (P + P^T)``, the same values, with one temporary array fewer."""
    S = P + P.T
    S *= 0.5
    return S


def _in_passes(items, join) -> list:
    """Offer ``items`` to ``join`` in passes, in their order, until a pass takes none
    (``join(item)`` is True when it took the item: a map may join through one that joined
    later in the pass before). Returns the items never taken, in order."""
    pending = list(items)
    progress = True
    while pending and progress:
        progress = False
        rest = []
        for item in pending:
            if join(item):
                progress = True
            else:
                rest.append(item)
        pending = rest
    return pending


def fuse_all(own: GaussianMap, others: list, anchor_kinds=ANCHOR_KINDS):
    """Exact fused map from our own map and the latest own-sensor maps of others.

    Maps are fused in rounds: each pass fuses, in robot-id order, every map that shares
    an anchor with what is fused so far (so a map can come in through a third robot's).
    Returns ``(fused, anchors)`` with ``anchors[robot_id] = anchor_id`` of each fused map.
    """
    F = own.copy()
    anchors = {}

    def join(M) -> bool:
        nonlocal F
        result = fuse(F, M, anchor_kinds)
        if result is not None:
            F, anchors[M.robot_id] = result
        return result is not None

    _in_passes(sorted(others, key=lambda M: M.robot_id), join)
    return F, anchors


def _anchor_entries(M: GaussianMap, anchor_kinds) -> set:
    """``M``'s entries that could tie it to another map, as ``(id, kind)`` pairs: two maps
    share an anchor (:func:`choose_anchor`) when they share such a pair."""
    at = anchor_positions(M.kinds, anchor_kinds)
    return set(zip(M.ids[at].tolist(), np.asarray(M.kinds)[at].tolist()))


def _join_order(known: set, maps: list, anchors, key=None) -> tuple[list, list]:
    """:func:`fuse_all`'s order, from ids and kinds alone: ``(joined, left)``.

    ``known`` (updated in place) holds the anchor entries fused so far;
    ``anchors(M)`` gives a map's (:func:`_anchor_entries`); ``key``: the order of the
    passes (default: robot id, fuse_all's). ``joined`` lists the maps in
    the order fuse_all fuses them (passes in robot-id order, each taking every map
    that shares an anchor entry with what is fused so far); ``left`` the maps that
    never anchor."""
    joined = []

    def join(M) -> bool:
        entries_M = anchors(M)
        if known.isdisjoint(entries_M):
            return False
        joined.append(M)
        known.update(entries_M)
        return True

    left = _in_passes(sorted(maps, key=key or (lambda M: M.robot_id)), join)
    return joined, left


class IncrementalFusion:
    """:func:`fuse_all` of our map and the held maps, kept up to date piece by piece.

    Model: the exact fusion is the generalised least-squares estimate of every entry
    from independent maps, so it does not depend on the order of fusion (up to
    rounding). The held maps (other robots' own maps: independent of ours and of each
    other) are fused among themselves into *components*, one per set of maps tied
    together by anchors, each a chain in :func:`fuse_all`'s order from its
    lowest-numbered map (its frame). A chain keeps the fusion after each of its steps:
    when a held map is replaced, its chain is fused again from that map's step on, and
    the steps before it are kept. Our own map, which changes every turn, is fused last
    (:meth:`fused`): into it, every component that shares an anchor with it; its
    entries are then put in :func:`fuse_all`'s order.

    Cost: replacing one held map costs the steps from its own on; a new own map, one
    fusion per component that shares an anchor with it (or with what joined it: a
    component that shares none is not handed to :func:`fuse`, which would find none).
    ``fuse_calls`` counts :func:`fuse` calls (benchmarks).

    ``stable_order`` (``sharing: lean``): after its frame (still the lowest-numbered
    map), a chain in the order the held maps arrived (the longest held first; robot id
    among maps that arrived in one call) instead of robot id, each map still tied to
    those before it: a replaced map moves to the end of its chain, so replacing it
    costs about one step, not the steps from its robot id's place on. The same fused
    map up to rounding (the fusion does not depend on the order), its entries in
    fuse_all's order; which map a refusal leaves out may differ.

    ``lazy_covariance`` (``sharing: lean``): our map's fusion with the components gives
    a :class:`LazyCovarianceMap`: a turn that reads only means and marginals never
    forms the full fused covariance.
    """

    def __init__(
        self,
        anchor_kinds=ANCHOR_KINDS,
        check=None,
        stable_order: bool = False,
        lazy_covariance: bool = False,
    ):
        self.anchor_kinds = anchor_kinds
        self.stable_order = bool(stable_order)
        self.lazy_covariance = bool(lazy_covariance)
        self._arrival: dict[tuple[int, int], int] = {}  # (robot, version) -> call
        self._calls = 0
        # fusion_check.FusionCheck or None: a step it refuses leaves that map out, whole
        self.check = check
        # frame robot -> [(held map fused at this step, fusion after it)], step 0 the frame's
        self._chains: dict[int, list[tuple[GaussianMap, GaussianMap]]] = {}
        self._anchor_sets: dict[int, tuple[GaussianMap, set]] = {}  # id(map) -> (map, set)
        self.fuse_calls = 0
        self._refused_now = False  # the check refused a step of the current fused()

    # What it keeps is a cache, not state: a copy or a pickle starts empty and fuses
    # everything on first use, the same fuse calls on the same maps, so bit for bit the
    # same result (and a robot's state compares equal whatever its cache holds). With
    # stable_order the arrival order is kept with it: a copy fuses in robot-id order
    # again, the same map up to rounding.
    def __getstate__(self):
        return {
            "anchor_kinds": self.anchor_kinds,
            "check": self.check,
            "stable_order": self.stable_order,
            "lazy_covariance": self.lazy_covariance,
        }

    def __setstate__(self, state):
        IncrementalFusion.__init__(
            self,
            state["anchor_kinds"],
            state.get("check"),
            state.get("stable_order", False),
            state.get("lazy_covariance", False),
        )

    def _order(self, M: GaussianMap):
        """The chains' order: robot id, or (``stable_order``) arrival, then robot id."""
        if not self.stable_order:
            return M.robot_id
        # keyed by robot and version, not by the object: a copy of a held map (a
        # reply over DDS brings a new object of the same version) keeps its place
        key = (int(M.robot_id), int(M.version))
        call = self._arrival.get(key)
        if call is None:
            call = self._arrival[key] = self._calls
        return (call, M.robot_id)

    def _fuse(self, F: GaussianMap, M: GaussianMap, lazy: bool = False):
        """:func:`fuse`, or None also when the check refused it (it changed nothing)."""
        self.fuse_calls += 1
        if self.check is None:
            return fuse(F, M, self.anchor_kinds, lazy=lazy)
        try:
            return fuse(F, M, self.anchor_kinds, self.check, lazy=lazy)
        except ValueError as exc:
            if type(exc).__name__ != "FusionRefused":
                raise
            self._refused_now = True
            return None

    def _anchors_of(self, M: GaussianMap) -> set:
        """:func:`_anchor_entries` of a held map, kept while the map is held."""
        kept = self._anchor_sets.get(id(M))
        if kept is None or kept[0] is not M:
            kept = (M, _anchor_entries(M, self.anchor_kinds))
            self._anchor_sets[id(M)] = kept
        return kept[1]

    def _components(self, others: list) -> list:
        """The held maps as anchor-tied chains, each in fuse_all's order from its first."""
        pending = sorted(others, key=lambda M: M.robot_id)
        chains = []
        while pending:
            base = pending[0]  # the frame of the chain: its lowest-numbered map
            known = set(self._anchors_of(base))
            joined, left = _join_order(known, pending[1:], self._anchors_of, self._order)
            pending = sorted(left, key=lambda M: M.robot_id)
            chains.append([base] + joined)
        return chains

    def _refresh(self, chain: list) -> tuple[GaussianMap, list]:
        """The fusion of one chain, reusing the kept steps up to its first changed map,
        and the maps in it (all of the chain's but those the check left out)."""
        old = self._chains.get(chain[0].robot_id, [])
        keep = 0
        while keep < min(len(old), len(chain)) and old[keep][0] is chain[keep]:
            keep += 1
        steps = old[:keep] or [(chain[0], chain[0])]
        for M in chain[len(steps) :]:
            result = self._fuse(steps[-1][1], M)
            # None: the check refused it (or refused the map whose anchors tied it in), or
            # it shares fewer anchors than the check asks for (min_anchors): the step
            # keeps the fusion before it, so the map is left out of the chain whole.
            assert result is not None or self.check is not None  # _join_order: an anchor
            steps.append((M, steps[-1][1] if result is None else result[0]))
        self._chains[chain[0].robot_id] = steps
        inside = [chain[0]] + [M for q, (M, G) in enumerate(steps[1:]) if G is not steps[q][1]]
        return steps[-1][1], inside

    def fused(self, own: GaussianMap, others: list) -> GaussianMap:
        """The map :func:`fuse_all` ``(own, others)`` fuses, up to rounding (its anchors
        aside: they come from tie-breaks in partial fusions that are never built here)."""
        self._refused_now = False
        self._calls += 1
        chains = self._components(others)
        refreshed = [self._refresh(chain) for chain in chains]
        components = [G for G, _ in refreshed]
        inside = {id(G): maps for G, maps in refreshed}
        # Maps a chain left out without a refusal (too few anchors with it: min_anchors)
        # may still tie to our map, or to what joins it, by anchors of their own: they are
        # offered map by map after the components, in the same passes. (After a refusal
        # everything is fused map by map below.)
        chained = {id(M) for _, maps in refreshed for M in maps}
        loose = [] if self._refused_now else [M for c in chains for M in c if id(M) not in chained]
        inside.update({id(M): [M] for M in loose})
        for rid in set(self._chains) - {chain[0].robot_id for chain in chains}:
            del self._chains[rid]  # a frame map that is no longer first of a chain
        held = {id(M) for M in others}
        self._anchor_sets = {k: v for k, v in self._anchor_sets.items() if k in held}
        versions = {(int(M.robot_id), int(M.version)) for M in others}
        self._arrival = {k: v for k, v in self._arrival.items() if k in versions}
        F = own
        own_anchors = _anchor_entries(own, self.anchor_kinds)
        # What may tie: the anchors of F's maps and of each component's (a superset of
        # a fusion's own, which may leave outliers out): disjoint, fuse would find none.
        F_anchors = set(own_anchors)
        used = []  # the held maps in F

        def join(G) -> bool:
            nonlocal F
            G_anchors = set().union(*(self._anchors_of(M) for M in inside[id(G)]))
            if F_anchors.isdisjoint(G_anchors):
                return False  # no common anchor (and nothing changed)
            result = self._fuse(F, G, lazy=self.lazy_covariance)
            if result is not None:
                F = result[0]
                F_anchors.update(G_anchors)
                used.extend(inside[id(G)])
            return result is not None

        # Components share no anchor: one pass joins them (loose maps may need more).
        _in_passes(components + loose, join)
        if self._refused_now:
            # A refusal among the held maps (or of a component against ours) may leave out
            # honest maps with the faulty one (a chain's frame map, a component's other
            # maps): fuse map by map instead, each checked against what is fused so far,
            # from our own map on (the robot trusts its own sensors first).
            return self._fused_map_by_map(own, others)
        if F is own:
            return own.copy()
        joined, _ = _join_order(set(own_anchors), used, self._anchors_of)
        # fuse_all appends each map's new entries in its order, shapes from that map.
        order = own.ids.tolist()
        assert own.shapes is not None  # __post_init__ made it an array
        shapes = [own.shapes]
        seen = set(order)
        for M in joined:
            new = [j for j, e in enumerate(M.ids.tolist()) if e not in seen]
            order += M.ids[new].tolist()
            seen.update(M.ids[new].tolist())
            assert M.shapes is not None
            shapes.append(M.shapes[new])
        return _reordered(F, order, np.concatenate(shapes))

    def _fused_map_by_map(self, own: GaussianMap, others: list) -> GaussianMap:
        """:func:`fuse_all` with every step checked: a refused map is left out whole."""
        F = own.copy()

        def join(M) -> bool:
            nonlocal F
            result = self._fuse(F, M)
            if result is not None:
                F = result[0]
            return result is not None

        _in_passes(sorted(others, key=lambda M: M.robot_id), join)
        return F


def _reordered(F: GaussianMap, order: list, shapes: np.ndarray) -> GaussianMap:
    """``F`` with its entries in ``order`` (the same ids; pose first) and ``shapes``."""
    if isinstance(F, LazyCovarianceMap) and not F.formed:
        index = F.index()
        return F.permuted(np.array([index[e] for e in order], dtype=np.intp), shapes)
    if order == F.ids.tolist():  # already so (one chain): no copy of P
        return GaussianMap(F.robot_id, F.version, F.x, F.P, F.ids, F.kinds, shapes)
    index = F.index()
    return _entries_at(F, np.array([index[e] for e in order], dtype=np.intp), shapes)


def how_learned(anchor_id: int, own: GaussianMap) -> str:
    """Paper 2.2.1's three ways: 'sight', 'landmark' (unique), or 'relay' (third robot)."""
    own_index = own.index()
    i = own_index.get(int(anchor_id))
    if i is None:
        return "relay"
    kind = int(own.kinds[i])
    if kind == entries.SIGHTING:
        return "sight"
    if kind == entries.UNIQUE_LANDMARK:
        return "landmark"
    return "relay"
