r"""Exact fusion of many robots' maps without a compass (issue 11). Pure numpy.

Without a compass robot ``b``'s frame B is its start pose, seen from our frame A as an
unknown pose ``T_b = (t_b, theta_b)`` (:mod:`maslam_robot.se2`): ``e^A = R(theta_b) e^B +
t_b``. The two layers of :mod:`maslam_robot.fusion` stay: our own map and the held maps
(each built from one robot's sensors) are independent Gaussians,

    y_a ~ N(x_a, P_a)         our whole state (pose, points) in A
    y_b ~ N(h_b(z), P_b)      b's points in B (its pose dropped: marginalised, it moves)

and the fused map is the maximum a posteriori estimate of the unknowns (flat prior)

    z = (pose_a, p_e for every entry e not an origin, T_b for every map tied in)
    z* = argmin  sum_M |y_M - h_M(z)|^2_{P_M^-1},
    h_a(z) = [pose_a; p_e],   h_b(z) = [R(theta_b)^T (p_e - t_b)]   (e in b's map)

Gauss-Newton, iterated to convergence (max step below ``tol``); covariance the inverse
of the information at the optimum, ``Cov(z) = (J^T J)^-1`` (J: the whitened residuals'
Jacobian). Every entry is one unknown however many maps hold it, so common points
coincide exactly (the compass mode's constraints), and a map's own origin, exact at 0 in
its frame, *is* ``t_b`` (not a residual): ``origin b`` of the fused map is ``t_b`` and
``theta_b`` goes with it (``frames``). With every ``theta_b`` fixed this is the compass
mode's generalised least squares, and for two maps it is :func:`fusion_se2.fuse_two` (b's
pose marginalised); ``tests/test_fusion_nocompass.py`` checks both, and the covariance
against Monte Carlo.

Which maps are tied in, and the first guess: as :func:`fusion.fuse_all`, in passes over
the held maps in robot-id order; a map joins when it shares at least **two** distinct
anchor entries (origins, sightings, unique landmarks: paper 2.2.1's kinds) with what is
joined so far (distinct: farther apart than ``COINCIDENT`` in its frame; two clones of a
robot that only turned or waited in between are one point and fix no rotation: tied by
them, the meeting's waiting robots had frames off by kilometres), two points fixing
rotation and translation (a mutual sighting gives two: each
robot's sighting of the other and the other's clone of its position; a sighting and a
unique landmark, two unique landmarks, or a third robot's map, relay, do as well). Its
first guess is the Procrustes fit of those points.

Exact directions. Exact entries (a pose before its first turn: its lateral position and
heading; a clone of a pose that has not moved since) make a map's covariance singular:
``y_M`` is then exact along the eigenvectors ``V_M`` of ``P_M`` whose eigenvalue is zero
to round-off (at most ``k eps`` times the largest, k rows: the eigensolver's backward
error; the filter keeps such directions exactly 0, or a few ulps off), so the fused
estimate must satisfy the *constraints*

    c_M(z) = V_M^T (h_M(z) - y_M) = 0.

Gauss-Newton cannot whiten an exact row, so there (only there: a Cholesky pivot below
``JITTER``) the whitening adds ``JITTER`` (1e-10 m^2 or rad^2, a standard deviation of
1e-5, three orders below any sensor's) to the map's diagonal: the constraints enter as
measurements of standard deviation 1e-5. That alone would leave the fused map a false
variance of about ``JITTER`` along every exact direction (e.g. the lateral position and
heading of a pose on its straight start), which the NEES's rank would count as degrees
of freedom. So the solution is then conditioned on the exact constraints, ``C = dc/dz``
(stacked over the maps) at the optimum:

    z   <- z - Cov C^T (C Cov C^T)^+ c(z)
    Cov <- Cov - Cov C^T (C Cov C^T)^+ C Cov

which is the limit of the jittered estimate as the jitter goes to 0 (on the null space of
C the jittered information is the exact one, and conditioning on C dz = 0 removes the
rest), computed in null-space form (``_Stacked._condition_on_exact``) so that it stays
positive semi-definite: the exact directions come out with zero variance to round-off,
the others as before to O(JITTER / variance). This needs independent maps, as the exact
policy's are (each robot's own-sensor map), so that no two exact claims contradict each
other; the naive policy's pairwise fusion (:func:`fuse_pair_se2`) fuses maps that are
not, and only jitters. ``tests/test_fusion_nocompass.py`` checks it against the problem
with the exact unknowns eliminated, solved by ``scipy.optimize.least_squares``.

The check (issue 12; :class:`Se2Fusion` with a :class:`fusion_check.FusionCheck`, the
exact policy's fusion). Every fusion is checked before it is applied, as the compass
mode's (:mod:`maslam_robot.fusion_check`), by two tests with the same probabilities:

1. Pairwise consistency in SE(2) (PCM, Mangelson et al. 2018), before the solve: for
   each joined map M and each map N joined before it (our own first), the entries both
   hold (anchors, and landmarks that share an id: the oracle's, or a match between
   robots renamed into one) must keep their distances, which a rotation and a
   translation do not change: for each pair ``(c, e)`` of them ``s^M_ce - s^N_ce ~ N(0,
   v^M + v^N)``, 1 dof (:func:`distance_consistency`; exact to first order, as the two
   maps are independent; no solve is needed). The compass mode compares the pair's
   translations (2 dof); without one the distance is the invariant left. The largest
   pairwise-consistent set is kept by the compass mode's rules: the entries of M
   outside it are marginalised out of M when it is the only largest set, the outliers
   agree with none of each other, and the set outnumbers them by ``drop_margin``;
   otherwise M is refused whole. Each change joins the maps again (a map without some
   entries may tie others differently).
2. The residual at the optimum: with ``r(z)`` the stacked whitened residuals, ``q =
   |r(z*)|^2 ~ chi2(dof)``, ``dof = (rows - exact directions) - (unknowns - rank of the
   exact constraints)`` (:meth:`_Stacked.residual_chi2`): its covariance at the optimum
   is the projection ``I - J Cov J^T`` given by the information there, and ``r(z*)``
   is orthogonal to J's range, so ``r^T (I - J Cov J^T)^+ r = |r|^2``. For two maps that
   is the compass mode's ``d^T P_dd^+ d``, the fusion's constraint residual. If it fails,
   the maps are solved again one more at a time in join order (ours trusted first, as
   the compass mode's map-by-map fusion) and the first whose addition fails is refused
   whole. It sees what no pair of maps shares enough of to test (a map tied through
   one entry of each of two others).

What fails changes nothing: a refused map is left out of the solve (and so are the maps
only it tied in), counted once per map version (``FusionCheck.refused``, summary.json's
``fusion_refused``) with its reason, and a fusion without some entries is counted once
it is applied (``anchors_dropped``). A check that passes changes nothing, to the bit.
Without a check (the naive policy's pairwise fusion, whose maps are not independent) the
fusion is as before.

The cost per iteration is O(rows * n^2) dense: fine for the worlds here (a few hundred
state rows); the compass mode keeps its structured O(n^2 r) fusion. The check adds the
residual's norm and, per pair of maps, O(k^2) for k common entries; a solve per map only
when the residual fails.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

import numpy as np
from scipy.linalg import lstsq, solve_triangular

from . import entries, se2
from .fusion import ANCHOR_KINDS, GaussianMap, without_entries
from .fusion_check import chi2_quantile
from .models import wrap_angle

JITTER = 1e-10
COINCIDENT = 1e-6  # m: anchors nearer than this in their map are one point (_fix_a_rotation)
NEAR = 3.0  # std: a distance below this many of its spread is judged by a bound (PCM)


def _whitening(P_full: np.ndarray, cols: list) -> tuple:
    """``(L, V)``: the Cholesky factor L of a map's covariance on ``cols`` (residuals
    whitened by L^-1), and None; or, when the covariance is (numerically) singular, L of
    it plus ``JITTER`` on the diagonal and V its exact directions (eigenvectors with
    eigenvalue at round-off of the largest, as columns): the module docstring's "Exact
    directions"."""
    P = P_full[np.ix_(cols, cols)]
    P = 0.5 * (P + P.T)
    try:
        L = np.linalg.cholesky(P)
        if float(np.min(np.diag(L))) ** 2 >= JITTER:
            return L, None
    except np.linalg.LinAlgError:
        pass
    w, V = np.linalg.eigh(P)
    exact = w <= len(cols) * np.finfo(float).eps * max(float(w[-1]), 0.0)
    return np.linalg.cholesky(P + JITTER * np.eye(len(cols))), V[:, exact]


