r"""Filter consistency: NEES, its chi-square bounds and ANEES over Monte Carlo runs.

Notation (Bar-Shalom, Li, Kirubarajan, "Estimation with Applications to Tracking
and Navigation", 5.4):

    e_k     = x_true,k - x_hat,k          // estimation error at step k of one run
    P_k                                   // the covariance the filter claims
    NEES_k  = e_k^T P_k^+ e_k             // ~ chi2(d_k) if the filter is consistent
    d_k     = rank(P_k)                   // degrees of freedom

P may be singular: the pose before any turn has zero heading variance, the origin
entry has zero variance for ever.  The NEES is then taken on the support of P
(eigenvectors with eigenvalue > tol * largest), with d the numerical rank, so that
such steps are normalised by the right number of degrees of freedom.  The part of
e outside the support is ignored (a consistent filter has none there: it is
certain of those directions).

Over M independent runs of the same scenario, with per-step dof d_k^(i):

    ANEES_k = sum_i NEES_k^(i) / sum_i d_k^(i)          // ~ chi2(D_k) / D_k, D_k = sum_i d_k^(i)
    [lo, hi] = chi2.ppf([(1-p)/2, (1+p)/2], D_k) / D_k  // two-sided p-interval

With equal dof d in every run D_k = M d and this is the usual ANEES normalised by
dimension.  A consistent filter has ANEES inside [lo, hi] at a fraction ~p of the
steps; an over-confident one sits above hi.
"""

from __future__ import annotations

from typing import List, Optional, Sequence, Tuple, cast

import numpy as np
from scipy.stats import chi2


def nees(error, P, tol: float = 1e-12) -> Tuple[float, int]:
    """(e^T P^+ e on the support of P, numerical rank of P).

    The support is the span of the eigenvectors of P with eigenvalue > tol * max eigenvalue.
    A zero P gives (0.0, 0). :func:`nees_parts` also says how much error lies outside.
    """
    value, dof, _ = nees_parts(error, P, tol)
    return value, dof


def nees_parts(error, P, tol: float = 1e-12) -> Tuple[float, int, float]:
    """(NEES on the support of P, its rank, norm of the error outside the support).

    A filter that claims a direction of (numerically) zero variance must have no error
    there: the third value is ``|e - V V^T e|`` with V the support's eigenvectors (the
    whole ``|e|`` when P is zero), so a false zero-variance direction cannot hide behind
    a NEES that simply leaves it out.
    """
    e = np.asarray(error, dtype=float).reshape(-1)
    P = np.asarray(P, dtype=float)
    if P.shape != (e.size, e.size):
        raise ValueError(f"nees: P must be {e.size} x {e.size}, got {P.shape}")
    if not (np.all(np.isfinite(e)) and np.all(np.isfinite(P))):
        raise ValueError("nees: error and P must be finite")
    w, V = np.linalg.eigh(0.5 * (P + P.T))
    top = w.max() if w.size else 0.0
    if top <= 0.0:
        return 0.0, 0, float(np.linalg.norm(e))
    keep = w > tol * top
    coords = V[:, keep].T @ e  # error in the eigenbasis of the support
    outside = float(np.linalg.norm(e - V[:, keep] @ coords))
    return float(np.sum(coords**2 / w[keep])), int(np.count_nonzero(keep)), outside


def chi2_bounds(runs: int, dof: int, prob: float = 0.95) -> Tuple[float, float]:
    """Two-sided ``prob`` interval of the ANEES normalised by dimension, M runs, d dof."""
    total = int(runs) * int(dof)
    if total <= 0:
        raise ValueError(f"chi2_bounds needs runs * dof > 0, got {runs} * {dof}")
    if not (0.0 < prob < 1.0):
        raise ValueError(f"prob must be in (0, 1), got {prob}")
    lo, hi = chi2.ppf([(1.0 - prob) / 2.0, (1.0 + prob) / 2.0], total) / total
    return float(lo), float(hi)


def anees_series(
    per_run: Sequence[Sequence[Optional[Tuple[float, int]]]], prob: float = 0.95
) -> dict:
    """ANEES per step over runs, with its chi-square interval.

    per_run[i][k] is (nees, dof) of run i at step k, or None where run i has no value
    (shorter run, no ground truth).  Steps with no dof at all are NaN and not counted.

    Returns a dict of arrays over steps: ``anees`` (sum nees / sum dof), ``lo``, ``hi``,
    ``runs`` (how many runs contributed), ``dof`` (sum of dof), ``inside`` (bool), and
    ``fraction_inside`` (float, over the steps with a value; NaN if none).
    """
    steps = max((len(r) for r in per_run), default=0)
    nees = np.zeros(steps)
    runs = np.zeros(steps, dtype=int)
    dof = np.zeros(steps, dtype=int)
    for k in range(steps):
        values = cast(  # the None entries are filtered out
            List[Tuple[float, int]],
            [r[k] for r in per_run if k < len(r) and r[k] is not None],
        )
        runs[k] = len(values)
        dof[k] = sum(int(d) for _, d in values)
        nees[k] = sum(float(v) for v, _ in values)
    return series_from_sums(nees, dof, runs, prob)


def series_from_sums(nees, dof, runs, prob: float = 0.95) -> dict:
    """:func:`anees_series` from its sums per step: ``nees`` (sum of the runs' NEES),
    ``dof`` (sum of their dof) and ``runs`` (how many). Pooling disjoint sets of runs
    adds these, so the pooled series is the one of all the runs at once."""
    nees = np.asarray(nees, dtype=float)
    dof = np.asarray(dof, dtype=int)
    runs = np.asarray(runs, dtype=int)
    steps = len(dof)
    anees = np.full(steps, np.nan)
    lo = np.full(steps, np.nan)
    hi = np.full(steps, np.nan)
    for k in np.flatnonzero(dof > 0):
        anees[k] = nees[k] / dof[k]
        lo[k], hi[k] = chi2_bounds(1, int(dof[k]), prob)
    valid = dof > 0
    inside = valid & (anees >= lo) & (anees <= hi)
    fraction = (
        float(np.count_nonzero(inside) / np.count_nonzero(valid)) if valid.any() else float("nan")
    )
    return {
        "anees": anees,
        "lo": lo,
        "hi": hi,
        "runs": runs,
        "dof": dof,
        "inside": inside,
        "fraction_inside": fraction,
        "prob": prob,
    }
