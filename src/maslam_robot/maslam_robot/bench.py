r"""Benchmark of the EKF-SLAM filter against dense references.

For N landmarks (state n = 3 + 2 (N + 1): pose, origin, landmarks) and k = 10
detections per update (m = 2k = 20 measurement rows):

    ours      EkfSlam.update: gate, then the in-place Cholesky-form update, O(n^2 m)
              EkfSlam.predict_move: pose rows/cols only, O(n)
    filterpy  filterpy.kalman.KalmanFilter.update with the dense m x n H (Joseph form,
              n x n products, O(n^3)); predict with a dense n x n F
    paper     the paper's n x n form: H n x n with zero rows for unmeasured entries,
              R = r I_n, K = P H^T (H P H^T + R)^-1, P = (I - K H) P; P = A P A^T + Q
    pass      one in-place pass over P, np.multiply(P, 1.0, out=P): the memory floor
              of anything that touches every element of P (timed interleaved with our
              updates, so that the machine's load hits both alike)

Times are medians of repeats (time.perf_counter), fewer repeats for the slow dense
references at large N.  Peak extra memory of our update is from tracemalloc (numpy
buffers; BLAS-internal workspace is not traced), as a fraction of P.nbytes.

Threads: ours is timed with 1 and 2 BLAS threads; the bench then runs everything
with 1 thread (maslam_robot.blas.limit_blas_threads) unless 2 threads were faster for
ours at every N.  The dense references run under the same setting.

Run:  python3 -m maslam_robot.bench [--quick]
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

from . import entries, models
from .blas import limit_blas_threads
from .ekf import EkfSlam, entry_cols

K_VISIBLE = 10
SIGMA = 0.1  # sensor std, m
NOISE = models.MotionNoise(forward=0.05, turn=0.03)
SIZES = (50, 100, 200, 500, 1000)
QUICK_SIZES = (50, 100, 200)


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _build_filter(N: int, rng) -> EkfSlam:
    """A filter with N landmarks and a dense, realistic P (motion, sightings, updates)."""
    ekf = EkfSlam(1, NOISE, heading=0.3)
    ekf.predict_move(2.0)
    ekf.predict_turn(0.8)
    ekf.predict_move(1.0)
    ekf.augment_points(
        np.arange(1, N + 1), entries.LANDMARK, rng.uniform(-20, 20, (N, 2)), SIGMA**2 * np.eye(2)
    )
    for _ in range(3):
        ekf.predict_move(0.5)
        ekf.predict_turn(0.3)
        ids, zs = _detections(ekf, N, rng)
        ekf.update(ids, zs, SIGMA**2 * np.eye(2))
    return ekf


def _detections(ekf: EkfSlam, N: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """k consistent detections of random landmarks (they pass the gate)."""
    ids = rng.choice(np.arange(1, N + 1), size=K_VISIBLE, replace=False)
    zs = (
        ekf.x[ekf.cols_of(ids)].reshape(-1, 2) - ekf.x[:2] + rng.normal(0.0, SIGMA, (K_VISIBLE, 2))
    )
    return ids, zs


def _dense_H(ekf: EkfSlam, ids) -> np.ndarray:
    H = np.zeros((2 * len(ids), ekf.n))
    for a, i in enumerate(ids):
        c = entry_cols([ekf.index(i)])
        H[2 * a : 2 * a + 2, 0:2] = -np.eye(2)
        H[2 * a : 2 * a + 2, c] = np.eye(2)
    return H


def _time_ours(ekf: EkfSlam, N: int, rng, repeats: int):
    """Medians of (update, prediction, pass over P).

    Updates and passes are interleaved, so that the load of a shared machine hits both
    alike and their ratio stays meaningful.
    """
    R = SIGMA**2 * np.eye(2)
    batches = [_detections(ekf, N, rng) for _ in range(repeats + 1)]
    ekf.update(*batches[0], R)  # warm-up
    t_update, t_pass = [], []
    for ids, zs in batches[1:]:
        t0 = time.perf_counter()
        ekf.update(ids, zs, R)
        t1 = time.perf_counter()
        np.multiply(ekf.P, 1.0, out=ekf.P)
        t2 = time.perf_counter()
        t_update.append(t1 - t0)
        t_pass.append(t2 - t1)
    t_predict = _median_time(lambda: ekf.predict_move(0.1), 200)
    return float(np.median(t_update)), t_predict, float(np.median(t_pass))


def _peak_fraction(ekf: EkfSlam, N: int, rng) -> float:
    ids, zs = _detections(ekf, N, rng)
    ekf.update(ids, zs, SIGMA**2 * np.eye(2))
    ids, zs = _detections(ekf, N, rng)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        tracemalloc.reset_peak()
        ekf.update(ids, zs, SIGMA**2 * np.eye(2))
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    return peak / ekf.P.nbytes


def _time_filterpy(ekf: EkfSlam, N: int, rng, repeats: int):
    from filterpy.kalman import KalmanFilter

    n, m = ekf.n, 2 * K_VISIBLE
    ids, zs = _detections(ekf, N, rng)
    kf = KalmanFilter(dim_x=n, dim_z=m)
    kf.x = ekf.x.reshape(n, 1).copy()
    kf.P = ekf.P.copy()
    kf.R = SIGMA**2 * np.eye(m)
    kf.H = _dense_H(ekf, ids)
    z = zs.reshape(m, 1)
    t_update = _median_time(lambda: kf.update(z), repeats)
    F = np.eye(n)
    F[0:3, 0:3] = models.move_jacobian(float(ekf.x[2]), 0.1)
    kf.F = F
    kf.Q = np.zeros((n, n))
    kf.Q[0:3, 0:3] = NOISE.Q_move(float(ekf.x[2]), 0.1)
    t_predict = _median_time(kf.predict, repeats)
    return t_update, t_predict


def _time_paper(ekf: EkfSlam, N: int, rng, repeats: int):
    n = ekf.n
    ids, zs = _detections(ekf, N, rng)
    H = np.zeros((n, n))  # n x n, zero rows for what was not measured
    z = np.zeros(n)
    for a, i in enumerate(ids):
        c = entry_cols([ekf.index(i)])
        H[c, 0:2] = -np.eye(2)
        H[c, c] = 1.0
        z[c] = zs[a]
    R = SIGMA**2 * np.eye(n)
    eye = np.eye(n)
    state = {"x": ekf.x.copy(), "P": ekf.P.copy()}

    def update():
        P = state["P"]
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        state["x"] = state["x"] + K @ (z - H @ state["x"])
        state["P"] = (eye - K @ H) @ P

    A = np.eye(n)
    A[0:3, 0:3] = models.move_jacobian(float(ekf.x[2]), 0.1)
    Q = np.zeros((n, n))
    Q[0:3, 0:3] = NOISE.Q_move(float(ekf.x[2]), 0.1)

    def predict():
        state["x"] = A @ state["x"]
        state["P"] = A @ state["P"] @ A.T + Q

    return _median_time(update, repeats), _median_time(predict, repeats)


def _repeats_dense(N: int) -> int:
    return 15 if N <= 100 else 7 if N <= 200 else 3 if N <= 500 else 2


def run_filter_bench(quick: bool = False, seed: int = 0) -> dict:
    """Time ours vs filterpy vs the paper's form; returns a dict (see format_table)."""
    from threadpoolctl import threadpool_limits

    sizes = QUICK_SIZES if quick else SIZES
    rng = np.random.default_rng(seed)
    filters = {N: _build_filter(N, rng) for N in sizes}

    # 1 vs 2 BLAS threads for our update and prediction.
    threads = {}
    for N in sizes:
        row = {}
        for t in (1, 2):
            with threadpool_limits(limits=t, user_api="blas"):
                row[t] = _time_ours(filters[N], N, rng, repeats=30 if N <= 500 else 15)
        threads[N] = row
    two_better_everywhere = all(threads[N][2][0] < threads[N][1][0] for N in sizes)
    blas_threads = 2 if two_better_everywhere else 1
    if blas_threads == 1:
        limit_blas_threads(1)

    rows = []
    with threadpool_limits(limits=blas_threads, user_api="blas"):
        for N in sizes:
            ekf = filters[N]
            ours_update, ours_predict, t_pass = _time_ours(
                ekf, N, rng, repeats=50 if N <= 500 else 25
            )
            reps = _repeats_dense(N)
            fp_update, fp_predict = _time_filterpy(ekf, N, rng, reps)
            paper_update, paper_predict = _time_paper(ekf, N, rng, max(1, reps - 1))
            rows.append(
                {
                    "N": N,
                    "n": ekf.n,
                    "k": K_VISIBLE,
                    "ours_update_s": ours_update,
                    "ours_predict_s": ours_predict,
                    "ours_update_1thread_s": threads[N][1][0],
                    "ours_update_2threads_s": threads[N][2][0],
                    "ours_predict_1thread_s": threads[N][1][1],
                    "ours_predict_2threads_s": threads[N][2][1],
                    "filterpy_update_s": fp_update,
                    "filterpy_predict_s": fp_predict,
                    "paper_update_s": paper_update,
                    "paper_predict_s": paper_predict,
                    "pass_over_P_s": t_pass,
                    "peak_extra_fraction": _peak_fraction(ekf, N, rng),
                    "speedup_vs_filterpy": fp_update / ours_update,
                    "speedup_vs_paper": paper_update / ours_update,
                    "ours_over_pass": ours_update / t_pass,
                    "predict_speedup_vs_filterpy": fp_predict / ours_predict,
                    "predict_speedup_vs_paper": paper_predict / ours_predict,
                }
            )
    by_n = {r["N"]: r for r in rows}

    def target(name, N, value_of, op, limit):
        if N not in by_n:
            return {"name": name, "value": None, "target": f"{op} {limit:g}", "pass": None}
        value = value_of(by_n[N])
        ok = value >= limit if op == ">=" else value <= limit if op == "<=" else value < limit
        return {"name": name, "value": value, "target": f"{op} {limit:g}", "pass": bool(ok)}

    targets = [
        target("N=500 speedup vs filterpy", 500, lambda r: r["speedup_vs_filterpy"], ">=", 40),
        target("N=500 ours / pass over P", 500, lambda r: r["ours_over_pass"], "<=", 4),
        target("N=1000 speedup vs filterpy", 1000, lambda r: r["speedup_vs_filterpy"], ">=", 100),
        target("N=1000 prediction [us]", 1000, lambda r: r["ours_predict_s"] * 1e6, "<", 50),
    ]
    # Extra memory is O(n m): a fraction ~3m/n of P, so the target is for the large sizes.
    big = [r for r in rows if r["N"] >= 500] or [rows[-1]]
    worst_peak = max(r["peak_extra_fraction"] for r in big)
    targets.append(
        {
            "name": f"peak extra memory / P bytes (N>={big[0]['N']})",
            "value": worst_peak,
            "target": "< 0.2",
            "pass": worst_peak < 0.2,
        }
    )
    return {
        "sizes": list(sizes),
        "k": K_VISIBLE,
        "quick": quick,
        "blas_threads": blas_threads,
        "rows": rows,
        "targets": targets,
    }