class FusedFrames(NamedTuple):
    map: GaussianMap  # fused map in A: own entries first, then each joined map's new ones
    frames: dict  # robot b -> (T_b (3,), its 3x3 covariance), b's frame in A
    joined: dict  # robot b -> anchor ids its map shared with what was joined before it
    iterations: int


def _procrustes(points_a: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """``T`` with ``points_a ~ R(theta) points_b + t`` (least squares, k >= 2 points)."""
    ca, cb = points_a.mean(axis=0), points_b.mean(axis=0)
    da, db = points_a - ca, points_b - cb
    cross = float(np.sum(db[:, 0] * da[:, 1] - db[:, 1] * da[:, 0]))
    dot = float(np.sum(db * da))
    theta = math.atan2(cross, dot)
    return np.array([*(ca - se2.rotation(theta) @ cb), theta])


def _anchor_points(M: GaussianMap, anchor_kinds) -> dict:
    """``{entry id: index}`` of M's entries that may tie frames (not its own origin)."""
    own = entries.origin_id(M.robot_id)
    return {
        e: i
        for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist()))
        if k in anchor_kinds and e != own
    }


def _fix_a_rotation(M: GaussianMap, indices: list) -> bool:
    """Do M's entries ``indices`` hold two distinct points (farther apart than
    ``COINCIDENT`` m in M's frame)? Two clones of a robot that did not move between them
    (it turned, or waited) are one point: they fix a translation only."""
    pts = np.array([M.x[entries.entry_slice(i)] for i in indices]).reshape(-1, 2)
    if len(pts) < 2:
        return False
    return bool(np.max(np.linalg.norm(pts - pts[0], axis=1)) > COINCIDENT) or _fix_a_rotation(
        M, indices[1:]
    )


