#!/usr/bin/env python3
"""How consistent a robot's own map is along the direction no relative measurement sees:
the common rotation of its pose and all its landmarks about its start (issue 11).

    tools/rotation_nees.py WORLD [--runs 30] [--rounds 300] [--robot 1] [--first-estimates]

With ``N = [(-y_r, x_r, 1), (-y_i, x_i) per landmark, 0 for the origin]`` at the TRUE
state in the robot's start frame, the rotation that best explains the error ``e`` is
``d = N^T e / N^T N``, and its NEES ``(N^T e)^2 / (N^T P N)`` is chi-square with 1 dof
when the filter is consistent. Range-bearing EKF-SLAM's known failure is spurious
information along this direction (its variance ``N^T P N`` shrinks below the error's):
this prints the mean over runs every 50 rounds, the fraction of rounds with the mean
above the two-sided 95 % bound for that many runs, and the same for the heading alone.
Runs in-process with sharing off; in the built environment.
"""

import argparse
import warnings

import numpy as np
from scipy.stats import chi2

from maslam_robot import entries
from maslam_robot.models import wrap_angle
from maslam_testbed.runner import run_in_process
from maslam_testbed.world import load_world


def rotation_nees(M, world, rid, true_pose_world):
    own = world.to_own_frame(rid, true_pose_world[None, :2])[0]
    theta = world.frame_of(rid)[1]
    err = np.zeros(M.x.shape[0])
    N = np.zeros(M.x.shape[0])
    err[:2] = M.x[:2] - own
    err[2] = wrap_angle(float(M.x[2]) - (float(true_pose_world[2]) - theta))
    N[:3] = [-own[1], own[0], 1.0]
    for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
        if not entries.is_landmark_kind(k):
            continue  # the origin is the rotation's centre; no sightings without sharing
        truth = world.to_own_frame(rid, world.landmark_by_id(e).point[None])[0]
        c = entries.entry_columns(i)
        err[c] = M.x[c] - truth
        N[c] = [-truth[1], truth[0]]
    var, var_h = float(N @ M.P @ N), float(M.P[2, 2])
    # no variance yet (the heading's is 0 until the first turn): nothing to judge
    return (
        float(N @ err) ** 2 / var if var > 1e-15 else np.nan,
        err[2] ** 2 / var_h if var_h > 1e-15 else np.nan,
    )


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("world")
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--rounds", type=int, default=300)
    ap.add_argument("--robot", type=int, default=1)
    ap.add_argument("--first-estimates", action="store_true")
    a = ap.parse_args()
    world = load_world(a.world)
    rid = a.robot
    values = np.zeros((a.runs, a.rounds, 2))
    overrides = {"fusion": "none", "first_estimates": a.first_estimates}
    for run in range(a.runs):

        def on_round(r, loop, cores, run=run):
            values[run, r] = rotation_nees(cores[rid].own_map(), world, rid, loop.sim.pose(rid))

        run_in_process(world, run, a.rounds, overrides, on_round=on_round, track_coverage=False)
    with warnings.catch_warnings():  # rounds with no variance yet in any run: nan
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(values, axis=0)
    lo, hi = chi2.ppf([0.025, 0.975], a.runs) / a.runs
    print(f"{world.name}, {a.runs} runs, first_estimates {a.first_estimates}: mean NEES (1 dof)")
    for r in range(49, a.rounds, 50):
        print(f"  round {r + 1:5d}: rotation {mean[r, 0]:.2f}, heading {mean[r, 1]:.2f}")
    for j, name in enumerate(("rotation", "heading")):
        s = mean[np.isfinite(mean[:, j]), j]
        print(
            f"{name}: mean {s.mean():.2f}, above the 95 % bound [{lo:.2f}, {hi:.2f}] on "
            f"{100 * np.mean(s > hi):.1f} % of rounds, below on {100 * np.mean(s < lo):.1f} %"
        )


if __name__ == "__main__":
    main()
