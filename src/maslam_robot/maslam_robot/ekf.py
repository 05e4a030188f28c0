r"""EKF-SLAM of one MASLAM robot: O(n) prediction, O(n^2 k) in-place batched update.

Model
-----
A robot in the plane, with a compass (paper 3.1: every robot knows the global
heading, so maps of different robots differ by a translation only), keeps one
joint Gaussian over its own pose and the 2-D points it knows of.

All positions are in the robot's *map frame*: origin where the robot started,
axes aligned with the world's (compass), or without a compass (issue 11) x along the
robot's start heading: the frame *is* its start pose (see "Gauge" below).  The state
and its covariance are

    x = [x_r, y_r, phi_r, p_1x, p_1y, ..., p_mx, p_my]   // n = 3 + 2 m
    P = cov(x)                                           // n x n, C-contiguous

    (x_r, y_r, phi_r) : robot pose; phi_r wrapped to (-pi, pi]
    p_i               : entry i at x[3+2i : 5+2i], with ids[i], kinds[i]
                        (entries.LANDMARK / UNIQUE_LANDMARK / ORIGIN / SIGHTING)
                        and shapes[i] = (radius, half_extent_x, half_extent_y),
                        zeros if unknown

At construction the robot sits on its own origin: x = [0, 0, heading, 0, 0] with
entry 0 the origin (id entries.origin_id(robot_id), kind ORIGIN) and P = 0.  The
origin entry keeps zero variance for ever: it *is* the map frame.

Motion (commands of models.py: either MOVE f or TURN theta, never both)

    x_r <- move_pose(x_r, g)  = (x + g cos phi, y + g sin phi, phi),  g = f exp(-P_phiphi / 2)
    x_r <- turn_pose(x_r, th) = (x, y, wrap(phi + th))
    P   <- A P A^T + Q,  A = I except the 3x3 pose block
                         (models.move_jacobian at the prior heading; identity for a turn)
                         Q = Q_turn(th), or for a move the exact moments for a Gaussian
                         heading (models.move_moments: the mean and A use the distance
                         f exp(-P_phiphi / 2), Q includes the distance x heading term)
                         or, with move_prediction "mode", the mean and A at the distance f
                         and only the noise's product term (models.move_mode_moments)

Only the pose rows and columns of P change, so a prediction is O(n).

Measurement of entry j from the robot (world-aligned axes)

    z_j = p_j - (x_r, y_r) + v_j,   v_j ~ N(0, R_j)   // linear, H never touches phi_r

and, generally (map fusion, paper erratum 6), any linear measurement

    z = Hs x[cols] + v,   v ~ N(0, R)                  // R m x m, possibly correlated

Nonlinear sensor models (``sensor_model`` dxdy_robot, range_bearing; models.py)

    z_j = h(x_r, p_j) + v_j,   H_j = [dh/dx_r (2x3), dh/dp_j (2x2)] at the prior,
    nu_j = z_j - h(x_hat_r, p_hat_j)  (bearing wrapped)

gated one by one (S_j on the five columns pose + p_j) and fused in the same batched
in-place update below, with Hs on the pose's 3 columns and the entries' 2 each
(O(n^2 k)).  A new entry comes from the inverse model ``p = g(x_r, z)`` linearised at
the posterior (G = dg/dx_r 2x3, Z = dg/dz 2x2): P_pp = G P_rr G^T + Z R Z^T,
P_p* = G P[0:3, :], P_pipj = G_i P_rr G_j^T; O(n a).  dxdy_world takes the linear
path of the paper's mode unchanged (bit for bit).

Gauge (no compass)
------------------
Range-bearing measurements are relative: rotating and translating the robot and all
its points together changes none of them, so measurements alone leave three
directions of the state unobservable (in the world frame: global translation and
rotation).  A filter must fix them from outside: that is the gauge.  Here the gauge is
the start pose itself: the frame is defined as the pose the robot started in, so the
pose starts exactly (0, 0, 0) with P = 0, and the origin entry stays (0, 0) with zero
variance.  So every direction of the state is determined in this frame, but three of
them only by that prior: the translations and the rotation of (pose, points) about
the start with the origin held, rotation N = [(-y_r, x_r, 1), (-y_i, x_i) per point,
(0, 0) for the origin]; every h is invariant along them.  What the robot knows of its
heading relative to the start is the zero prior carried by odometry and by points
measured from near the start (re-observing them, a loop closure, brings it back); no
measurement may add information along N.  The translations stay in the null space of
the linearised model (h depends on differences only), but the plain EKF evaluates its
Jacobians at estimates that change from step to step, so N leaves the null space and
the filter gains *spurious* information along it (Huang, Mourikis & Roumeliotis 2008,
2010; Bailey et al. 2006): heading over-confidence over long runs
(``tools/rotation_nees.py`` measures the NEES along N).  ``first_estimates=True`` keeps the
null space (first-estimates Jacobians, FEJ): each point's measurement Jacobian at its
first estimate (its position at initialisation), and the heading column of the motion
Jacobian ``J (p_{k+1|k} - p_{k|k-1})`` (the difference of the two propagated positions,
not of the propagated and the updated one; a turn too, then O(n)).  Measured on
``loop_no_compass.yaml`` (see the README): at 300 rounds the plain EKF is consistent,
FEJ too.  The truth the testbed compares with is in the same gauge: the true start
pose's frame (metrics.py), so an estimate is judged only on what the robot can know.

Update (Cholesky form, Bailey's KF_cholesky_update)
---------------------------------------------------
With H the full m x n Jacobian (never formed: only its non-zero columns Hs),

    HP  = Hs P[cols, :]            // m x n; rows of P are contiguous, P symmetric
    S   = HP[:, cols] Hs^T + R     // m x m, symmetrised, S = C C^T (Cholesky)
    W   = (HP)^T C^-T              // n x m, BLAS trsm in place on HP's buffer; K = W C^-1
    x  += W (C^-1 nu)
    P  -= W W^T                    // one BLAS dgemm, in place on P's own buffer

Cost O(n^2 m), extra memory O(n m): no n x n temporary is ever made (no full H,
no I - K H, no K H P).

Symmetry and positive semi-definiteness
---------------------------------------
- S is symmetrised before its Cholesky factorisation, which fails loudly
  (numpy.linalg.LinAlgError) rather than fusing with an indefinite S.
- The update subtracts a Gram matrix W W^T: P_ab and P_ba lose the same sum
  sum_l W_al W_bl, computed to rounding, so each update adds at most a few ulps of
  asymmetry (a random walk, ~sqrt(updates) eps relative: far below the 1e-9 that
  check_covariance allows); a prediction copies the pose rows into the pose
  columns, so those are exactly symmetric afterwards.
- P - W W^T is the exact posterior P - P H^T S^-1 H P, PSD in exact arithmetic.
  In floating point a direction that an update leaves with (near) zero variance
  can come out at about -eps ||P|| instead of 0 (the Joseph form avoids that, but
  needs n x n products).  Such errors stay at rounding size: S is always formed
  from the current P plus R > 0 and factorised, never inverted.  check_covariance()
  checks the result (finite, symmetric to 1e-9 relative, Cholesky of
  P + 1e-12 I succeeds); the tests run it after every step of a long random run.

Gating
------
Each measurement of a batch is first gated alone: d^2 = nu_i^T S_i^-1 nu_i
against chi2.ppf(gate_probability, 2).  Failures are counted in ``gated_out``
and not fused; the rest are fused in ONE batched update.

Diagnostics are attributes, like filterpy's: ``last_nis`` (d^2 of the accepted
measurements), ``last_innovation`` and ``last_S`` (of the fused batch),
``gated_out`` and ``updates`` (counters).
"""