def _join(own: GaussianMap, others: list, guesses: dict, anchor_kinds):
    """Which held maps join, in fuse_all's order: ``(order, T0, joined, known)`` with
    each joined map's first guess ``T0[b]``, the anchors it joined by, and the first guess
    of every entry in A (``known[e] = (point, kind)``)."""
    known = {}
    for i, (e, k) in enumerate(zip(own.ids.tolist(), own.kinds.tolist())):
        known[e] = (own.x[entries.entry_slice(i)].copy(), k)
    pending = sorted(others, key=lambda M: M.robot_id)
    order: list = []
    T0: dict = {}
    joined: dict = {}
    progress = True
    while pending and progress:
        progress = False
        rest = []
        for M in pending:
            anchors = _anchor_points(M, anchor_kinds)
            common = [e for e in anchors if e in known and known[e][1] == M.kinds[anchors[e]]]
            if not _fix_a_rotation(M, [anchors[e] for e in common]):
                rest.append(M)
                continue
            b = int(M.robot_id)
            if b in guesses:
                T = np.asarray(guesses[b], dtype=float).copy()
            else:
                pa = np.array([known[e][0] for e in common])
                pb = np.array([M.x[entries.entry_slice(anchors[e])] for e in common])
                T = _procrustes(pa, pb)
            T0[b], joined[b] = T, common
            order.append(M)
            for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
                if e not in known:
                    known[e] = (se2.transform_point(T, M.x[entries.entry_slice(i)])[0], k)
            progress = True
        pending = rest
    return order, T0, joined, known


