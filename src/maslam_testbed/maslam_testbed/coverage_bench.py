"""Collaborative exploration benchmark (paper 3.4, FindAll), in-process.

The exploring world is run with its first 1, 2 and 3 robots, with sharing (default
``exact`` fusion, coverage exchanged) and without (``--no-share``), over several seeds.
Measured by the testbed (true poses, true occlusion):

- rounds to reach ``target`` (90 %) of the free area, all robots together;
- speed-up over one robot (rounds of 1 robot / rounds of k robots);
- overlap at the end: the sum of per-robot coverage minus their union (fractions of the
  free area: how much was mapped twice).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .runner import run_in_process


def _rounds_to(series, target):
    for s in series:
        if s["world"] >= target:
            return s["round"] + 1
    return None


def run_coverage_bench(world, seeds=(0, 1, 2), max_rounds=400, target=0.9, counts=(1, 2, 3)):
    rows = []
    for k in counts:
        if k > len(world.robots):
            continue
        sub = dataclasses.replace(world, robots=tuple(world.robots[:k]))
        for share in (True, False):
            if k == 1 and not share:
                continue  # one robot has nobody to share with
            per_seed = []
            t0 = time.monotonic()
            for seed in seeds:
                loop, _ = run_in_process(
                    sub,
                    seed,
                    max_rounds,
                    {"fusion": "exact" if share else "none"},
                    coverage_stop=target,
                )
                cov = loop.coverage
                per_seed.append(
                    {
                        "seed": seed,
                        "rounds_to_target": _rounds_to(cov.series, target),
                        "overlap": cov.overlap(),
                        "coverage": cov.world_fraction(),
                        "collisions": int(sum(loop.sim.collisions.values())),
                    }
                )
            reached = [p["rounds_to_target"] for p in per_seed if p["rounds_to_target"]]
            rows.append(
                {
                    "robots": k,
                    "share": share,
                    "runs": per_seed,
                    "mean_rounds_to_target": float(np.mean(reached))
                    if len(reached) == len(seeds)
                    else None,
                    "mean_overlap": float(np.mean([p["overlap"] for p in per_seed])),
                    "collisions": int(sum(p["collisions"] for p in per_seed)),
                    "wall_s": time.monotonic() - t0,
                }
            )
    one = next((r["mean_rounds_to_target"] for r in rows if r["robots"] == 1), None)
    for r in rows:
        r["speedup"] = (
            (one / r["mean_rounds_to_target"]) if one and r["mean_rounds_to_target"] else None
        )
    three_shared = next((r for r in rows if r["robots"] == 3 and r["share"]), None)
    three_alone = next((r for r in rows if r["robots"] == 3 and not r["share"]), None)
    targets = {
        "3 sharing robots reach the target in <= half the rounds of 1": bool(
            three_shared and three_shared["speedup"] and three_shared["speedup"] >= 2.0
        ),
        "overlap lower with sharing than without (3 robots)": bool(
            three_shared
            and three_alone
            and three_shared["mean_overlap"] < three_alone["mean_overlap"]
        ),
    }
    return {
        "world": world.name,
        "seeds": list(seeds),
        "target": target,
        "max_rounds": max_rounds,
        "rows": rows,
        "targets": targets,
    }


def format_coverage_table(result) -> str:
    lines = [
        f"coverage benchmark: {result['world']}, seeds {result['seeds']}, "
        f"rounds to {100 * result['target']:.0f} % of the free area",
        f"{'robots':>6} {'share':>5} {'rounds':>7} {'speed-up':>8} {'overlap':>8} {'coll':>4}",
    ]
    for r in result["rows"]:
        rounds = f"{r['mean_rounds_to_target']:.1f}" if r["mean_rounds_to_target"] else "n/a"
        speed = f"{r['speedup']:.2f}" if r["speedup"] else "n/a"
        lines.append(
            f"{r['robots']:>6} {('yes' if r['share'] else 'no'):>5} {rounds:>7} {speed:>8} "
            f"{r['mean_overlap']:>8.3f} {r['collisions']:>4}"
        )
    for name, ok in result["targets"].items():
        lines.append(f"{'PASS' if ok else 'FAIL'}  {name}")
    return "\n".join(lines)