from __future__ import annotations

import math
from typing import NamedTuple, Optional

import numpy as np
import scipy.linalg
from scipy.linalg.blas import dgemm as _dgemm
from scipy.linalg.blas import dtrsm as _dtrsm
from scipy.linalg.lapack import dtrtrs as _dtrtrs
from scipy.stats import chi2

from . import entries, models

POSE_DIM = entries.POSE_DIM  # x_r, y_r, phi_r
POINT_DIM = entries.POINT_DIM  # every entry is a 2-D point

# Relative tolerance for "P is symmetric" (check_covariance, set_state).
SYMMETRY_RTOL = 1e-9
# Jitter of the Cholesky test in check_covariance (P may be singular: origin, pose at start).
CHOLESKY_JITTER = 1e-12


class ObserveResult(NamedTuple):
    """What observe() did with each detection (ids)."""

    accepted: list  # known entries, fused
    rejected: list  # known entries, gated out
    added: list  # new entries, augmented


def _mahalanobis_2x2(S, nu) -> np.ndarray:
    """d^2 = nu_i^T S_i^-1 nu_i for stacks (k, 2, 2) and (k, 2), with the closed-form 2x2
    inverse (each S_i symmetric positive definite: it holds its R_i)."""
    s00, s01, s11 = S[:, 0, 0], 0.5 * (S[:, 0, 1] + S[:, 1, 0]), S[:, 1, 1]
    return (s11 * nu[:, 0] ** 2 - 2.0 * s01 * nu[:, 0] * nu[:, 1] + s00 * nu[:, 1] ** 2) / (
        s00 * s11 - s01 * s01
    )


def entry_cols(indices) -> np.ndarray:
    """State columns [3+2i, 4+2i, ...] of entry indices i (int array)."""
    idx = np.asarray(indices, dtype=np.intp).reshape(-1)
    return (POSE_DIM + POINT_DIM * idx[:, None] + np.arange(POINT_DIM)).reshape(-1)


def check_covariance(
    P, rtol: float = SYMMETRY_RTOL, jitter: float = CHOLESKY_JITTER, raise_on_error: bool = True
) -> dict:
    """Diagnostics of a covariance matrix; raises ValueError on failure (unless told not to).

    Checks: square, finite, max|P - P^T| <= rtol * max|P|, and Cholesky of
    P + jitter I succeeds (PSD up to jitter).  O(n^3): for tests and debugging.
    """
    P = np.asarray(P, dtype=float)
    diag = {
        "n": P.shape[0] if P.ndim == 2 else None,
        "square": P.ndim == 2 and P.shape[0] == P.shape[1],
        "finite": bool(np.all(np.isfinite(P))),
        "asymmetry_rel": float("nan"),
        "min_diag": float("nan"),
        "cholesky_ok": False,
    }
    problems = []
    if not diag["square"]:
        problems.append(f"P must be square, got shape {P.shape}")
    elif not diag["finite"]:
        problems.append("P has non-finite entries")
    else:
        scale = float(np.max(np.abs(P))) if P.size else 0.0
        asym = float(np.max(np.abs(P - P.T))) if P.size else 0.0
        diag["asymmetry_rel"] = asym / scale if scale > 0.0 else 0.0
        diag["min_diag"] = float(np.min(np.diag(P))) if P.size else 0.0
        if asym > rtol * scale:
            problems.append(
                f"P not symmetric: max|P-P^T| = {asym:.3g} "
                f"> {rtol:g} * max|P| = {rtol * scale:.3g}"
            )
        try:
            np.linalg.cholesky(P + jitter * np.eye(P.shape[0]))
            diag["cholesky_ok"] = True
        except np.linalg.LinAlgError:
            problems.append(
                f"P + {jitter:g} I is not positive definite (min diag {diag['min_diag']:.3g})"
            )
    diag["ok"] = not problems
    diag["problems"] = problems
    if problems and raise_on_error:
        raise ValueError("; ".join(problems))
    return diag