class _Stacked:
    """The stacked problem: layout of z (own pose, T of each joined map, one point per
    entry), each map's rows with their whitening, residuals and Jacobian."""

    def __init__(
        self, own: GaussianMap, order: list, T0: dict, known: dict, exact_directions=True
    ):
        self.a = a = int(own.robot_id)
        self.frame_col = {b: 3 + 3 * j for j, b in enumerate(T0)}
        self.point_col: dict = {}
        self.out: list = []  # (id, kind, shape, source robot) in the fused map's order
        col = 3 + 3 * len(T0)
        for M in [own] + order:
            assert M.shapes is not None  # __post_init__ made it an array
            for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
                if e in self.point_col:
                    continue
                self.out.append((e, k, M.shapes[i], int(M.robot_id)))
                if k == entries.ORIGIN and (-e == a or -e in self.frame_col):
                    self.point_col[e] = None  # 0 (ours) or t_b: not a point of its own
                else:
                    self.point_col[e] = col
                    col += 2
        self.nz = col
        self.z0 = np.zeros(col)
        self.z0[:3] = own.x[:3]
        for b, c in self.frame_col.items():
            self.z0[c : c + 3] = T0[b]
        for e, c in self.point_col.items():
            if c is not None:
                self.z0[c : c + 2] = known[e][0]
        self.blocks = []
        self.exact: list = []  # (index of a block, its exact directions V as columns)
        for M in [own] + order:
            b = int(M.robot_id)
            rows = [i for i, e in enumerate(M.ids.tolist()) if e != entries.origin_id(b)]
            cols = ([0, 1, 2] if b == a else []) + [
                c for i in rows for c in entries.entry_columns(i)
            ]
            ids = [int(M.ids[i]) for i in rows]
            L, exact = _whitening(M.P, cols)
            self.blocks.append((b, self._columns(ids), M.x[cols], L))
            if exact_directions and exact is not None and exact.shape[1]:
                self.exact.append((len(self.blocks) - 1, exact))
        self.nr = sum(len(blk[2]) for blk in self.blocks)
        self.exact_rank = 0  # rank of the exact constraints at the optimum (solve)

    def where(self, e: int):
        """``(kind of place, first column of z)`` of an entry's point in A: its own
        point, its robot's frame's ``t`` (an origin), or our origin (None: the constant 0)."""
        c = self.point_col[e]
        if c is not None:
            return "point", c
        if -e == self.a:
            return "ours", None
        return "origin", self.frame_col[-e]

    def _columns(self, ids: list) -> np.ndarray:
        """The first column of z of each entry's point (-1: our origin, the constant 0)."""
        return np.array(
            [-1 if c is None else c for c in (self.where(e)[1] for e in ids)], dtype=np.intp
        )

    def _model(self, b: int, cols: np.ndarray, z: np.ndarray):
        """``h_b(z)`` and its Jacobian (module docstring); ``cols``: :meth:`_columns`."""
        k = len(cols)
        known = cols >= 0
        kc = cols[known]
        p = np.zeros((k, 2))
        p[known, 0], p[known, 1] = z[kc], z[kc + 1]
        rows = 2 * np.flatnonzero(known)
        if b == self.a:  # our state's layout: pose, then the points
            h = np.concatenate([z[:3], p.ravel()])
            D = np.zeros((entries.POSE_DIM + 2 * k, self.nz))
            D[:3, :3] = np.eye(3)
            D[3 + rows, kc] = 1.0
            D[4 + rows, kc + 1] = 1.0
            return h, D
        cT = self.frame_col[b]
        T = z[cT : cT + 3]
        R, dR = se2.rotation(T[2]), se2.rotation_derivative(T[2])
        d = p - T[:2]
        h = (d @ R).ravel()  # row j: R^T d_j
        D = np.zeros((2 * k, self.nz))
        D[:, cT : cT + 2] = np.tile(-R.T, (k, 1))
        D[:, cT + 2] = (d @ dR).ravel()  # dR^T d_j
        for i in range(2):
            for j in range(2):
                D[rows + i, kc + j] += R.T[i, j]
        return h, D

    def _block_residual(self, block, z: np.ndarray):
        """``(h_M(z) - y_M, dh_M/dz)`` of one block, unwhitened (our heading wrapped)."""
        b, cols, y, _ = block
        h, D = self._model(b, cols, z)
        res = h - y
        if b == self.a:
            res[2] = wrap_angle(float(res[2]))
        return res, D

    def residual_and_jacobian(self, z: np.ndarray):
        r = np.empty(self.nr)
        J = np.empty((self.nr, self.nz))
        row = 0
        for block in self.blocks:
            res, D = self._block_residual(block, z)
            L = block[3]
            n = len(res)
            r[row : row + n] = solve_triangular(L, res, lower=True)
            J[row : row + n] = solve_triangular(L, D, lower=True)
            row += n
        return r, J

    def solve(self, iterations: int, tol: float):
        """Gauss-Newton to convergence: ``(z*, Cov(z*), iterations)``."""
        z = self.z0.copy()
        it = 0
        for it in range(1, iterations + 1):
            r, J = self.residual_and_jacobian(z)
            # least squares by complete orthogonal factorisation (gelsy): as stable as
            # the SVD (gelsd, numpy's) and a few times faster here
            step = lstsq(J, -r, lapack_driver="gelsy", check_finite=False)[0]
            z += step
            for c in [0] + list(self.frame_col.values()):
                z[c + 2] = wrap_angle(float(z[c + 2]))
            if float(np.max(np.abs(step))) < tol:
                break
        _, J = self.residual_and_jacobian(z)
        if self.exact:
            return (*self._condition_on_exact(z, J), it)
        cov_z = np.linalg.inv(J.T @ J)
        return z, 0.5 * (cov_z + cov_z.T), it

    def _condition_on_exact(self, z: np.ndarray, J: np.ndarray):
        """The jittered solution ``z`` (whitened Jacobian ``J`` there) conditioned on the
        exact constraints ``c(z) = 0`` (module docstring, "Exact directions"): ``(z, Cov)``,
        the limit as the jitter goes to 0, in null-space form. With ``C = U S V^T`` (rank r:
        dependent constraints, two maps exact about the same thing, count once) and N the
        null space of C: ``Cov = N (N^T L N)^-1 N^T`` with ``L = J^T J`` (on null(C) the
        jitter's rows vanish, so ``J N`` is the exact information's root: positive
        semi-definite by construction), and the step ``d = d_p + N y`` from the least-norm
        ``C d_p = -c`` with ``y`` minimising the quadratic cost along N."""
        c_parts, C_parts = [], []
        for k, V in self.exact:
            res, D = self._block_residual(self.blocks[k], z)
            c_parts.append(V.T @ res)
            C_parts.append(V.T @ D)
        c, C = np.concatenate(c_parts), np.vstack(C_parts)
        U, sv, Vt = np.linalg.svd(C, full_matrices=True)
        r = int(np.count_nonzero(sv > max(C.shape) * np.finfo(float).eps * sv[0]))
        self.exact_rank = r
        N = Vt[r:].T  # (nz, nz - r)
        d_p = -Vt[:r].T @ ((U[:, :r].T @ c) / sv[:r])
        JN = J @ N
        M_inv = np.linalg.inv(JN.T @ JN)
        d = d_p - N @ (M_inv @ (JN.T @ (J @ d_p)))
        z = z + d
        for col in [0] + list(self.frame_col.values()):
            z[col + 2] = wrap_angle(float(z[col + 2]))
        cov_z = N @ M_inv @ N.T
        return z, 0.5 * (cov_z + cov_z.T)

    def residual_chi2(self, z: np.ndarray) -> tuple[float, int]:
        """``(q, dof)``: the whitened residual's squared norm at the optimum ``z`` and its
        degrees of freedom (module docstring, "The check"). A map's exact directions are
        projected out of its residual (they are constraints, satisfied at ``z``, not
        measurements), so ``dof = (rows - exact directions) - (unknowns - rank of the
        exact constraints)``."""
        q = 0.0
        exact = dict(self.exact)
        for k, block in enumerate(self.blocks):
            res, _ = self._block_residual(block, z)
            V = exact.get(k)
            if V is not None:
                res = res - V @ (V.T @ res)
            w = solve_triangular(block[3], res, lower=True)
            q += float(w @ w)
        n_exact = sum(V.shape[1] for V in exact.values())
        return q, (self.nr - n_exact) - (self.nz - self.exact_rank)

    def fused_map(self, own: GaussianMap, z: np.ndarray, cov_z: np.ndarray) -> GaussianMap:
        """Pose, then every entry's point: a selection of z's columns (our origin 0)."""
        sel = [0, 1, 2]
        zero_rows = []
        for j, (e, _, _, _) in enumerate(self.out):
            _, c = self.where(e)
            if c is None:
                zero_rows.append(j)
                c = 0  # a placeholder, zeroed below
            sel += [c, c + 1]
        sel_a = np.asarray(sel, dtype=np.intp)
        x = z[sel_a].copy()
        P = cov_z[np.ix_(sel_a, sel_a)].copy()
        for j in zero_rows:
            s = entries.entry_slice(j)
            x[s] = 0.0
            P[s, :] = 0.0
            P[:, s] = 0.0
        # A segment's half extent (hx, hy) is a vector in its map's axes: turned into ours.
        shapes = np.array([o[2] for o in self.out], dtype=float).reshape(-1, 3)
        for j, (_, _, _, b) in enumerate(self.out):
            if b != self.a:
                shapes[j, 1:] = se2.rotation(z[self.frame_col[b] + 2]) @ shapes[j, 1:]
        return GaussianMap(
            self.a,
            own.version,
            x,
            P,
            np.array([o[0] for o in self.out], dtype=np.int64),
            np.array([o[1] for o in self.out], dtype=np.uint8),
            shapes,
        )


