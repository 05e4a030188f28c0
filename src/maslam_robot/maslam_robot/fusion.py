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
recomputes its fused map from scratch. The ``naive`` policy (the paper's) fuses each
reply into a running estimate that is itself sent on: the same information is counted
again and again (data incest), and the map becomes over-confident.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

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

    def index(self) -> dict:
        return {int(e): i for i, e in enumerate(self.ids)}

    def point(self, entry_id: int) -> np.ndarray:
        i = self.index()[int(entry_id)]
        return self.x[entries.entry_slice(i)]

    def block(self, entry_id: int) -> np.ndarray:
        i = self.index()[int(entry_id)]
        s = entries.entry_slice(i)
        return self.P[s, s]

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


def choose_anchor(F: GaussianMap, M: GaussianMap, allowed=ANCHOR_KINDS):
    """Common entry to tie the frames (id, kind), or None. Deterministic."""
    f_index = F.index()
    best = None
    for j, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
        i = f_index.get(e)
        if i is None or k not in allowed or F.kinds[i] != k:
            continue
        s_f = entries.entry_slice(i)
        s_m = entries.entry_slice(j)
        spread = float(np.trace(F.P[s_f, s_f]) + np.trace(M.P[s_m, s_m]))
        key = (_ANCHOR_PRIORITY[k], spread, e)
        if best is None or key < best[0]:
            best = (key, e, k)
    return None if best is None else (best[1], best[2])


def fuse(F: GaussianMap, M: GaussianMap, anchor_kinds=ANCHOR_KINDS):
    """Fuse independent map ``M`` (``b``'s frame) into ``F`` (``a``'s frame).

    Returns ``(fused, anchor_id)`` or ``None`` when no anchor ties the frames yet.
    ``fused`` keeps ``F``'s pose and entries first, in order, then ``M``'s new entries
    (``b``'s origin among them) in ``M``'s order.
    """
    anchor = choose_anchor(F, M, anchor_kinds)
    if anchor is None:
        return None
    c0 = anchor[0]
    f_index = F.index()
    nF, nY = F.n, 2 * M.m
    # Which of b's entries we know (common) and which are new to us.
    common, new = [], []
    for j, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
        i = f_index.get(e)
        if i is None:
            new.append(j)
        else:
            if F.kinds[i] != k:
                raise MapError(
                    f"entry {e} is a {entries.KIND_NAMES[int(F.kinds[i])]} here "
                    f"but a {entries.KIND_NAMES[k]} in robot {M.robot_id}'s map"
                )
            if e != c0:
                common.append((i, j))
    j0 = M.index()[c0]
    i0 = f_index[c0]

    # Z = [F.x ; y], y = b's points (its pose is dropped).
    Z = np.concatenate([F.x, M.x[3:]])
    P_Z = np.zeros((nF + nY, nF + nY))
    P_Z[:nF, :nF] = F.P
    P_Z[nF:, nF:] = M.P[3:, 3:]

    def col_f(i):  # column of F's entry i in Z
        return entries.entry_start(i)

    def col_y(j):  # column of b's entry j in Z
        return nF + 2 * j

    I2 = np.eye(2)
    # t = c0^a - y_c0 as a 2 x (nF+nY) row block.
    T = np.zeros((2, nF + nY))
    T[:, col_f(i0) : col_f(i0) + 2] = I2
    T[:, col_y(j0) : col_y(j0) + 2] -= I2

    nU = nF + 2 * len(new)
    J_U = np.zeros((nU, nF + nY))
    J_U[:nF, :nF] = np.eye(nF)
    for r, j in enumerate(new):
        rows = slice(nF + 2 * r, nF + 2 * r + 2)
        J_U[rows] = T
        J_U[rows, col_y(j) : col_y(j) + 2] += I2
    J_D = np.zeros((2 * len(common), nF + nY))
    for r, (i, j) in enumerate(common):
        rows = slice(2 * r, 2 * r + 2)
        J_D[rows] = -T
        J_D[rows, col_f(i) : col_f(i) + 2] += I2
        J_D[rows, col_y(j) : col_y(j) + 2] -= I2

    U = J_U @ Z
    P_U = J_U @ P_Z @ J_U.T
    if common:
        d = J_D @ Z
        JP = J_D @ P_Z
        P_dd = JP @ J_D.T
        P_Ud = J_U @ JP.T
        # Gain through a square-root factor of P_dd = V w V^T, on its support: a
        # direction of d with zero variance is a constraint both maps already satisfy
        # exactly (e.g. a point both copied from the same source), and carries nothing.
        w, V = np.linalg.eigh(0.5 * (P_dd + P_dd.T))
        keep = w > 1e-12 * max(float(w[-1]), 1e-300)
        factor = V[:, keep] / np.sqrt(w[keep])  # P_dd^+ = factor factor^T
        W = P_Ud @ factor
        U = U - W @ (factor.T @ d)
        P_U = P_U - W @ W.T
    P_U = 0.5 * (P_U + P_U.T)
    assert M.shapes is not None  # __post_init__ made it an array
    fused = GaussianMap(
        F.robot_id,
        F.version,
        U,
        P_U,
        np.concatenate([F.ids, M.ids[new]]),
        np.concatenate([F.kinds, M.kinds[new]]),
        np.concatenate([F.shapes, M.shapes[new]]),
    )
    return fused, c0


def fuse_all(own: GaussianMap, others: list, anchor_kinds=ANCHOR_KINDS):
    """Exact fused map from our own map and the latest own-sensor maps of others.

    Maps are fused in rounds: each pass fuses, in robot-id order, every map that shares
    an anchor with what is fused so far (so a map can come in through a third robot's).
    Returns ``(fused, anchors)`` with ``anchors[robot_id] = anchor_id`` of each fused map.
    """
    F = own.copy()
    pending = sorted(others, key=lambda M: M.robot_id)
    anchors = {}
    progress = True
    while pending and progress:
        progress = False
        rest = []
        for M in pending:
            result = fuse(F, M, anchor_kinds)
            if result is None:
                rest.append(M)
            else:
                F, anchors[M.robot_id] = result
                progress = True
        pending = rest
    return F, anchors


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
