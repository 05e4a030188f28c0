#!/usr/bin/env python3
"""Own map against fused map: where does over-confidence enter, in the filter or in fusion?

    tools/own_vs_fused.py WORLD [--rounds 200] [--runs 16] [--every 10] [--seed 0]

Runs WORLD in-process for seeds seed..seed+runs-1 and, every ``--every`` rounds, takes the
landmark NEES of each robot's own map (its own sensors only) and of its fused map against
the truth, and the NEES of every origin the fused map holds (2 dof each). Prints the ANEES
(sum of NEES / sum of dof over the runs; 1 when consistent)
per robot, map and round. With M runs of about n landmark dof each, one round's ANEES has
a standard deviation of about sqrt(2 / (M n)). If the own maps are consistent and the
fused ones are not, the fusion (or what makes two own maps correlated) is to blame.
"""

from __future__ import annotations

import argparse

from maslam_testbed.metrics import evaluate
from maslam_testbed.runner import run_in_process
from maslam_testbed.world import load_world


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("world")
    p.add_argument("--rounds", type=int, default=200)
    p.add_argument("--runs", type=int, default=16)
    p.add_argument("--every", type=int, default=10)
    p.add_argument("--seed", type=int, default=0, help="first seed")
    args = p.parse_args()
    world = load_world(args.world)
    sums: dict = {}  # (robot, "own"|"fused", round) -> [sum of NEES, sum of dof, runs]

    def on_round(r, loop, cores):
        if r % args.every != args.every - 1:
            return
        for rid, core in cores.items():
            for name, M in (("own", core.own_map()), ("fused", core.fused_map())):
                ev = evaluate(M, world, rid, loop.sim.pose(rid), loop.sighting_truth)
                nees = ev["nees"]
                for o in ev["origins"] if name == "fused" else ():
                    acc = sums.setdefault((rid, f"orig{o['of']}", r), [0.0, 0, 0])
                    acc[0] += float(o["nees"])
                    acc[1] += int(o["nees_dof"])
                    acc[2] += 1
                if nees["landmarks"] is None:
                    continue
                acc = sums.setdefault((rid, name, r), [0.0, 0, 0])
                acc[0] += float(nees["landmarks"])
                acc[1] += int(nees["landmarks_dof"])
                acc[2] += 1

    for seed in range(args.seed, args.seed + args.runs):
        run_in_process(world, seed, args.rounds, on_round=on_round, track_coverage=False)
        print(f"seed {seed} done", flush=True)
    print("robot  map    round  ANEES (landmarks; origin <id>: that origin)  runs")
    for (rid, name, r), (nees, dof, runs) in sorted(sums.items()):
        print(f"{rid:5d}  {name:5s}  {r + 1:5d}  {nees / dof:14.3f}  {runs:4d}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
