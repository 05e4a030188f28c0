r"""Data association without landmark ids: gating, JCBB and track management. Pure numpy/scipy.

Used by the robot core only when the world hides landmark ids (``landmark_ids:
hidden``); with the paper's oracle ids none of it runs.

Model and notation
------------------
The robot's EKF state is ``x = [x_r, y_r, phi_r, p_1, ..., p_m]`` with covariance ``P``
(:mod:`maslam_robot.ekf`). A detection ``i`` gives ``z_i = p_j - r + v_i`` (``r = (x_r,
y_r)``, ``v_i ~ N(0, R)``, world axes) for the landmark ``j`` it came from, which the
robot is not told. A *pairing* ``(i, j)`` has the innovation and covariance

    nu_ij = z_i - (p_j - r),     S_ij = G_jj + R,   G_jk = Cov(p_j - r, p_k - r)
          = P_jk - P_jr - P_rk + P_rr.

- Individual compatibility (IC): ``d^2_ij = nu_ij^T S_ij^-1 nu_ij <= chi2(a, 2)``, the
  kinds agree (circle or segment) and the measured sizes agree (below).
- A hypothesis ``H = {(i_1, j_1), ..., (i_h, j_h)}`` (each detection and each landmark
  at most once) is jointly compatible (JC) when
  ``D^2_H = nu_H^T S_H^-1 nu_H <= chi2(a, 2h)`` with ``nu_H`` the stacked innovations
  and ``S_H[a, b] = G_{j_a j_b} + delta_ab R`` (the pairings share the robot's error,
  so their innovations are correlated: ``D^2_H`` is not the sum of the ``d^2``).
- JCBB (Neira & Tardos 2001): depth-first over the detections, each paired with one of
  its IC candidates (in increasing ``d^2``) or left unpaired, keeping only JC partial
  hypotheses; the answer has the most pairings and, among those, the least ``D^2``
  (exact: a branch is cut only when it cannot beat the best, using that ``D^2`` never
  decreases when a pairing is added). ``D^2`` is grown incrementally: adding a pairing
  ``n`` to ``H`` adds ``r^T M^-1 r`` with ``W = S_H^-1 S_Hn``, ``M = S_nn - S_Hn^T W``
  (the Schur complement: the new innovation's covariance given those of ``H``) and
  ``r = nu_n - S_Hn^T S_H^-1 nu_H``, and ``S_H^-1`` grows by the block-inverse
  formula: O(h^2) per node instead of O(h^3), 2x2 inverses in closed form.
- Candidate search: only landmarks within a radius ``rho`` of the detection's point
  ``r + z_i`` can pass the gate. With ``(a - b)(a - b)^T <= 2 a a^T + 2 b b^T``,
  ``S_ij <= 2 P_jj + 2 P_rr + R`` in the PSD order, so
  ``|nu_ij|^2 <= lambda_max(S_ij) d^2 <= tr(2 P_jj + 2 P_rr + R) chi2(a, 2)``; with
  ``rho^2 = chi2(a, 2) (2 max_j tr P_jj + 2 tr P_rr + tr R)`` a scipy cKDTree query
  never misses a pairing that passes the gate (tested against brute force).
- Sizes: a circle's radius or a segment's half length is measured with noise
  ``N(0, sigma_s^2)``; a landmark's size is the mean of its ``n`` measurements, so
  ``(s_i - s_j)^2 / (sigma_s^2 (1 + 1/n)) <= chi2(a, 1)``; a segment's direction is
  measured exactly and must agree to ``SEGMENT_ANGLE_TOL``. Sizes do not depend on the
  state, so they are tested alone, not inside ``D^2``.

Track management
----------------
A detection paired with no landmark, and IC with none, starts a *tentative* landmark
(it is augmented into the EKF at once, :meth:`ekf.EkfSlam.observe`). It is *confirmed*
once detected in ``confirm_hits`` consecutive turns (its creation included) and
expires, marginalised out of the EKF (rows and columns dropped: exact for a Gaussian),
at the first turn it is not detected in before that. Default 3: a true landmark in
view is confirmed at a start with probability ``p_D^2`` (0.81 at ``p_D = 0.9``; if not,
it is started again at its next detection), while a false detection's landmark lives
one turn unless a detection of the right kind and size falls into its gate (area ``pi
chi2(a, 2) sqrt(det S)``, about 0.2 m^2, against a visible area of tens of m^2: a few
in a thousand), and needs that twice to be confirmed. What was measured on
``loop_hidden`` (6 runs x 500 rounds, about 3,000 false detections): 3 hits within 4
turns, not consecutive, confirmed none of them but paired 13 false detections with
the landmarks false ones had started (wrong pairings, fused: the landmark ANEES went
over its bound); consecutive hits, 2. A tentative landmark that expires having been
detected once was never used in an update, so dropping it gives exactly the state
without it.
Tentative landmarks' updates
----------------------------
Most tentative landmarks are false detections, and a second false detection inside the
gate of the first one's landmark at the next turn (a few in a thousand, as above) is a
wrong pairing even though the landmark expires: the update moved the pose and, through
its correlations, the whole map by an offset the filter took for a measurement. On
``courtyard_hidden_no_compass`` (seeds 50-99, 100 rounds) nearly every wrong pairing was
of that kind (13 of 14, in 13 runs), and those runs held much of the over-confidence:
robot 1's map inside its 95 % bounds on 0.94 of the steps without them, 0.60 with them.
The gain of the option below is spread wider than those runs (README, "Landmarks without
ids"): it also keeps the second detection of every new landmark from moving the pose
through a landmark placed by one linearised detection.
``tentative_update: own`` (a world key and robot parameter; default ``full``) makes the
update of a pairing with a tentative landmark that this hit does not confirm a Schmidt
update (Schmidt 1966, the "consider" Kalman filter; :meth:`ekf.EkfSlam._fuse`): the gain
is zero outside the landmark's own columns and its covariance is Joseph's for that gain,
exact for any gain, so the rest of the state keeps its estimate and covariance and the
cross-covariances stay exact. A landmark that then expires leaves the state as if its
detections had never been made; one that is confirmed has lost to the rest of the state
only what its tentative hits would have told it (the hit that confirms it, and every later
one, update the whole state).

``start_misses`` (a world key and robot parameter; default 0): a tentative landmark started
in the robot's first turn lives through that many turns without a detection. Without a
compass the first turn's landmarks are seen from the frame's origin, the one pose known
exactly: they carry the frame's heading, and once they expire little else fixes it as
well (the landmarks it starts after its first turn are placed from a pose whose heading
is already uncertain). With ``tentative_update: own`` (and false detections, and
misses) they expire at the first miss before their third hit: on
``courtyard_hidden_no_compass`` seed 74 robot 2's four were each missed once in its next
two turns, its heading stayed 0.09 rad off (1.9 sd) for the run and its pose's NEES went
to 3-8 per dof (README, "Landmarks without ids"). The first turn's few landmarks are
the only ones kept longer, so false detections get no more chances elsewhere (a patience
for every two-hit landmark, tried, turned other runs over-confident).

A detection left unpaired by JCBB although IC with some landmark is used neither way
(``unused``): it may be a second look at something mapped, or a false detection next
to it; creating a landmark for it would risk a duplicate. So is a detection that passes
no gate but lies within ``chi2(1 - 1e-6, 2)`` of a confirmed landmark of its kind
(``EXCLUSION_PROBABILITY``): the 1 in 1,000 true detections outside the 0.999 gate (or
outside the size gate) would otherwise start a duplicate, and two estimates of one
landmark that take turns by nearest distance are over-confident. Measured on
``loop_hidden`` (20 runs x 500 rounds, landmark ANEES): 53 duplicates and a mean
ANEES of 1.045 without the exclusion, 2 and 1.017 with it (and 1.049 without it with
no clutter at all: it was the duplicates, not the false detections).

A false detection or the landmark
---------------------------------
The gate alone asks only whether a detection *could* come from landmark ``j``. With
false detections about (``clutter_rate`` per turn, uniform in the area the sensor sees;
the robot takes that area to be its last own view, the sensor's disc less what known
obstacles grown by their uncertainty may hide, :func:`maslam_robot.coverage.seen_area`,
which is at most the true one, so the density ``lambda_A = clutter_rate / area`` at
least the true one) the question is which is likelier: "``j``, detected" has density
``p_D N(nu; 0, S)`` at the detection, "a false detection" has ``lambda`` (``lambda_A``
in the (dx, dy) of ``dxdy_world`` and ``dxdy_robot``; ``lambda_A r`` per metre and
radian of ``range_bearing``, as ``dA = r dr db``). This is the likelihood ratio of PDA
and MHT scoring (Bar-Shalom, Willett and Tian 2011). A pairing is a candidate only where
the first is at least ``CLUTTER_ODDS`` (10) times the second, as the two errors cost
differently: a wrong pairing stays in the filter for good, a detection left unused
costs one measurement. Besides ``chi2(a, 2)``:

    d^2 <= -2 ln(CLUTTER_ODDS lambda 2 pi sqrt(det S) / p_D)   (:meth:`Associator.clutter_gate`)

With a tight ``S`` (sensor noise alone, ``sqrt(det S)`` about 0.001-0.004) the bound is
about 10.5-13, near the gate, and refuses a few true pairings in a thousand (measured:
recall 0.1-0.4 points lower on ``courtyard_hidden``, ``loop_hidden`` and
``courtyard_hidden_no_compass``); it tightens as ``S`` widens, when a false detection
inside the gate is likely. What it was made for
(``courtyard_hidden_no_compass``, seeds 50-99; the own pose's NEES, 3 dof): in seed 81
robot 1 (heading std 0.086 rad) paired a false detection at ``d^2 = 13.55`` (the gate
13.8; this bound about 4.6) 1.1 m short of a post, and its pose NEES went from 2.7 to
569; in seed 69 robot 2, 1.4 m uncertain after a long drift, paired one at ``d^2 =
7.63`` with its first landmark (bound 3.6; 8.2 at equal odds, which let it pass) and
its NEES went from 9 to 1,780 and 29,852 at the end. With the test their largest NEES
in 100 rounds are 8.5 and 12.1. Without false detections (``clutter_rate`` 0) no pairing
is tested and the association is as before, to the bit. A detection refused this way
is what any detection outside every gate is: a new tentative landmark, or unused next
to a confirmed one.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from typing import Any, Optional
import numpy as np
import scipy.linalg
from scipy.spatial import cKDTree
from scipy.stats import chi2

from . import entries
from .models import DXDY_ROBOT, DXDY_WORLD, RANGE_BEARING, inverse_measurements
from .models import measurement_residual, predict_measurements

SEGMENT_ANGLE_TOL = 0.05  # rad: a segment's direction is measured exactly
EXCLUSION_PROBABILITY = 1.0 - 1e-6  # a confirmed landmark this close blocks a new one
MAX_NODES = 20000  # JCBB search nodes per turn before it returns the best found

# how many times likelier than a false detection a pairing must be (module docstring,
# "A false detection or the landmark"): a wrong pairing stays in the filter for good,
# a detection left unused costs one measurement
CLUTTER_ODDS = 10.0
# What a detection paired with a tentative landmark updates (module docstring,
# "Tentative landmarks' updates"): the whole state (full, the EKF's update) or the
# landmark alone (own, a Schmidt update) until the hit that confirms it
TENTATIVE_FULL = "full"
TENTATIVE_OWN = "own"
TENTATIVE_UPDATES = (TENTATIVE_FULL, TENTATIVE_OWN)
MATCHED = 1  # a detection paired with a known landmark
NEW = 2  # a detection that started a tentative landmark
UNUSED = 0  # IC with something, left unpaired by JCBB: not used


@functools.lru_cache(maxsize=None)
def chi2_threshold(probability: float, dof: int) -> float:
    """``chi2.ppf(probability, dof)``, cached (scipy's ppf costs ~0.1 ms a call)."""
    return float(chi2.ppf(probability, dof))


# ------------------------------------------------------------------ shapes
def size_of(shape) -> float:
    """Measured size of a shape ``(radius, hx, hy)``: the radius, or the half length."""
    r, hx, hy = (float(v) for v in shape)
    return r if r > 0.0 else math.hypot(hx, hy)


def shapes_compatible(
    shape_det, shape_lm, count: int, size_sigma: float, threshold_1dof: float
) -> bool:
    """Kind, size and (segments) direction of a detection agree with a landmark's."""
    circle_det, circle_lm = float(shape_det[0]) > 0.0, float(shape_lm[0]) > 0.0
    if circle_det != circle_lm:
        return False
    if not circle_det:
        a = math.atan2(float(shape_det[2]), float(shape_det[1]))
        b = math.atan2(float(shape_lm[2]), float(shape_lm[1]))
        diff = (a - b) % math.pi  # a segment's direction is an axis
        if min(diff, math.pi - diff) > SEGMENT_ANGLE_TOL:
            return False
    ds = size_of(shape_det) - size_of(shape_lm)
    return ds * ds <= threshold_1dof * size_sigma**2 * (1.0 + 1.0 / max(int(count), 1))


# ------------------------------------------------------------------ gating
def relative_covariance(P: np.ndarray, entry_indices) -> np.ndarray:
    """``G = Cov(p_j - r, p_k - r)`` for the given entries, (2c, 2c)."""
    idx = np.asarray(entry_indices, dtype=np.intp).reshape(-1)
    c = idx.shape[0]
    cols = (entries.POSE_DIM + entries.POINT_DIM * idx[:, None] + np.arange(2)).reshape(-1)
    Pjk = P[np.ix_(cols, cols)]
    Pjr = P[np.ix_(cols, np.arange(2))]
    Prr = P[:2, :2]
    tile_r = np.tile(Prr, (c, c))
    G = Pjk - np.tile(Pjr, (1, c)) - np.tile(Pjr.T, (c, 1)) + tile_r
    return 0.5 * (G + G.T)


def candidate_search(
    robot_xy, points: np.ndarray, point_var_trace: np.ndarray, P_rr, R, zs, threshold: float
):
    """For each detection, the landmark rows (into ``points``) within the provable gate
    radius ``rho`` of its point (module docstring), as a list of int arrays."""
    k = zs.shape[0]
    if points.shape[0] == 0 or k == 0:
        return [np.zeros(0, dtype=np.intp) for _ in range(k)]
    rho2 = threshold * (
        2.0 * float(np.max(point_var_trace)) + 2.0 * float(np.trace(P_rr)) + float(np.trace(R))
    )
    tree = cKDTree(points)
    found = tree.query_ball_point(np.asarray(robot_xy)[None, :] + zs, math.sqrt(rho2))
    return [np.asarray(sorted(f), dtype=np.intp) for f in found]


def sensor_gate_radii(
    model: str, pose, P_pose, max_point_var_trace: float, R, zs, threshold: float
) -> np.ndarray:
    """Nonlinear sensor models: for each detection ``z_i`` (the model's space) a radius
    around its point ``q_i = g(pose, z_i)`` (:func:`models.inverse_measurements` at the
    estimated pose) that holds every landmark whose pairing passes ``d^2 <= threshold``
    with the filter's linearised ``S = H P H^T + R``; ``inf`` where no bound holds
    (module docstring, "Nonlinear sensor models")."""
    k = zs.shape[0]
    G = 2.0 * float(np.trace(P_pose[:2, :2])) + 2.0 * max_point_var_trace  # >= tr Cov(p - r)
    v_phi = max(float(P_pose[2, 2]), 0.0)
    q = inverse_measurements(model, pose, zs)[0]
    if model == DXDY_ROBOT:
        # |p - q| = |nu| <= sqrt(threshold tr S), tr S <= 2 G + 2 v_phi rho^2 + tr R and
        # rho = |p - r| <= L + |nu|: the positive root of a quadratic in u = |nu|.
        L = np.hypot(q[:, 0] - pose[0], q[:, 1] - pose[1])
        a = 1.0 - 2.0 * threshold * v_phi
        if a <= 0.0:
            return np.full(k, np.inf)
        b = -4.0 * threshold * v_phi * L
        c = -threshold * (2.0 * G + float(np.trace(R)) + 2.0 * v_phi * L * L)
        return (-b + np.sqrt(b * b - 4.0 * a * c)) / (2.0 * a)
    if model == RANGE_BEARING:
        # |p - q| <= |d range| + z_range |d bearing|; each innovation component is at most
        # sqrt(threshold S_kk); S_rr <= G + s_r^2, S_bb <= 2 G / rho^2 + 2 v_phi + s_b^2
        # with rho >= z_range - sqrt(threshold S_rr) (no bound when that is <= 0).
        s_rr = G + float(R[0, 0])
        rho_min = zs[:, 0] - math.sqrt(threshold * s_rr)
        safe = np.where(rho_min > 0.0, rho_min, 1.0)
        s_bb = 2.0 * G / (safe * safe) + 2.0 * v_phi + float(R[1, 1])
        radius = math.sqrt(threshold) * (math.sqrt(s_rr) + zs[:, 0] * np.sqrt(s_bb))
        return np.where(rho_min > 0.0, radius, np.inf)
    raise ValueError(f"no gate radius for sensor model {model!r}")


def sensor_candidate_search(
    model: str, pose, P_pose, points, point_var_trace, R, zs, threshold: float
) -> list:
    """:func:`candidate_search` for the nonlinear sensor models: the landmark rows within
    :func:`sensor_gate_radii` of each detection's point (every row where unbounded)."""
    k = zs.shape[0]
    if points.shape[0] == 0 or k == 0:
        return [np.zeros(0, dtype=np.intp) for _ in range(k)]
    radii = sensor_gate_radii(
        model, pose, P_pose, float(np.max(point_var_trace)), R, zs, threshold
    )
    q = inverse_measurements(model, pose, zs)[0]
    tree = cKDTree(points)
    every = np.arange(points.shape[0], dtype=np.intp)
    return [
        every
        if not math.isfinite(float(rad))
        else np.asarray(sorted(tree.query_ball_point(q[i], float(rad))), dtype=np.intp)
        for i, rad in enumerate(radii)
    ]


def sensor_covariance_blocks(model: str, x, P, entry_indices):
    """``h`` (c, 2), the predicted measurements of the given entries, and ``H P H^T``
    (2c, 2c), their joint covariance with the filter's Jacobians (:func:`models.
    predict_measurements`: pose columns and each entry's own); ``R`` not added."""
    idx = np.asarray(entry_indices, dtype=np.intp).reshape(-1)
    c = idx.shape[0]
    cols = (entries.POSE_DIM + entries.POINT_DIM * idx[:, None] + np.arange(2)).reshape(-1)
    points = x[cols].reshape(c, 2)
    h, H_pose, H_point = predict_measurements(model, x[:3], points)
    J = np.zeros((2 * c, entries.state_dim(c)))  # over the sub-state [pose, the c entries]
    for a in range(c):
        J[2 * a : 2 * a + 2, :3] = H_pose[a]
        J[2 * a : 2 * a + 2, entries.entry_slice(a)] = H_point[a]
    sub = np.concatenate([np.arange(3), cols])
    S = J @ P[np.ix_(sub, sub)] @ J.T
    return h, 0.5 * (S + S.T)


def individual_d2(x, P, entry_index: int, z, R) -> float:
    """``d^2`` of one pairing, directly from ``x`` and ``P`` (a reference)."""
    G = relative_covariance(P, [entry_index])
    s = entries.entry_slice(entry_index)
    nu = np.asarray(z) - (x[s] - x[:2])
    return float(nu @ np.linalg.solve(G + R, nu))


def joint_d2(x, P, pairs, zs, R) -> float:
    """``D^2_H`` of a hypothesis ``[(detection i, entry index j), ...]`` with the full
    Jacobian ``H`` (n columns) and ``S = H P H^T + R_H``: the reference JCBB's
    incremental form is tested against."""
    h = len(pairs)
    if h == 0:
        return 0.0
    n = x.shape[0]
    H = np.zeros((2 * h, n))
    nu = np.zeros(2 * h)
    for a, (i, j) in enumerate(pairs):
        s = entries.entry_slice(j)
        H[2 * a : 2 * a + 2, 0:2] = -np.eye(2)
        H[2 * a : 2 * a + 2, s] += np.eye(2)
        nu[2 * a : 2 * a + 2] = zs[i] - (x[s] - x[:2])
    S = H @ P @ H.T + scipy.linalg.block_diag(*([R] * h))
    return float(nu @ np.linalg.solve(S, nu))


# ------------------------------------------------------------------ JCBB
@dataclass
class JcbbResult:
    pairs: list  # [(detection i, candidate column c)], c indexes the G passed to jcbb
    d2: float  # joint Mahalanobis distance of the answer
    nodes: int  # search nodes visited
    capped: bool  # the search stopped at max_nodes (best found so far)


def jcbb_search(
    options: list,
    Sb: np.ndarray,
    R: Optional[np.ndarray],
    probability: float,
    max_nodes: int = MAX_NODES,
) -> JcbbResult:
    """Joint compatibility branch and bound over items, each paired with at most one of
    its options or left alone: the one search of the robot's association (:func:`jcbb`)
    and of the matching between robots (:func:`maslam_robot.map_matching.jcbb_pairs`).

    ``options[a]``: item ``a``'s options, best first, each ``(key, nu, uses, label)``:
    ``key`` indexes the 2x2 blocks ``Sb[key, key']`` of the innovations' covariance
    (``R``, when given, is added on the diagonal: the noise of each pairing's own
    measurement), ``nu`` the option's innovation, ``uses`` what it takes (no two options
    of a hypothesis may share any), ``label`` what the answer lists. The answer: the most
    pairings, then the least joint distance, every prefix jointly inside chi2(p, 2h); the
    distance grows by the Schur complement, ``S_H^-1`` by the block inverse."""
    k = len(options)
    thresholds = [0.0] + [chi2_threshold(probability, 2 * h) for h in range(1, k + 1)]
    best: dict[str, Any] = {"labels": [], "d2": 0.0}
    state: dict[str, Any] = {"nodes": 0, "capped": False}
    remaining = [0] * (k + 1)  # items from a on that have an option at all
    for a in range(k - 1, -1, -1):
        remaining[a] = remaining[a + 1] + (1 if len(options[a]) else 0)

    def search(a, used, keys_h, labels, Sinv, y, d2):
        """``Sinv = S_H^-1``, ``y = S_H^-1 nu_H`` of the partial hypothesis ``labels``."""
        state["nodes"] += 1
        if state["nodes"] > max_nodes:
            state["capped"] = True
            return
        h = len(keys_h)
        nb = len(best["labels"])
        if h > nb or (h == nb and h > 0 and d2 < best["d2"]):
            best["labels"], best["d2"] = list(labels), d2
            nb = h
        if a == k:
            return
        # bound: even pairing every remaining item cannot beat the best
        if h + remaining[a] < nb or (h + remaining[a] == nb and d2 >= best["d2"] and nb > 0):
            return
        for key, v, uses, label in options[a]:
            if not used.isdisjoint(uses):
                continue
            S_nn = Sb[key, key] if R is None else Sb[key, key] + R
            if h:
                B = Sb[keys_h, key].reshape(2 * h, 2)  # S_Hn
                W = Sinv @ B
                M = S_nn - B.T @ W  # Schur complement: the new pairing given H
                r = v - B.T @ y
            else:
                M, r = S_nn, v
            det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
            if not (M[0, 0] > 0.0 and det > 0.0):
                continue  # numerically not positive definite
            Minv = np.array([[M[1, 1], -M[0, 1]], [-M[1, 0], M[0, 0]]]) / det
            q = Minv @ r
            d2_new = d2 + float(r @ q)
            if d2_new > thresholds[h + 1]:
                continue
            n2 = 2 * h + 2
            Sinv_new = np.empty((n2, n2))
            y_new = np.empty(n2)
            if h:  # block inverse of [[S_H, B], [B^T, S_nn]]
                WM = W @ Minv
                Sinv_new[: 2 * h, : 2 * h] = Sinv + WM @ W.T
                Sinv_new[: 2 * h, 2 * h :] = -WM
                Sinv_new[2 * h :, : 2 * h] = -WM.T
                y_new[: 2 * h] = y - W @ q
            Sinv_new[2 * h :, 2 * h :] = Minv
            y_new[2 * h :] = q
            search(a + 1, used | uses, keys_h + [key], labels + [label], Sinv_new, y_new, d2_new)
            if state["capped"]:
                return
        search(a + 1, used, keys_h, labels, Sinv, y, d2)  # item a unpaired

    search(0, frozenset(), [], [], np.zeros((0, 0)), np.zeros(0), 0.0)
    return JcbbResult(best["labels"], float(best["d2"]), state["nodes"], state["capped"])


def jcbb(
    candidates: list,
    nu: dict,
    G: np.ndarray,
    R: np.ndarray,
    probability: float,
    max_nodes: int = MAX_NODES,
) -> JcbbResult:
    """Joint compatibility branch and bound (:func:`jcbb_search`).

    ``candidates[i]``: the IC landmark columns of detection ``i`` (indices into ``G``'s
    2x2 blocks), best first; ``nu[(i, c)]``: the innovation of that pairing; ``G``:
    :func:`relative_covariance` of those landmarks; ``R``: 2x2 sensor covariance. Two
    pairings' innovations share the landmarks' covariance ``G`` and, for one detection,
    its noise ``R``; a landmark is paired at most once.
    """
    C = G.shape[0] // 2
    Gb = G.reshape(C, 2, C, 2).transpose(0, 2, 1, 3)  # Gb[a, c]: the 2x2 block of G
    options = [
        [(c, nu[(i, c)], frozenset((c,)), (i, c)) for c in cands]
        for i, cands in enumerate(candidates)
    ]
    return jcbb_search(options, Gb, R, probability, max_nodes)


# ------------------------------------------------------------------ the robot's side
@dataclass
class Track:
    entry_id: int
    created: int  # round
    hits: int = 1
    size_sum: float = 0.0
    confirmed: bool = False
    last_hit: int = -1  # round of its last detection (-1: its creation's)


@dataclass
class Decision:
    """What association made of one detection: ``how`` is MATCHED, NEW or UNUSED."""

    how: int
    entry_id: int  # the landmark it was paired with or started; 0 when unused


@dataclass
class Associator:
    """One robot's association and track bookkeeping (module docstring)."""

    robot_id: int
    gate_probability: float = 0.999
    size_sigma: float = 0.05
    confirm_hits: int = 3
    tentative_gate_probability: float = 0.999
    exclusion_probability: float = EXCLUSION_PROBABILITY
    # false detections per turn (0: none expected, no clutter test) and the probability
    # that a visible landmark is reported (module docstring, "A false detection or the
    # landmark")
    clutter_rate: float = 0.0
    detection_probability: float = 1.0
    # turns a tentative landmark started in the robot's first turn may go undetected and
    # live (module docstring, "Track management"); 0: the first miss, as every other
    start_misses: int = 0
    first_round: Optional[int] = None  # the round of the first turn booked
    tracks: dict = field(default_factory=dict)  # entry id -> Track
    next_track: int = 1
    expired: list = field(default_factory=list)  # [(entry id, round)]
    nodes: int = 0
    capped: int = 0

    def __post_init__(self):
        self.threshold2 = chi2_threshold(self.gate_probability, 2)
        self.threshold1 = chi2_threshold(self.gate_probability, 1)
        self.threshold_tentative = chi2_threshold(self.tentative_gate_probability, 2)
        self.threshold_exclusion = chi2_threshold(self.exclusion_probability, 2)

    def new_track_id(self) -> int:
        e = entries.track_id(self.robot_id, self.next_track)
        self.next_track += 1
        return e

    def associate(
        self,
        ekf,
        zs: np.ndarray,
        shapes: np.ndarray,
        R: np.ndarray,
        round_: int,
        model: str = DXDY_WORLD,
        visible_area: float = math.inf,
    ):
        """Decisions for detections ``zs`` (k, 2; the sensor model's space) with shapes
        (k, 3), against the EKF's tracks (landmark entries this associator made).
        ``visible_area``: m^2 the sensor is taken to see this turn, over which the
        false detections spread (the clutter test's density)."""
        density = self.clutter_rate / visible_area  # false detections per m^2
        k = zs.shape[0]
        lo = entries.track_id(self.robot_id, 1)  # this robot's block of ids
        idx = np.flatnonzero((ekf.ids >= lo) & (ekf.ids < lo + entries.TRACK_BLOCK - 1))
        x, P = ekf.x, ekf.P
        cols = entries.POSE_DIM + entries.POINT_DIM * idx
        points = np.stack([x[cols], x[cols + 1]], axis=1)
        var_tr = P[cols, cols] + P[cols + 1, cols + 1]
        search = max(self.threshold2, self.threshold_exclusion)
        if model == DXDY_WORLD:
            near = candidate_search(x[:2], points, var_tr, P[:2, :2], R, zs, search)
        else:
            near = sensor_candidate_search(model, x[:3], P[:3, :3], points, var_tr, R, zs, search)
        union = np.unique(np.concatenate(near)) if k else np.zeros(0, dtype=np.intp)
        h = np.zeros((0, 2))
        if not union.size:
            G = np.zeros((0, 0))
        elif model == DXDY_WORLD:
            G = relative_covariance(P, idx[union])
        else:  # G = H P H^T of the candidates (the filter's Jacobians), h their predictions
            h, G = sensor_covariance_blocks(model, x, P, idx[union])
        C = union.shape[0]
        G_diag = G.reshape(C, 2, C, 2)[np.arange(C), :, np.arange(C), :] + R  # S of each
        candidates, nu, blocked = [], {}, []
        for i in range(k):
            a = np.searchsorted(union, near[i])  # candidate columns of G
            if model == DXDY_WORLD:
                v = zs[i] - (points[near[i]] - x[:2])
            else:
                v = measurement_residual(model, np.broadcast_to(zs[i], (a.size, 2)), h[a])
            S = G_diag[a]
            det = S[:, 0, 0] * S[:, 1, 1] - S[:, 0, 1] * S[:, 1, 0]
            d2 = (
                S[:, 1, 1] * v[:, 0] ** 2
                - (S[:, 0, 1] + S[:, 1, 0]) * v[:, 0] * v[:, 1]
                + S[:, 0, 0] * v[:, 1] ** 2
            ) / det
            scored = []
            blocked.append(
                any(
                    self.tracks[int(ekf.ids[int(idx[near[i][q]])])].confirmed
                    and (float(ekf.shapes[int(idx[near[i][q]])][0]) > 0.0)
                    == (float(shapes[i][0]) > 0.0)
                    for q in np.flatnonzero(d2 <= self.threshold_exclusion).tolist()
                )
            )
            gate = d2 <= self.threshold2
            if density > 0.0:
                gate &= d2 <= self.clutter_gate(det, zs[i], model, density)
            for q in np.flatnonzero(gate).tolist():
                j = int(idx[near[i][q]])
                track = self.tracks[int(ekf.ids[j])]
                if not track.confirmed and d2[q] > self.threshold_tentative:
                    continue  # a tentative landmark: most are false (module docstring)
                if shapes_compatible(
                    shapes[i], ekf.shapes[j], track.hits, self.size_sigma, self.threshold1
                ):
                    scored.append((float(d2[q]), int(a[q])))
                    nu[(i, int(a[q]))] = v[q]
            candidates.append([c for _, c in sorted(scored)])
        result = jcbb(candidates, nu, G, R, self.gate_probability)
        self.nodes += result.nodes
        self.capped += int(result.capped)
        paired = {i: int(ekf.ids[int(idx[union[a]])]) for i, a in result.pairs}
        out = []
        for i in range(k):
            if i in paired:
                out.append(Decision(MATCHED, paired[i]))
            elif candidates[i] or blocked[i]:
                out.append(Decision(UNUSED, 0))
            else:
                out.append(Decision(NEW, self.new_track_id()))
        return out

    def clutter_gate(
        self, det_S: np.ndarray, z: np.ndarray, model: str, area_density: float
    ) -> np.ndarray:
        """The largest ``d^2`` at which a pairing with innovation covariances of
        determinant ``det_S`` is at least ``CLUTTER_ODDS`` times as likely as a false
        detection at ``z``: ``p_D N(nu; 0, S) >= CLUTTER_ODDS lambda(z)`` (module
        docstring, "A false detection or the landmark"), ``lambda`` the false
        detections' density in the sensor's space, ``area_density`` (per m^2) in the
        plane."""
        density = area_density
        if model == RANGE_BEARING:  # uniform in area: r per unit of (range, bearing)
            density *= max(float(z[0]), 0.0)
        if density <= 0.0:
            return np.full(np.shape(det_S), np.inf)
        scale = CLUTTER_ODDS * density * 2.0 * math.pi * np.sqrt(np.maximum(det_S, 0.0))
        with np.errstate(divide="ignore"):
            return -2.0 * np.log(scale / self.detection_probability)

    def record(self, decisions, shapes, round_: int) -> None:
        """Book the decisions of one turn (after the EKF update)."""
        if self.first_round is None:
            self.first_round = int(round_)
        for d, shape in zip(decisions, shapes):
            if d.how == NEW:
                self.tracks[d.entry_id] = Track(d.entry_id, round_, 1, size_of(shape))
            elif d.how == MATCHED:
                t = self.tracks[d.entry_id]
                t.hits += 1
                t.size_sum += size_of(shape)
                t.last_hit = round_
                if t.hits >= self.confirm_hits:
                    t.confirmed = True

    def own_update(self, decision) -> bool:
        """A pairing whose update stays on its landmark: one with a tentative landmark
        that this hit does not confirm (``TENTATIVE_OWN``; decisions before
        :meth:`record`)."""
        if decision.how != MATCHED:
            return False
        t = self.tracks[decision.entry_id]
        return not t.confirmed and t.hits + 1 < self.confirm_hits

    def mean_shape(self, entry_id: int, shape) -> tuple:
        """The shape with its size replaced by the track's mean measured size."""
        t = self.tracks[entry_id]
        mean = t.size_sum / t.hits
        r, hx, hy = (float(v) for v in shape)
        if r > 0.0:
            return (mean, 0.0, 0.0)
        s = mean / max(math.hypot(hx, hy), 1e-12)
        return (0.0, hx * s, hy * s)

    def due_to_expire(self, round_: int) -> list:
        """Tentative tracks not detected in this turn (ids), to drop from the EKF now; one
        started in the first turn after ``start_misses`` turns without a detection."""

        def allowed(t) -> int:
            return self.start_misses if t.created == self.first_round else 0

        return [
            e
            for e, t in self.tracks.items()
            if not t.confirmed and round_ - max(t.last_hit, t.created) > allowed(t)
        ]

    def expire(self, entry_ids, round_: int) -> None:
        for e in entry_ids:
            del self.tracks[e]
            self.expired.append((int(e), int(round_)))

    def tentative(self) -> list:
        return sorted(e for e, t in self.tracks.items() if not t.confirmed)