def fuse_all_se2(
    own: GaussianMap,
    others: list,
    guesses: Optional[dict] = None,
    anchor_kinds=ANCHOR_KINDS,
    iterations: int = 50,
    tol: float = 1e-10,
    exact_directions: bool = True,
    check=None,
) -> FusedFrames:
    """The MAP fusion of the module docstring of ``own`` and the held maps ``others``
    (one per robot, none of ours). ``guesses``: ``{robot: T_b}`` to start from.
    ``exact_directions`` False: exact directions only jittered, never conditioned on
    (:func:`fuse_pair_se2`). ``check``: a :class:`fusion_check.FusionCheck`: every
    fusion checked before it is applied (module docstring, "The check"); what fails is
    left out and counted there."""
    if check is not None:
        return _checked_fusion(own, others, guesses or {}, anchor_kinds, iterations, tol, check)
    solved = _solve(own, others, guesses or {}, anchor_kinds, iterations, tol, exact_directions)
    if solved is None:  # no other map tied in: the solution is our own map, as it is
        return FusedFrames(own.copy(), {}, {}, 0)
    return solved.result(own)


class _Solved(NamedTuple):
    problem: _Stacked
    z: np.ndarray
    cov_z: np.ndarray
    iterations: int
    order: list  # the joined maps, in join order
    joined: dict

    def result(self, own: GaussianMap) -> FusedFrames:
        frames = {
            b: (self.z[c : c + 3].copy(), self.cov_z[c : c + 3, c : c + 3].copy())
            for b, c in self.problem.frame_col.items()
        }
        fused = self.problem.fused_map(own, self.z, self.cov_z)
        return FusedFrames(fused, frames, self.joined, self.iterations)