def _subtract_gram_inplace(P: np.ndarray, Wt: np.ndarray) -> None:
    """P -= Wt^T Wt without any n x n temporary (P C-contiguous n x n, Wt m x n).

    BLAS dgemm on the F-contiguous view P.T (the same buffer; P is symmetric and so is
    the term, so updating P^T is updating P).  f2py copies any argument that is not
    Fortran-ordered, so check that the result really is P's buffer; if it is not, P
    was left untouched and the row-chunked fallback (chunks < 5 % of P) does the update.
    """
    if P.flags.c_contiguous and Wt.shape[0] > 0:
        W = Wt.T  # n x m, F-contiguous view: passed to BLAS without a copy
        out = _dgemm(alpha=-1.0, a=W, b=W, trans_b=True, beta=1.0, c=P.T, overwrite_c=True)
        if out.ctypes.data == P.ctypes.data:
            return
        # pragma: no cover  (f2py worked on a copy: P itself is untouched, so do it here)
    _subtract_gram_chunked(P, Wt)


def _subtract_gram_chunked(P: np.ndarray, Wt: np.ndarray, max_fraction: float = 0.05) -> None:
    """Fallback of _subtract_gram_inplace: row chunks, extra memory < max_fraction of P."""
    n = P.shape[0]
    chunk = max(1, int(max_fraction * n))
    for i0 in range(0, n, chunk):
        i1 = min(n, i0 + chunk)
        P[i0:i1, :] -= Wt[:, i0:i1].T @ Wt


