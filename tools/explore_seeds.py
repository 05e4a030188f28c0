#!/usr/bin/env python3
"""The exploring demo over many seeds (issue 11: explorers without a compass at any start
heading): what ``./maslam run --world WORLD --seed S --in-process`` does (the default
100 rounds, stop at 95 % of the free area truly seen), for seeds 0..S-1, and per run:
collisions, rounds played, true coverage, whether every robot learned every other frame,
the worst origin error (m, rad), and the least clearance of any robot's true disc to the
arena's walls (m; negative would be outside). In-process; the DDS runs give the same
figures (the in-process runner is the reference of the DDS one).

    tools/explore_seeds.py SEEDS WORLD.yaml [ROUNDS]
"""

import sys

import numpy as np

from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.world import load_world


def wall_clearance(world, loop) -> float:
    """Least distance from a robot's true disc to a wall, over every robot and pose."""
    xmin, ymin, xmax, ymax = world.bounds
    least = np.inf
    for spec in world.robots:
        p = np.array([q[:2] for q in loop.sim.path(spec.id)])
        gaps = np.stack([p[:, 0] - xmin, p[:, 1] - ymin, xmax - p[:, 0], ymax - p[:, 1]])
        least = min(least, float(gaps.min()) - world.robot_radius)
    return least


def main(argv) -> int:
    seeds, path = int(argv[1]), argv[2]
    rounds = int(argv[3]) if len(argv) > 3 else 100
    world = load_world(path)
    team = {s.id for s in world.robots}
    rows = []
    for seed in range(seeds):
        loop, cores = run_in_process(world, seed, rounds, coverage_stop=0.95)
        results = {r: core_result(c) for r, c in cores.items()}
        summ = build_summary(world, seed, rounds, "in-process", 0.0, loop, results)
        learned = all({o["of"] for o in r["origins"]} == team - {r["id"]} for r in summ["robots"])
        errs = [o["error"] for r in summ["robots"] for o in r["origins"]]
        rads = [o.get("heading_error", 0.0) for r in summ["robots"] for o in r["origins"]]
        row = {
            "seed": seed,
            "collisions": sum(r["collisions"] for r in summ["robots"]),
            "rounds": summ["rounds"],
            "coverage": summ["world_coverage"],
            "all_origins": learned,
            "worst_origin_m": max(errs) if errs else float("nan"),
            "worst_origin_rad": max(rads) if rads else float("nan"),
            "wall_clearance": wall_clearance(world, loop),
        }
        rows.append(row)
        print(
            " ".join(
                f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in row.items()
            ),
            flush=True,
        )
    col = sum(r["collisions"] for r in rows)
    stopped = [r["rounds"] for r in rows if r["coverage"] >= 0.95]
    print(
        f"{path}: {len(rows)} seeds, collisions {col}, all origins learned in "
        f"{sum(r['all_origins'] for r in rows)}, stopped at 95 % in {len(stopped)} "
        f"(rounds mean {np.mean(stopped) if stopped else float('nan'):.0f}, "
        f"{min(stopped, default=0)}-{max(stopped, default=0)}), coverage of the others "
        f"{[round(r['coverage'], 3) for r in rows if r['coverage'] < 0.95]}, worst origin "
        f"mean {np.mean([r['worst_origin_m'] for r in rows]):.2f} m / "
        f"{np.mean([r['worst_origin_rad'] for r in rows]):.3f} rad, max "
        f"{max(r['worst_origin_m'] for r in rows):.2f} m / "
        f"{max(r['worst_origin_rad'] for r in rows):.3f} rad, least wall clearance "
        f"{min(r['wall_clearance'] for r in rows):.3f} m",
        flush=True,
    )
    return 0 if col == 0 and all(r["all_origins"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv))