def _solve(own, others, guesses, anchor_kinds, iterations, tol, exact_directions=True):
    """The MAP solve of the maps that tie in (None when none does)."""
    order, T0, joined, known = _join(own, others, guesses, anchor_kinds)
    if not order:
        return None
    problem = _Stacked(own, order, T0, known, exact_directions)
    z, cov_z, it = problem.solve(iterations, tol)
    return _Solved(problem, z, cov_z, it, order, joined)


def _common_points(A: GaussianMap, B: GaussianMap) -> list:
    """Ids of the entries ``A`` and ``B`` both hold with one kind, origins aside (a map's
    own origin is no point of the other's): anchors, and landmarks that share an id
    (the oracle's, or a match between robots renamed into one)."""
    b_index = B.index()
    return [
        e
        for e, k in zip(A.ids.tolist(), A.kinds.tolist())
        if k != entries.ORIGIN and e in b_index and int(B.kinds[b_index[e]]) == k
    ]


def _points_and_cov(M: GaussianMap, ids: list) -> tuple[np.ndarray, np.ndarray]:
    index = M.index()
    cols = np.concatenate([entries.entry_columns(index[e]) for e in ids]).astype(np.intp)
    return M.x[cols].reshape(-1, 2), M.P[np.ix_(cols, cols)]


