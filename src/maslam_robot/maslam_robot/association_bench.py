"""Benchmark of data association (:mod:`maslam_robot.association`) against the update.

For N landmarks (the filter of :mod:`maslam_robot.bench`: dense, realistic P) and
k = 10 detections per turn (9 of landmarks near the robot, one false one), times
``Associator.associate`` (cKDTree candidate search, individual gates, JCBB) and the EKF
update of the pairings it returns, medians of repeats, and their ratio: association
must stay well under the update, whose O(n^2 k) grows faster than the search's
O(N log N + k log N).

Run:  ./maslam bench --section association
"""

from __future__ import annotations

import time

import numpy as np

from . import entries
from .association import MATCHED, Associator, Track
from .bench import NOISE, SIGMA, _build_filter
from .blas import limit_blas_threads
from .ekf import EkfSlam

SIZES = (100, 500, 1000)
K = 10


def _tracked_filter(N: int, rng) -> tuple[EkfSlam, Associator]:
    """The bench filter with its landmarks renamed as an associator's confirmed tracks."""
    ekf = _build_filter(N, rng)
    a = Associator(1, 0.999, 0.05)
    ids = ekf.ids.copy()
    shapes = np.zeros((ekf.m, 3))
    for i in range(1, ekf.m):
        e = a.new_track_id()
        ids[i] = e
        a.tracks[e] = Track(e, 0, 3, 3 * 0.3, True)
        shapes[i] = (0.3, 0.0, 0.0)
    ekf.set_state(ekf.x, ekf.P, ids, ekf.kinds, shapes)
    return ekf, a


def _turn(ekf: EkfSlam, rng):
    """Nine detections of the landmarks nearest the robot and one false one."""
    pts = ekf.x[3 + 2 :].reshape(-1, 2)
    near = np.argsort(np.hypot(*(pts - ekf.x[:2]).T))[: K - 1] + 1
    zs = [ekf.x[entries.entry_slice(i)] - ekf.x[:2] + rng.normal(0, SIGMA, 2) for i in near]
    zs.append(rng.uniform(-6, 6, 2))
    return np.array(zs), np.tile([0.3, 0.0, 0.0], (K, 1))


def run_association_bench(sizes=SIZES, repeats: int = 15, seed: int = 0) -> dict:
    rows = []
    limit_blas_threads(1)  # as the robots run (one BLAS thread per process)
    for N in sizes:
        rng = np.random.default_rng(seed)
        ekf, a = _tracked_filter(N, rng)
        R = SIGMA**2 * np.eye(2)
        t_assoc, t_update, pairs = [], [], []
        for _ in range(repeats + 1):
            zs, shapes = _turn(ekf, rng)
            t0 = time.perf_counter()
            decisions = a.associate(ekf, zs, shapes, R, 1)
            t1 = time.perf_counter()
            ids = [d.entry_id for d in decisions if d.how == MATCHED]
            z_m = zs[[d.how == MATCHED for d in decisions]]
            work = ekf.copy()
            t2 = time.perf_counter()
            work.update(ids, z_m, R)
            t3 = time.perf_counter()
            t_assoc.append(t1 - t0)
            t_update.append(t3 - t2)
            pairs.append(len(ids))
        ta, tu = float(np.median(t_assoc[1:])), float(np.median(t_update[1:]))
        rows.append(
            {
                "landmarks": N,
                "detections": K,
                "associate_ms": 1e3 * ta,
                "update_ms": 1e3 * tu,
                "ratio": ta / tu,
                "pairings": float(np.mean(pairs)),
            }
        )
    return {"rows": rows, "noise": {"sigma": SIGMA, "motion": [NOISE.forward, NOISE.turn]}}


def format_association_table(result: dict) -> str:
    lines = [
        "association (cKDTree + gates + JCBB) vs the EKF update, 10 detections per turn:",
        f"{'landmarks':>9} {'associate ms':>12} {'update ms':>10} {'ratio':>6} {'paired':>6}",
    ]
    for r in result["rows"]:
        lines.append(
            f"{r['landmarks']:>9} {r['associate_ms']:>12.2f} {r['update_ms']:>10.2f} "
            f"{r['ratio']:>6.2f} {r['pairings']:>6.1f}"
        )
    return "\n".join(lines)
