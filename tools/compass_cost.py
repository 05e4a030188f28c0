#!/usr/bin/env python3
"""The accuracy cost of losing the compass (issue 11): for each world, the mean over
seeds 0..S-1 and robots of the final landmark RMSE and of each estimated origin's error
(m; rad: the estimated frame's rotation, without a compass). In-process runs.

    tools/compass_cost.py SEEDS ROUNDS WORLD.yaml [WORLD.yaml ...]
"""

import sys

import numpy as np

from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.world import load_world

seeds, rounds = int(sys.argv[1]), int(sys.argv[2])
out = {}
for path in sys.argv[3:]:
    w = load_world(path)
    rm, om, orad = [], [], []
    for s in range(seeds):
        loop, cores = run_in_process(w, s, rounds, track_coverage=False)
        results = {r: core_result(c) for r, c in cores.items()}
        summ = build_summary(w, s, rounds, "in-process", 0.0, loop, results)
        for r in summ["robots"]:
            rm.append(r["landmark_rmse"])
            for o in r["origins"]:
                om.append(o["error"])
                if "heading_error" in o:
                    orad.append(o["heading_error"])
    out[path] = {
        "landmark_rmse": float(np.mean(rm)),
        "origin_m": float(np.mean(om)),
        "origin_rad": float(np.mean(orad)) if orad else None,
        "n_origins": len(om),
    }
    print(path, out[path], flush=True)
