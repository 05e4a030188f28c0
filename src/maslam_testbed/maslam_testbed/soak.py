"""Long in-process runs that check every robot's filter at every step.

``soak(world_path, rounds)`` runs a world without ROS and, every ``check_every`` rounds,
checks each robot's own EKF state and its fused map: all values finite, ``P``
symmetric to 1e-9 relative (``max|P - P^T| <= 1e-9 max|P|``), ``P + 1e-12 I`` positive
definite (Cholesky), heading in (-pi, pi]. It records the peak resident memory
(``resource.getrusage``, the whole process) after round 1,000 and at the end, and the
state size, so a leak or a filter that slowly goes bad shows.

    from maslam_testbed.soak import soak
    print(soak("config/worlds/loop.yaml", 10_000))
"""

from __future__ import annotations

import inspect
import math
import resource
import time
from typing import Any

import numpy as np

from .runner import run_in_process
from .world import load_world


def check_state(x, P, where: str) -> list:
    """Problems of one state (empty list when fine)."""
    problems = []
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(P))):
        return [f"{where}: non-finite values"]
    scale = float(np.max(np.abs(P))) if P.size else 0.0
    asym = float(np.max(np.abs(P - P.T))) if P.size else 0.0
    if asym > 1e-9 * scale:
        problems.append(f"{where}: asymmetric, max|P-P^T| = {asym:.3g}, max|P| = {scale:.3g}")
    try:
        np.linalg.cholesky(P + 1e-12 * np.eye(P.shape[0]))
    except np.linalg.LinAlgError:
        problems.append(f"{where}: P + 1e-12 I not positive definite")
    if not -math.pi < float(x[2]) <= math.pi:
        problems.append(f"{where}: heading {float(x[2])!r} not in (-pi, pi]")
    return problems


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def soak(
    world_path, rounds: int, check_every: int = 1, seed: int = 0, overrides=None, progress=None
) -> dict:
    """Run ``world_path`` for ``rounds`` rounds in-process, checking as described above.

    Returns ``{"rounds", "checks", "failures" (first 20), "n_failures", "peak_rss_mb_1000",
    "peak_rss_mb_end", "state_dim" (per robot, at the end), "wall_s", ...}``.
    """
    world = load_world(world_path)
    result: dict[str, Any] = {
        "world": str(world_path),
        "rounds": int(rounds),
        "seed": int(seed),
        "check_every": int(check_every),
        "checks": 0,
        "n_failures": 0,
        "failures": [],
        "peak_rss_mb_start": peak_rss_mb(),
        "peak_rss_mb_1000": None,
    }
    t0 = time.monotonic()

    def on_round(r, loop, cores):
        if (r + 1) % check_every == 0 or r + 1 == rounds:
            for rid, core in cores.items():
                problems = check_state(core.ekf.x, core.ekf.P, f"round {r} robot {rid} own")
                F = core.fused_map()
                problems += check_state(F.x, F.P, f"round {r} robot {rid} fused")
                result["checks"] += 2
                result["n_failures"] += len(problems)
                room = 20 - len(result["failures"])
                result["failures"].extend(problems[: max(room, 0)])
        if r + 1 == 1000:
            result["peak_rss_mb_1000"] = peak_rss_mb()
            result["wall_s_1000"] = time.monotonic() - t0
        if progress is not None:
            progress(r + 1, rounds)

    kwargs = {}
    if "track_coverage" in inspect.signature(run_in_process).parameters:
        kwargs["track_coverage"] = False  # the testbed's truth bookkeeping is not the robots'
    loop, cores = run_in_process(world, seed, rounds, overrides, on_round=on_round, **kwargs)
    result["wall_s"] = time.monotonic() - t0
    result["peak_rss_mb_end"] = peak_rss_mb()
    result["state_dim"] = {rid: int(c.ekf.n) for rid, c in cores.items()}
    result["fused_dim"] = {rid: int(c.fused_map().n) for rid, c in cores.items()}
    result["rejected"] = {rid: int(c.stats.rejected) for rid, c in cores.items()}
    result["collisions"] = {rid: int(loop.sim.collisions.get(rid, 0)) for rid in cores}
    result["ok"] = result["n_failures"] == 0
    return result