def _distance_and_variance(p: np.ndarray, C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(s, v)``, (k, k) each: the distance ``s_ce = |p_c - p_e|`` of every pair of the
    points ``p`` (k, 2) and a variance ``v_ce`` of it from their covariance ``C`` (2k,
    2k): ``u^T S u`` (first order, ``u`` the unit vector along ``p_c - p_e``, ``S =
    Cov(p_c - p_e)``) where the pair is farther apart than ``NEAR`` standard deviations
    (``s^2 > NEAR^2 tr S``), else ``tr S``, a bound: ``|d|`` is 1-Lipschitz in ``d``, so
    ``Var |d| <= E |d - E d|^2 = tr S``, and ``| E|d| - |E d| | <= sqrt(tr S)``."""
    k = p.shape[0]
    Cb = C.reshape(k, 2, k, 2).transpose(0, 2, 1, 3)  # Cb[c, e] = Cov(p_c, p_e)
    diag = Cb[np.arange(k), np.arange(k)]
    S = diag[:, None] + diag[None, :] - Cb - Cb.transpose(1, 0, 3, 2)
    d = p[:, None, :] - p[None, :, :]
    s = np.linalg.norm(d, axis=2)
    tr = S[..., 0, 0] + S[..., 1, 1]
    u = d / np.where(s > 0.0, s, 1.0)[..., None]
    along = np.einsum("cei,ceij,cej->ce", u, S, u)
    far = s * s > NEAR * NEAR * tr
    return s, np.where(far, along, tr)


def distance_consistency(
    pa: np.ndarray, Ca: np.ndarray, pb: np.ndarray, Cb: np.ndarray, probability: float
) -> np.ndarray:
    """Consistency graph, in SE(2), of ``k`` entries common to two independent maps:
    ``pa`` (k, 2) their points in map A's frame with covariance ``Ca`` (2k, 2k), ``pb``
    and ``Cb`` in B's. A rotation and a translation keep distances, so if the entries
    truly are the same points ``s^A_ce - s^B_ce ~ N(0, v^A_ce + v^B_ce)`` (the maps are
    independent; :func:`_distance_and_variance`): the pair is consistent when ``(s^A -
    s^B)^2 <= chi2(probability, 1) (v^A + v^B)``. Without variance (both exact) the
    distances must agree to ``COINCIDENT``. True on the diagonal. The compass mode's test
    of two anchors compares their translations, 2 dof; without a compass the distance is
    what a frame change leaves (one number per pair: Mangelson et al.'s PCM with the
    pairwise invariant of point correspondences)."""
    sa, va = _distance_and_variance(pa, Ca)
    sb, vb = _distance_and_variance(pb, Cb)
    e2, v = (sa - sb) ** 2, va + vb
    ok = np.where(v > 0.0, e2 <= chi2_quantile(probability, 1) * v, e2 <= COINCIDENT**2)
    np.fill_diagonal(ok, True)
    return ok


def _pcm(M: GaussianMap, N: GaussianMap, check) -> tuple[list, Optional[str]]:
    """The entries of ``M`` to leave out against ``N`` (outside the one largest
    consistent set, by the compass mode's rules, :meth:`FusionCheck.anchor_outliers`), or
    a reason to refuse ``M`` whole (the largest set not alone of its size, outliers that
    agree with each other, or too few kept)."""
    common = _common_points(M, N)
    if len(common) < 2:
        return [], None
    pm, Cm = _points_and_cov(M, common)
    pn, Cn = _points_and_cov(N, common)
    ok = distance_consistency(pm, Cm, pn, Cn, check.pcm_probability)
    if ok.all():
        return [], None
    out, droppable, cliques = check.outliers(ok)
    if check.drop_outliers and droppable:
        return [common[i] for i in out], None
    reason = (
        f"distances to robot {N.robot_id}'s map pairwise inconsistent (PCM in SE(2)): "
        f"{len(out)} of {len(common)} common entries outside the largest consistent set, "
        f"e.g. {[common[i] for i in out][:3]}"
    )
    if len(cliques) > 1:
        reason += f" (and {len(cliques)} sets of {len(cliques[0])} tie)"
    return [], reason


def _checked_fusion(own, others, guesses, anchor_kinds, iterations, tol, check) -> FusedFrames:
    """:func:`fuse_all_se2` with every fusion checked (module docstring, "The check"):
    first the pairwise consistency of what each joined map shares with each map joined
    before it (our own first), its outliers left out of it or the map refused; then the
    residual at the optimum. If that fails, the maps are fused one by one in join order,
    each checked against those before it, and the first that fails is refused. Each
    change joins the maps again from the start (a map left out, or without some entries,
    may tie others differently). What is refused or dropped is recorded in ``check``."""
    maps = {int(M.robot_id): M for M in others}
    drops: dict = {}  # robot -> (its map as held, entries left out): recorded once applied
    while True:
        order, _, _, _ = _join(own, list(maps.values()), guesses, anchor_kinds)
        if not order:
            return FusedFrames(own.copy(), {}, {}, 0)
        changed = False
        for q, M in enumerate(order):
            dropped: set = set()
            for N in [own] + order[:q]:
                out, reason = _pcm(M, N, check)
                if reason is not None:
                    check.record_refused(M, reason)
                    del maps[int(M.robot_id)]
                    break
                dropped.update(out)
            else:
                if not dropped:
                    continue
                maps[int(M.robot_id)] = without_entries(M, dropped)
                held, before = drops.get(int(M.robot_id), (M, set()))
                drops[int(M.robot_id)] = (held, before | dropped)
            changed = True
            break
        if changed:
            continue
        solved = _solve(own, order, guesses, anchor_kinds, iterations, tol)
        assert solved is not None
        reason = _residual_reason(solved, check)
        if reason is None:
            for M in solved.order:
                if int(M.robot_id) in drops:
                    held, dropped = drops[int(M.robot_id)]
                    check.record_dropped(held, sorted(dropped))
            return solved.result(own)
        # Which map does not fit: the first whose addition fails, in join order (our
        # own map is trusted first, as the compass mode's map-by-map fusion).
        bad, why = order[-1], reason
        for q in range(1, len(order)):
            part = _solve(own, order[:q], guesses, anchor_kinds, iterations, tol)
            assert part is not None
            why_q = _residual_reason(part, check)
            if why_q is not None:
                bad, why = order[q - 1], why_q
                break
        check.record_refused(bad, why)
        del maps[int(bad.robot_id)]


def _residual_reason(solved: _Solved, check) -> Optional[str]:
    """Why the residual at the optimum fails its chi-square test (None when it passes)."""
    q, dof = solved.problem.residual_chi2(solved.z)
    if dof <= 0:
        return None
    why = check.chi2_failure(q, dof, check.probability, "MAP residual")
    if why is None:
        return None
    return f"{why} (maps of robots {[int(M.robot_id) for M in solved.order]})"


class Se2Fusion:
    """:func:`fuse_all_se2` behind :class:`fusion.IncrementalFusion`'s interface. Every
    call starts from the Procrustes guesses (never from the last solution: the result is
    then a function of the maps alone, to the bit, whichever turns asked for it, so the
    DDS and in-process runs agree). ``frames`` and ``joined`` of the last call."""

    def __init__(self, anchor_kinds=ANCHOR_KINDS, check=None):
        self.anchor_kinds = anchor_kinds
        self.check = check  # fusion_check.FusionCheck or None (module docstring, "The check")
        self.frames: dict = {}
        self.joined: dict = {}
        self.fuse_calls = 0

    def fused(self, own: GaussianMap, others: list) -> GaussianMap:
        result = fuse_all_se2(own, others, None, self.anchor_kinds, check=self.check)
        self.fuse_calls += 1
        self.frames, self.joined = result.frames, result.joined
        return result.map


def fuse_pair_se2(F: GaussianMap, M: GaussianMap, anchor_kinds=ANCHOR_KINDS):
    """The naive policy's step without a compass: ``M`` fused into ``F`` as if the two
    were independent (they are not: that is the point of the negative control).
    ``(fused, frame of M)`` or None when fewer than two anchors tie them. The maps'
    exact directions are only jittered: the maps are not independent, so their exact
    claims can contradict each other (conditioned on, the naive runs' estimates went
    to 1e13 m)."""
    result = fuse_all_se2(F, [M], None, anchor_kinds, exact_directions=False)
    if not result.frames:
        return None
    return result.map, result.frames[int(M.robot_id)]


def origins_learned_se2(robot, own: GaussianMap) -> dict:
    """:meth:`RobotCore.origins_learned` without a compass: ``sight`` when our own map's
    sightings (ours of the other, or our clones its sightings of us made) tied the map
    in, ``landmark`` when our own unique landmarks did, else ``relay``; a map that only
    ever came through a third robot is ``relay`` whatever tied it."""
    if robot.config.fusion != "exact":
        return {
            -e: "sight"
            for e, k in zip(own.ids.tolist(), own.kinds.tolist())
            if k == entries.ORIGIN and e != entries.origin_id(own.robot_id)
        }
    robot.fused_map()  # the fusion's ``joined`` is the current map's
    own_kinds = dict(zip(own.ids.tolist(), own.kinds.tolist()))
    learned = {}
    for rid, anchors in robot.fusion.joined.items():
        mine = {own_kinds[e] for e in anchors if e in own_kinds}
        if entries.SIGHTING in mine:
            how = "sight"
        elif entries.UNIQUE_LANDMARK in mine:
            how = "landmark"
        else:
            how = "relay"
        held = robot.held.get(rid)
        direct = held is not None and held.via == rid
        learned[rid] = how if direct else "relay"
    return learned


def origin_report(robot, origins: list) -> list:
    """The report's origins with each one's estimated frame: ``pose`` (x, y, theta) in
    our frame and its 3x3 ``pose_cov`` (the testbed's heading error and 3-dof NEES)."""
    frames = getattr(robot.fusion, "frames", {})
    out = []
    for o in origins:
        o = dict(o)
        frame = frames.get(int(o["of"]))
        if frame is not None:
            o["pose"] = [float(v) for v in frame[0]]
            o["pose_cov"] = [[float(v) for v in row] for row in frame[1]]
        out.append(o)
    return out