def format_table(result: dict) -> str:
    """Human-readable table of run_filter_bench's dict, targets with PASS/FAIL."""
    us = 1e6
    lines = [
        f"EKF-SLAM bench: k = {result['k']} detections per "
        f"update, BLAS threads = {result['blas_threads']}"
        " (references under the same setting)",
        "",
    ]
    head = (
        f"{'N':>5} {'n':>5} | {'ours':>9} {'filterpy':>11} {'paper':>11} {'pass P':>9} | "
        f"{'x fp':>7} {'x paper':>8} {'/pass':>6} | {'peak/P':>6} | {'ours 1t':>8} {'ours 2t':>8}"
    )
    lines += ["update [us]".center(len(head)), head, "-" * len(head)]
    for r in result["rows"]:
        lines.append(
            f"{r['N']:>5} {r['n']:>5} | {r['ours_update_s'] * us:>9.0f} "
            f"{r['filterpy_update_s'] * us:>11.0f} "
            f"{r['paper_update_s'] * us:>11.0f} {r['pass_over_P_s'] * us:>9.0f} "
            f"| {r['speedup_vs_filterpy']:>7.1f} "
            f"{r['speedup_vs_paper']:>8.1f} {r['ours_over_pass']:>6.2f} "
            f"| {r['peak_extra_fraction']:>6.3f} | "
            f"{r['ours_update_1thread_s'] * us:>8.0f} {r['ours_update_2threads_s'] * us:>8.0f}"
        )
    head2 = (
        f"{'N':>5} {'n':>5} | {'ours':>9} {'filterpy':>11} {'paper':>11} | "
        f"{'x fp':>8} {'x paper':>8} | {'ours 1t':>8} {'ours 2t':>8}"
    )
    lines += ["", "prediction (move) [us]".center(len(head2)), head2, "-" * len(head2)]
    for r in result["rows"]:
        lines.append(
            f"{r['N']:>5} {r['n']:>5} | {r['ours_predict_s'] * us:>9.1f} "
            f"{r['filterpy_predict_s'] * us:>11.0f} "
            f"{r['paper_predict_s'] * us:>11.0f} | {r['predict_speedup_vs_filterpy']:>8.0f} "
            f"{r['predict_speedup_vs_paper']:>8.0f} | {r['ours_predict_1thread_s'] * us:>8.1f} "
            f"{r['ours_predict_2threads_s'] * us:>8.1f}"
        )
    lines += ["", "targets:"]
    for t in result["targets"]:
        verdict = "n/a (size not run)" if t["pass"] is None else ("PASS" if t["pass"] else "FAIL")
        value = "-" if t["value"] is None else f"{t['value']:.3g}"
        lines.append(f"  {t['name']:<40} {value:>8}  target {t['target']:<7} {verdict}")
    return "\n".join(lines)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="N in {50, 100, 200} only")
    args = parser.parse_args(argv)
    print(format_table(run_filter_bench(quick=args.quick)))


if __name__ == "__main__":
    main()
