"""BLAS threading of the MASLAM programs: one thread per process.

Why: a MASLAM run is one process per robot plus the testbed, on a machine with few
cores.  OpenBLAS threads of several processes oversubscribe the cores, and an
OpenBLAS thread that waits for work spins, so a 2-thread BLAS in a loaded process
can be many times slower than a 1-thread one.  Measured with maslam_robot.bench on
the 2-core development machine while other two-robot runs were going on (load
average ~2): EKF update with k = 10 detections, 1 thread vs 2 threads,
N = 500 landmarks 1.6-4.0 ms vs 4.0-13.7 ms, N = 1000 4.4-10.4 ms vs 22-46 ms;
N <= 200 from equal to 40x slower (N = 50: 0.2 ms vs 8 ms in one run); a bare
rank-20 dgemm on P at n = 1005, 1.0 ms vs 16 ms.  Only with a momentarily free
second core did 2 threads win (once, N = 1000: 3.0 ms vs 5.4 ms).

Call limit_blas_threads() at the start of every program.  threadpoolctl limits the
libraries loaded *at that moment*, and numpy and scipy each ship their own OpenBLAS,
so the function loads both first.
"""

from __future__ import annotations

import os
import sys

_THREAD_ENV_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
_limiter = None  # keeps the threadpoolctl limit alive for the process's lifetime


def limit_blas_threads(threads: int = 1) -> bool:
    """Limit the BLAS libraries of this process (and of its children) to ``threads`` threads.

    Sets OPENBLAS/OMP/MKL_NUM_THREADS (read by libraries loaded later and by child
    processes), loads numpy's and scipy's BLAS and limits both with threadpoolctl.
    Without threadpoolctl only the environment variables are set, which work only if
    numpy was not imported yet.  Returns True if the limit is in force.
    """
    global _limiter
    threads = int(threads)
    if threads < 1:
        raise ValueError(f"threads must be >= 1, got {threads}")
    numpy_was_loaded = "numpy" in sys.modules
    for var in _THREAD_ENV_VARS:
        os.environ[var] = str(threads)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return not numpy_was_loaded
    import numpy  # noqa: F401  (load numpy's OpenBLAS)
    import scipy.linalg.blas  # noqa: F401  (and scipy's own copy, which the EKF update calls)

    _limiter = threadpool_limits(limits=threads, user_api="blas")
    return True


def blas_threads() -> list:
    """(library file, threads) of every BLAS loaded in this process (empty if unknown)."""
    try:
        from threadpoolctl import threadpool_info
    except ImportError:
        return []
    return [
        (i.get("filepath"), i.get("num_threads"))
        for i in threadpool_info()
        if i.get("user_api") == "blas"
    ]