class EkfSlam:
    """EKF-SLAM state of one robot in its own map frame (see the module docstring).

    Parameters
    ----------
    robot_id : int
        The robot's id; its origin entry has id entries.origin_id(robot_id).
    motion_noise : models.MotionNoise
        Fractional move/turn noise used by the predictions.
    heading : float
        Initial heading phi_r in the map frame (known from the compass; 0 without one:
        the frame is the start pose), rad.
    gate_probability : float
        Probability of the chi-square gate of each measurement; 1.0 disables gating.
    sensor_model : str
        One of models.SENSOR_MODELS: what update/observe's ``zs`` are (see the docstring).
    first_estimates : bool
        First-estimates Jacobians (FEJ) for the nonlinear sensor models (ignored for
        dxdy_world, where no Jacobian depends on the estimate but the motion's).
    move_prediction : str
        ``models.MOVE_MOMENTS`` (default): a move's exact first two moments for a
        Gaussian heading; ``models.MOVE_MODE``: its mean at the estimate's motion, the
        noise with the product term (:func:`models.move_mode_moments`; without a compass).
    """

    # diagnostics of the last update (the module docstring)
    last_nis: list
    last_innovation: np.ndarray
    last_S: np.ndarray

    def __init__(
        self,
        robot_id: int,
        motion_noise: models.MotionNoise,
        heading: float = 0.0,
        gate_probability: float = 0.999,
        sensor_model: str = models.DXDY_WORLD,
        first_estimates: bool = False,
        move_prediction: str = models.MOVE_MOMENTS,
    ):
        if not (0.0 < gate_probability <= 1.0):
            raise ValueError(f"gate_probability must be in (0, 1], got {gate_probability}")
        if sensor_model not in models.SENSOR_MODELS:
            raise ValueError(f"sensor_model must be one of {models.SENSOR_MODELS}")
        self.robot_id = int(robot_id)
        self.sensor_model = sensor_model
        # First-estimates Jacobians (Huang, Mourikis, Roumeliotis): see the docstring.
        self.first_estimates = bool(first_estimates) and sensor_model != models.DXDY_WORLD
        self._first_points: dict[int, np.ndarray] = {}  # entry id -> its first estimate
        self._pose_prior_xy = np.zeros(2)  # position right after the last prediction
        self._pose_prior_prev = np.zeros(2)  # ... and after the one before
        if move_prediction not in models.MOVE_PREDICTIONS:
            raise ValueError(f"move_prediction must be one of {models.MOVE_PREDICTIONS}")
        # a move's mean and Jacobian: the exact moments (default) or the mode (models.py)
        self.move_prediction = move_prediction
        self._move_moments = {
            models.MOVE_MOMENTS: models.move_moments,
            models.MOVE_MODE: models.move_mode_moments,
        }[move_prediction]
        self.motion_noise = motion_noise
        self.gate_probability = float(gate_probability)
        self._gate_cache: dict[int, float] = {}
        origin = entries.origin_id(self.robot_id)
        self.x = np.array([0.0, 0.0, models.wrap_angle(float(heading)), 0.0, 0.0])
        self.P = np.zeros((5, 5))
        self.ids = np.array([origin], dtype=np.int64)
        self.kinds = np.array([entries.ORIGIN], dtype=np.int64)
        self.shapes = np.zeros((1, 3))
        self._index = {origin: 0}
        self._reset_diagnostics()
        self.gated_out = 0
        self.updates = 0

    # ------------------------------------------------------------------ access
    @property
    def n(self) -> int:
        """State dimension, 3 + 2 m."""
        return self.x.shape[0]

    @property
    def m(self) -> int:
        """Number of 2-D entries (the own origin included)."""
        return self.ids.shape[0]

    @property
    def pose(self) -> np.ndarray:
        """Copy of the robot pose (x_r, y_r, phi_r) in the map frame."""
        return self.x[:POSE_DIM].copy()

    def index(self, entry_id: int):
        """Entry index i of an id (state at x[3+2i:5+2i]), or None if unknown."""
        return self._index.get(int(entry_id))

    def cols_of(self, entry_ids) -> np.ndarray:
        """State columns of known entries (KeyError for an unknown id)."""
        idx = [self._index[int(e)] for e in np.asarray(entry_ids).reshape(-1)]
        return entry_cols(idx)

    def entry_position(self, entry_id: int) -> np.ndarray:
        c = self.cols_of([entry_id])
        return self.x[c].copy()

    def entry_cov(self, entry_id: int) -> np.ndarray:
        c = self.cols_of([entry_id])
        return self.P[np.ix_(c, c)].copy()

    def gate_threshold(self, dof: int) -> float:
        """chi2.ppf(gate_probability, dof) (inf when gating is disabled)."""
        t = self._gate_cache.get(dof)
        if t is None:
            t = (
                float(chi2.ppf(self.gate_probability, dof))
                if self.gate_probability < 1.0
                else math.inf
            )
            self._gate_cache[dof] = t
        return t

    # --------------------------------------------------------------- predict
    def predict(self, command: int, amount: float) -> None:
        """Dispatch a models.MOVE / models.TURN command (models.NONE does nothing)."""
        if command == models.MOVE:
            self.predict_move(amount)
        elif command == models.TURN:
            self.predict_turn(amount)
        elif command != models.NONE:
            raise ValueError(f"unknown motion command {command}")

    def predict_move(self, distance: float) -> None:
        """Drive ``distance`` along the heading: exact moments for a Gaussian heading, O(n)."""
        self.predict_travel(*self.motion_noise.move_distance_moments(distance))

    def predict_travel(self, distance_mean: float, distance_second_moment: float) -> None:
        """Move along the heading by a random distance independent of the state (mean,
        second moment; m, m^2): :func:`models.move_moments`. Only the pose rows/cols
        change, O(n)."""
        phi_prior = float(self.x[2])
        g, Q = self._move_moments(
            phi_prior, distance_mean, distance_second_moment, float(self.P[2, 2])
        )
        A = models.move_jacobian(phi_prior, g)
        new_pose = models.move_pose(self.x[:POSE_DIM], g)
        if self.first_estimates:
            # FEJ: the heading column maps the rotation of the previous prior to the new
            # prior, J (p_{k+1|k} - p_{k|k-1}), not J (p_{k+1|k} - p_{k|k}).
            A[0, 2] = -(new_pose[1] - self._pose_prior_xy[1])
            A[1, 2] = new_pose[0] - self._pose_prior_xy[0]
            self._pose_prior_prev, self._pose_prior_xy = self._pose_prior_xy, new_pose[:2].copy()
        self.x[:POSE_DIM] = new_pose
        P = self.P
        # Only the pose rows/cols change: P[:3,:] <- A P[:3,:]; the pose block gets A P_rr A^T + Q.
        rows = A @ P[:POSE_DIM, :]
        P[:POSE_DIM, :] = rows
        P[POSE_DIM:, :POSE_DIM] = rows[:, POSE_DIM:].T  # mirror: keeps P exactly symmetric there
        P[:POSE_DIM, :POSE_DIM] = rows[:, :POSE_DIM] @ A.T + Q

    def predict_turn(self, angle: float) -> None:
        """Turn in place by ``angle``: the Jacobian is I, so only the pose block gains Q, O(1)."""
        self.x[:POSE_DIM] = models.turn_pose(self.x[:POSE_DIM], angle)
        if self.first_estimates:
            # FEJ: the turn's Jacobian is I but for J (p_{k+1|k} - p_{k|k-1}) (see
            # predict_travel), O(n)
            A = np.eye(POSE_DIM)
            A[0, 2] = -(self.x[1] - self._pose_prior_xy[1])
            A[1, 2] = self.x[0] - self._pose_prior_xy[0]
            self._pose_prior_prev, self._pose_prior_xy = self._pose_prior_xy, self.x[:2].copy()
            P = self.P
            rows = A @ P[:POSE_DIM, :]
            P[:POSE_DIM, :] = rows
            P[POSE_DIM:, :POSE_DIM] = rows[:, POSE_DIM:].T
            P[:POSE_DIM, :POSE_DIM] = rows[:, :POSE_DIM] @ A.T
        self.P[:POSE_DIM, :POSE_DIM] += self.motion_noise.Q_turn(angle)

    # ---------------------------------------------------------------- update
    def update(self, ids, zs, Rs, own_only=None) -> np.ndarray:
        """Fuse detections of KNOWN entries: z_i = p_i - (x_r, y_r) + v_i, v_i ~ N(0, R_i).

        ids (k,), zs (k, 2) offsets in world-aligned axes, Rs (k, 2, 2) or one (2, 2).
        Each is gated alone, the passing ones are fused in one batched update.
        Returns the boolean mask of the accepted ones.  KeyError for unknown ids.

        ``own_only`` (k,) bool: those detections update only their own entry (a
        Schmidt update, :meth:`_fuse`'s ``gain_cols``), after the others' batch.
        """
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        k = ids.shape[0]
        zs = _as_offsets(zs, k)
        Rs = _as_covariances(Rs, k, definite=True)
        self._reset_diagnostics()
        if k == 0:
            return np.zeros(0, dtype=bool)
        try:
            idx = np.array([self._index[int(e)] for e in ids], dtype=np.intp)
        except KeyError as err:
            raise KeyError(
                f"update of an unknown entry {err.args[0]}; use observe() or augment_points()"
            ) from None
        own = np.zeros(k, dtype=bool) if own_only is None else np.asarray(own_only, dtype=bool)
        if not own.any():
            return self._update_batch(ids, idx, zs, Rs, False)
        # Two batches, one after the other: their innovations are independent, so the
        # NIS of the turn is the sum (last_S block diagonal).
        accepted = np.zeros(k, dtype=bool)
        nis: list = []
        innovations: list = []
        covariances: list = []
        for part, local in ((~own, False), (own, True)):
            if part.any():
                accepted[part] = self._update_batch(
                    ids[part], idx[part], zs[part], Rs[part], local
                )
                nis += self.last_nis
                innovations.append(self.last_innovation)
                covariances.append(self.last_S)
                self._reset_diagnostics()
        self.last_nis = nis
        self.last_innovation = np.concatenate(innovations)
        self.last_S = scipy.linalg.block_diag(*covariances)
        return accepted

    def _update_batch(self, ids, idx, zs, Rs, local: bool) -> np.ndarray:
        """:meth:`update` of one batch; ``local``: each detection's gain on its entry only."""
        if self.sensor_model != models.DXDY_WORLD:
            return self._update_nonlinear(ids, idx, zs, Rs, local)
        k = ids.shape[0]

        # Gate each measurement alone (vectorised 2x2 blocks):
        # S_i = P_jj - P_jr - P_rj + P_rr + R_i, nu_i = z_i - (p_j - p_r).
        P, x = self.P, self.x
        cols = entry_cols(idx).reshape(k, POINT_DIM)  # (k, 2)
        r = np.arange(POINT_DIM)
        P_jj = P[cols[:, :, None], cols[:, None, :]]
        P_jr = P[cols[:, :, None], r[None, None, :]]
        S_i = P_jj - P_jr - P_jr.transpose(0, 2, 1) + P[:2, :2] + Rs
        nu = zs - (x[cols] - x[:2])
        d2 = _mahalanobis_2x2(S_i, nu)
        accepted = d2 <= self.gate_threshold(POINT_DIM)
        self.gated_out += int(k - np.count_nonzero(accepted))
        if not accepted.any():
            return accepted

        # One batched update on [x_r, y_r] + the measured entries' columns.
        acc_idx = idx[accepted]
        k_acc = acc_idx.shape[0]
        if len(set(acc_idx.tolist())) == k_acc:
            unique_idx, where = acc_idx, np.arange(k_acc)
        else:  # an entry seen twice in one batch: one column pair, two row pairs
            unique_idx, where = np.unique(acc_idx, return_inverse=True)
        state_cols = np.concatenate([np.arange(2), entry_cols(unique_idx)])
        Hs: np.ndarray = np.zeros((k_acc, POINT_DIM, state_cols.shape[0]))
        a = np.arange(k_acc)
        Hs[:, [0, 1], [0, 1]] = -1.0  # -I on (x_r, y_r)
        # +I on the entry's columns: after the 2 robot columns, POINT_DIM per entry
        Hs[a, 0, 2 + POINT_DIM * where] = 1.0
        Hs[a, 1, 3 + POINT_DIM * where] = 1.0
        Hs = Hs.reshape(POINT_DIM * k_acc, -1)
        R: np.ndarray = np.zeros(
            (k_acc, POINT_DIM, k_acc, POINT_DIM)
        )  # block diagonal: independent detections
        R[a, :, a, :] = Rs[accepted]
        R = R.reshape(POINT_DIM * k_acc, POINT_DIM * k_acc)
        nu_acc = nu[accepted].reshape(-1)
        gain = entry_cols(unique_idx) if local else None
        S, _ = self._fuse(state_cols, Hs, nu_acc, R, gain)
        self.last_nis = [float(v) for v in d2[accepted]]
        self.last_innovation = nu_acc
        self.last_S = S
        return accepted

    def _update_nonlinear(self, ids, idx, zs, Rs, local: bool = False) -> np.ndarray:
        """:meth:`update` for a nonlinear sensor model: z_i = h(pose, p_i) + v_i, each
        gated alone (S_i on the 5 columns pose + p_i), the accepted ones fused in one
        batched update on the pose and their entries' columns, O(n^2 k)."""
        P, x, model = self.P, self.x, self.sensor_model
        k = idx.shape[0]
        cols = entry_cols(idx).reshape(k, POINT_DIM)
        h, H_pose, H_point = models.predict_measurements(model, x[:POSE_DIM], x[cols])
        if self.first_estimates:  # Jacobians at each point's first estimate
            first = np.array([self._first_points.get(int(e), x[c]) for e, c in zip(ids, cols)])
            _, H_pose, H_point = models.predict_measurements(model, x[:POSE_DIM], first)
        nu = models.measurement_residual(model, zs, h)
        sub = np.concatenate([np.broadcast_to(np.arange(POSE_DIM), (k, POSE_DIM)), cols], axis=1)
        H5 = np.concatenate([H_pose, H_point], axis=2)  # (k, 2, 5)
        S_i = H5 @ P[sub[:, :, None], sub[:, None, :]] @ H5.transpose(0, 2, 1) + Rs
        d2 = _mahalanobis_2x2(S_i, nu)
        accepted = d2 <= self.gate_threshold(POINT_DIM)
        self.gated_out += int(k - np.count_nonzero(accepted))
        if not accepted.any():
            return accepted
        acc_idx = idx[accepted]
        k_acc = acc_idx.shape[0]
        unique_idx, where = np.unique(acc_idx, return_inverse=True)
        state_cols = np.concatenate([np.arange(POSE_DIM), entry_cols(unique_idx)])
        Hs = np.zeros((k_acc, POINT_DIM, state_cols.shape[0]))
        a = np.arange(k_acc)
        Hs[:, :, :POSE_DIM] = H_pose[accepted]
        for j in range(POINT_DIM):  # the point's 2x2 block after the pose's 3 columns
            Hs[a, :, POSE_DIM + POINT_DIM * where + j] = H_point[accepted][:, :, j]
        Hs = Hs.reshape(POINT_DIM * k_acc, -1)
        R = np.zeros((k_acc, POINT_DIM, k_acc, POINT_DIM))
        R[a, :, a, :] = Rs[accepted]
        R = R.reshape(POINT_DIM * k_acc, POINT_DIM * k_acc)
        nu_acc = nu[accepted].reshape(-1)
        gain = entry_cols(unique_idx) if local else None
        S, _ = self._fuse(state_cols, Hs, nu_acc, R, gain)
        self.last_nis = [float(v) for v in d2[accepted]]
        self.last_innovation = nu_acc
        self.last_S = S
        return accepted

    def update_linear(self, cols, Hs, z, R, gate: bool = False) -> bool:
        """Fuse a generic linear measurement z = Hs @ x[cols] + v, v ~ N(0, R).

        cols: int array of state columns (see entry_cols / cols_of), Hs (m, len(cols)),
        z (m,), R (m, m) symmetric positive definite, possibly correlated.  The innovation
        is not angle-wrapped (use it for positions).  With gate=True the whole m-vector is
        gated at chi2.ppf(gate_probability, m).  Returns True if fused.
        """
        cols = np.asarray(cols, dtype=np.intp).reshape(-1)
        Hs = np.atleast_2d(np.asarray(Hs, dtype=float))
        z = np.asarray(z, dtype=float).reshape(-1)
        R = np.atleast_2d(np.asarray(R, dtype=float))
        mdim = z.shape[0]
        if Hs.shape != (mdim, cols.shape[0]) or R.shape != (mdim, mdim):
            raise ValueError(
                f"update_linear: Hs {Hs.shape} must be (m, len(cols)) = ({mdim}, {cols.shape[0]}) "
                f"and R {R.shape} must be (m, m)"
            )
        if cols.size and (cols.min() < 0 or cols.max() >= self.n):
            raise ValueError(f"update_linear: state columns must be in [0, {self.n}), got {cols}")
        if not (np.all(np.isfinite(Hs)) and np.all(np.isfinite(z)) and np.all(np.isfinite(R))):
            raise ValueError("update_linear: Hs, z and R must be finite")
        self._reset_diagnostics()
        if mdim == 0:
            return False
        nu = z - Hs @ self.x[cols]
        if gate:
            Pcc = self.P[np.ix_(cols, cols)]
            S = Hs @ Pcc @ Hs.T + R
            S = 0.5 * (S + S.T)
            d2 = float(nu @ np.linalg.solve(S, nu))
            if not d2 <= self.gate_threshold(mdim):
                self.gated_out += 1
                return False
        S, nis = self._fuse(cols, Hs, nu, R)
        self.last_nis = [nis]
        self.last_innovation = nu
        self.last_S = S
        return True

    def _fuse(
        self,
        cols: np.ndarray,
        Hs: np.ndarray,
        nu: np.ndarray,
        R: np.ndarray,
        gain_cols: Optional[np.ndarray] = None,
    ):
        """THE in-place update: x += K nu, P -= K S K^T for H = Hs on ``cols``.

        Returns (S, nu^T S^-1 nu).

        O(n^2 m) time, O(n m) extra memory (see the module docstring).

        ``gain_cols``: a Schmidt ("consider") update, the gain zero outside those
        columns ``u``: ``K_u = (P H^T)_u S^-1``, and the covariance of that gain for
        any ``K`` (Joseph's form expanded), ``P - K H P - P H^T K^T + K S K^T``, which
        changes only the rows and columns ``u``: the rest of the state keeps its
        estimate and covariance, and the cross-covariances stay exact, so dropping the
        columns ``u`` later leaves the state as if the measurement never was. O(n m).
        """
        P = self.P
        HP = Hs @ P[cols, :]  # = Hs @ P[:, cols]^T by symmetry; rows are contiguous
        S = HP[:, cols] @ Hs.T + R
        S = 0.5 * (S + S.T)
        C = np.linalg.cholesky(S)  # LinAlgError if S is not positive definite
        e, info = _dtrtrs(C, nu, lower=1)  # whitened innovation C^-1 nu
        if info != 0:  # pragma: no cover  (C from a successful Cholesky is non-singular)
            raise np.linalg.LinAlgError(f"dtrtrs failed with info {info}")
        if gain_cols is not None:
            self._fuse_schmidt(np.asarray(gain_cols, dtype=np.intp), HP, S, C, nu)
            return S, float(e @ e)
        # W = (H P)^T C^-T, solved in place on the F-contiguous view HP.T (n x m), which is
        # also the layout dgemm takes without a copy.  K = W C^-1.
        W = _dtrsm(1.0, C, HP.T, side=1, lower=1, trans_a=1, overwrite_b=1)
        self.x += W @ e
        _subtract_gram_inplace(P, W.T)
        self.x[2] = models.wrap_angle(
            float(self.x[2])
        )  # the heading moves through its correlations
        self.updates += 1
        return S, float(e @ e)

    def _fuse_schmidt(self, u: np.ndarray, HP: np.ndarray, S, C, nu: np.ndarray) -> None:
        """:meth:`_fuse` with the gain on the columns ``u`` only (its docstring)."""
        P = self.P
        K_u = scipy.linalg.cho_solve((C, True), HP[:, u]).T  # (|u|, m): (P H^T)_u S^-1
        self.x[u] += K_u @ nu
        KHP = K_u @ HP  # rows u of K H P
        P[u, :] -= KHP
        P[:, u] -= KHP.T
        P[np.ix_(u, u)] += K_u @ S @ K_u.T
        self.updates += 1

    # -------------------------------------------------------------- augment
    def augment_points(self, ids, kinds, zs, Rs, shapes=None) -> None:
        """Add NEW entries from first sight: p_i = (x_r, y_r) + z_i, z_i with noise N(0, R_i).

        Exact covariance of the linear map (x, v) -> (x, p):
        P_pi,pi = P_rr(xy) + R_i, P_pi,pj = P_rr(xy) (i != j: shared robot position),
        P_pi,* = P[0:2, :].  All at once, with one reallocation of P.
        """
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        a = ids.shape[0]
        zs = _as_offsets(zs, a)
        Rs = _as_covariances(Rs, a)
        self._augment(ids, _as_kinds(kinds, a), zs, Rs, _as_shapes(shapes, a), self.sensor_model)

    def clone_position(self, entry_id: int, kind: int = entries.SIGHTING, shape=None) -> int:
        """Stochastic cloning: new entry = the robot's (x_r, y_r), full cross-covariance.

        P_pp = P_rr(xy), P_p,* = P[0:2, :].  Returns the new entry's index.
        """
        self._augment(
            np.array([entry_id], dtype=np.int64),
            _as_kinds([kind], 1),
            np.zeros((1, 2)),
            np.zeros((1, 2, 2)),
            _as_shapes(None if shape is None else [shape], 1),
        )
        return self.m - 1

    def _augment(self, ids, kinds, zs, Rs, shapes, model: str = models.DXDY_WORLD) -> None:
        a = ids.shape[0]
        if a == 0:
            return
        if len(set(ids.tolist())) != a:
            raise ValueError(f"augment: duplicate ids in one call: {ids.tolist()}")
        known = [int(e) for e in ids if int(e) in self._index]
        if known:
            raise ValueError(f"augment: entries already in the state: {known}")
        if model != models.DXDY_WORLD:
            self._augment_inverse(ids, kinds, zs, Rs, shapes, model)
            return
        n, n2 = self.n, self.n + POINT_DIM * a
        P_old, x_old = self.P, self.x
        P = np.empty((n2, n2))
        P[:n, :n] = P_old
        cross = np.tile(
            P_old[0:2, :], (a, 1)
        )  # (2a, n): every new point inherits the robot's xy rows
        P[n:, :n] = cross
        P[:n, n:] = cross.T
        del cross
        P[n:, n:] = np.tile(P_old[0:2, 0:2], (a, a)) + scipy.linalg.block_diag(*Rs)
        x = np.empty(n2)
        x[:n] = x_old
        x[n:] = (x_old[0:2] + zs).reshape(-1)
        self.x, self.P = x, P
        m0 = self.m
        self.ids = np.concatenate([self.ids, ids])
        self.kinds = np.concatenate([self.kinds, kinds])
        self.shapes = np.concatenate([self.shapes, shapes])
        for i, e in enumerate(ids.tolist()):
            self._index[e] = m0 + i

    def _augment_inverse(self, ids, kinds, zs, Rs, shapes, model: str) -> None:
        """New entries through the inverse model p_i = g(pose, z_i), linearised at the
        estimate: with G_i = dg/dpose (2x3) and Z_i = dg/dz (2x2),
        P_pi,* = G_i P[0:3, :], P_pi,pj = G_i P_rr G_j^T (+ Z_i R_i Z_i^T when i = j).
        One reallocation of P, O(n a)."""
        a = ids.shape[0]
        n, n2 = self.n, self.n + POINT_DIM * a
        P_old, x_old = self.P, self.x
        pts, G_pose, G_z = models.inverse_measurements(model, x_old[:POSE_DIM], zs)
        G = G_pose.reshape(POINT_DIM * a, POSE_DIM)
        P = np.empty((n2, n2))
        P[:n, :n] = P_old
        cross = G @ P_old[:POSE_DIM, :]
        P[n:, :n] = cross
        P[:n, n:] = cross.T
        noise = G_z @ Rs @ G_z.transpose(0, 2, 1)
        P[n:, n:] = cross[:, :POSE_DIM] @ G.T + scipy.linalg.block_diag(*noise)
        P[n:, n:] = 0.5 * (P[n:, n:] + P[n:, n:].T)
        x = np.empty(n2)
        x[:n] = x_old
        x[n:] = pts.reshape(-1)
        self.x, self.P = x, P
        m0 = self.m
        self.ids = np.concatenate([self.ids, ids])
        self.kinds = np.concatenate([self.kinds, kinds])
        self.shapes = np.concatenate([self.shapes, shapes])
        for i, e in enumerate(ids.tolist()):
            self._index[e] = m0 + i
            if self.first_estimates:
                self._first_points[e] = pts[i].copy()

    # -------------------------------------------------------------- observe
    def observe(self, ids, kinds, zs, Rs, shapes=None, own_only=None) -> ObserveResult:
        """Detections of known and new entries: update the known ones (batched, gated),
        then augment the new ones from the posterior.

        The paper augments first, then updates.  Both are the same Gaussian: a new point
        p = (x_r, y_r) + z_new is a linear function of x plus noise independent of the
        other detections, so conditioning (x, p) on them gives p | y = J (x | y) + z_new,
        which is augmenting from the posterior.  Updating first works on the smaller n.
        """
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        k = ids.shape[0]
        zs = _as_offsets(zs, k)
        Rs = _as_covariances(Rs, k)
        kinds = _as_kinds(kinds, k)
        shapes = _as_shapes(shapes, k)
        if len(set(ids.tolist())) != k:
            raise ValueError(f"observe: duplicate ids in one call: {ids.tolist()}")
        known = np.array([int(e) in self._index for e in ids], dtype=bool)
        own = None if own_only is None else np.asarray(own_only, dtype=bool).reshape(-1)[known]
        accepted = self.update(ids[known], zs[known], Rs[known], own)
        new = ~known
        self._augment(ids[new], kinds[new], zs[new], Rs[new], shapes[new], self.sensor_model)
        known_ids = ids[known]
        return ObserveResult(
            accepted=known_ids[accepted].tolist(),
            rejected=known_ids[~accepted].tolist(),
            added=ids[new].tolist(),
        )

    # ----------------------------------------------------------- whole state
    def set_state(self, x, P, ids, kinds, shapes=None, tol: float = SYMMETRY_RTOL) -> None:
        """Replace the whole state (copies); ValueError with the reason if inconsistent."""
        x = np.array(x, dtype=float).reshape(-1)
        P = np.array(P, dtype=float, order="C")
        ids = np.array(ids, dtype=np.int64).reshape(-1)
        m = ids.shape[0]
        kinds = _as_kinds(kinds, m)
        shapes = _as_shapes(shapes, m)
        n = entries.state_dim(m)
        if x.shape[0] != n:
            raise ValueError(
                f"set_state: x has {x.shape[0]} elements, expected 3 + 2 * {m} ids = {n}"
            )
        if P.shape != (n, n):
            raise ValueError(f"set_state: P must be square {n} x {n}, got shape {P.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("set_state: x has non-finite elements")
        if not np.all(np.isfinite(P)):
            raise ValueError("set_state: P has non-finite elements")
        if not np.all(np.isfinite(shapes)):
            raise ValueError("set_state: shapes has non-finite elements")
        scale = float(np.max(np.abs(P))) if P.size else 0.0
        asym = float(np.max(np.abs(P - P.T))) if P.size else 0.0
        if asym > tol * scale:
            raise ValueError(
                f"set_state: P not symmetric (max|P-P^T| = {asym:.3g} > {tol:g} * {scale:.3g})"
            )
        if np.any(np.diag(P) < -tol * max(scale, 1.0)):
            raise ValueError("set_state: P has negative diagonal elements")
        if len(set(ids.tolist())) != m:
            dup = sorted({int(e) for e in ids if np.count_nonzero(ids == e) > 1})
            raise ValueError(f"set_state: ids must be unique, duplicated: {dup}")
        x[2] = models.wrap_angle(float(x[2]))
        self.x, self.P, self.ids, self.kinds, self.shapes = x, P, ids, kinds, shapes
        self._index = {int(e): i for i, e in enumerate(ids.tolist())}
        self._reset_diagnostics()

    def forget_last_prediction(self) -> None:
        """The caller restored the pose from before the last prediction (undone or
        redone): FEJ's prior position goes back with it."""
        self._pose_prior_xy = self._pose_prior_prev.copy()

    def drop_entries_from(self, i: int):
        """Remove entries ``i, i+1, ...`` (marginalise them out: for a Gaussian, the
        remaining rows and columns). Returns their ``(ids, kinds, shapes)``."""
        i = int(i)
        if not 0 <= i <= self.m:
            raise ValueError(f"drop_entries_from: {i} is not in 0..{self.m}")
        n = entries.state_dim(i)
        dropped = (self.ids[i:].copy(), self.kinds[i:].copy(), self.shapes[i:].copy())
        for e in dropped[0].tolist():
            del self._index[int(e)]
            self._first_points.pop(int(e), None)
        self.x = self.x[:n].copy()
        self.P = self.P[:n, :n].copy()  # C order, its own array
        self.ids, self.kinds, self.shapes = self.ids[:i], self.kinds[:i], self.shapes[:i]
        return dropped

    def drop_entries(self, indices) -> None:
        """Remove the entries at ``indices`` anywhere in the state (marginalise them out:
        for a Gaussian, the remaining rows and columns). O(n^2)."""
        drop = {int(i) for i in np.asarray(indices, dtype=np.intp).reshape(-1)}
        if not drop:
            return
        if min(drop) < 1 or max(drop) >= self.m:  # entry 0 is the origin: the frame
            raise ValueError(
                f"drop_entries: indices must be in 1..{self.m - 1}, got {sorted(drop)}"
            )
        keep = np.array([i for i in range(self.m) if i not in drop], dtype=np.intp)
        cols = np.concatenate([np.arange(POSE_DIM), entry_cols(keep)])
        self.x = self.x[cols].copy()
        self.P = np.ascontiguousarray(self.P[np.ix_(cols, cols)])
        self.ids, self.kinds = self.ids[keep].copy(), self.kinds[keep].copy()
        self.shapes = self.shapes[keep].copy()
        self._index = {int(e): i for i, e in enumerate(self.ids.tolist())}

    def copy(self) -> "EkfSlam":
        """Deep copy (own arrays), counters included."""
        other = EkfSlam.__new__(EkfSlam)
        other.__dict__.update(self.__dict__)
        for name in ("x", "P", "ids", "kinds", "shapes", "last_innovation", "last_S"):
            setattr(other, name, getattr(self, name).copy())
        other.last_nis = list(self.last_nis)
        other._index = dict(self._index)
        other._gate_cache = dict(self._gate_cache)
        other._first_points = dict(self._first_points)
        other._pose_prior_xy = self._pose_prior_xy.copy()
        return other

    def _reset_diagnostics(self) -> None:
        self.last_nis = []
        self.last_innovation = np.zeros(0)
        self.last_S = np.zeros((0, 0))


# ------------------------------------------------------------ input shaping
def _as_offsets(zs, k: int) -> np.ndarray:
    zs = np.asarray(zs, dtype=float).reshape(-1, POINT_DIM) if k else np.zeros((0, POINT_DIM))
    if zs.shape != (k, POINT_DIM):
        raise ValueError(f"expected {k} offsets (k, 2), got shape {zs.shape}")
    if not np.all(np.isfinite(zs)):
        raise ValueError("offsets must be finite")
    return zs


def _as_covariances(Rs, k: int, definite: bool = False) -> np.ndarray:
    """(k, 2, 2) symmetric PSD (PD if ``definite``) covariances from (k, 2, 2) or one (2, 2)."""
    Rs = np.asarray(Rs, dtype=float)
    if Rs.shape == (POINT_DIM, POINT_DIM):
        Rs = np.broadcast_to(Rs, (k, POINT_DIM, POINT_DIM))
    if Rs.shape != (k, POINT_DIM, POINT_DIM):
        raise ValueError(f"expected {k} covariances (k, 2, 2) or one (2, 2), got shape {Rs.shape}")
    if not np.all(np.isfinite(Rs)):
        raise ValueError("measurement covariances must be finite")
    r00, r01, r10, r11 = Rs[:, 0, 0], Rs[:, 0, 1], Rs[:, 1, 0], Rs[:, 1, 1]
    if np.any(np.abs(r01 - r10) > SYMMETRY_RTOL * (np.abs(r00) + np.abs(r11))):
        raise ValueError("measurement covariances must be symmetric")
    det = r00 * r11 - r01 * r10
    if definite and (np.any(r00 <= 0.0) or np.any(det <= 0.0)):
        raise ValueError("measurement covariances of an update must be positive definite")
    if np.any(r00 < 0.0) or np.any(r11 < 0.0) or np.any(det < -SYMMETRY_RTOL * (r00 + r11) ** 2):
        raise ValueError("measurement covariances must be positive semi-definite")
    return np.ascontiguousarray(Rs)


def _as_kinds(kinds, k: int) -> np.ndarray:
    kinds = np.asarray(kinds, dtype=np.int64).reshape(-1)
    if kinds.shape == (1,) and k != 1:
        kinds = np.repeat(kinds, k)
    if kinds.shape != (k,):
        raise ValueError(f"expected {k} kinds, got {kinds.shape[0]}")
    bad = [int(v) for v in kinds if int(v) not in entries.KIND_NAMES]
    if bad:
        raise ValueError(f"unknown entry kinds {bad}; valid: {entries.KIND_NAMES}")
    return kinds


def _as_shapes(shapes, k: int) -> np.ndarray:
    if shapes is None:
        return np.zeros((k, 3))
    shapes = np.asarray(shapes, dtype=float).reshape(-1, 3) if k else np.zeros((0, 3))
    if shapes.shape != (k, 3):
        raise ValueError(
            f"expected {k} shapes (k, 3) = (radius, "
            f"half_extent_x, half_extent_y), got {shapes.shape}"
        )
    return shapes
