#!/usr/bin/env python3
"""Issue 12's fault worlds against the same worlds without their fault, on the same seeds.

    tools/fault_vs_clean.py [--seeds 10] [--rounds 100]
                            [--worlds courtyard_twin_fiducial courtyard_biased ...]

Runs every fault world, and the same world without its fault (``faults.without_faults``: no
``bias``, no ``misidentify``, every landmark reporting its own id; for the twin fiducial
that is courtyard_scripted plus an honest post 30, so that both runs draw the same noise),
in-process on seeds 0..seeds-1, and prints per world and robot: the landmark RMSE of its
final fused map pooled over the seeds (the root of the mean squared error over every
landmark of every run); its ratio to the run without the fault; the same ratio over only
the landmarks both runs' maps hold (``common``: a map that holds fewer landmarks may look
better or worse for that alone); the mean number of landmarks; the landmark and map
ANEES (sum of NEES over sum of dof; 1 when consistent); in how many runs the final
landmark and map NEES were both inside the two-sided 99.9 % chi-square bounds, and on how
many rounds, over all runs, either was outside them (``rounds out``: the fused map of
every round, not only the last); the map
versions refused whole (``fusion_refused``) and those fused without the anchors outside
the largest consistent set (``anchors_dropped``), summed over the runs.

Errors are taken against the true landmark of each entry: for the twin fiducial, robot
3's entry 13 is post 30's code, so its error is large (robot 3 is the one the fault lies
to, and its own map holds the lie).
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

import numpy as np
import yaml
from scipy.stats import chi2

from maslam_robot import entries
from maslam_testbed.faults import without_faults
from maslam_testbed.metrics import evaluate, truth_of_entry
from maslam_testbed.runner import build_summary, core_result, run_in_process
from maslam_testbed.world import load_world

FAULT_WORLDS = ("courtyard_twin_fiducial", "courtyard_biased", "courtyard_misidentified")


def without_fault(path: Path, out_dir: Path) -> Path:
    """The world file ``path`` without its faults (:func:`faults.without_faults`), written
    into ``out_dir``."""
    data = without_faults(yaml.safe_load(path.read_text()))
    out = out_dir / f"{data['name']}.yaml"
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out


def landmark_errors(M, world, rid: int) -> dict:
    """``{landmark id: squared error}`` of the landmarks of map ``M`` (robot ``rid``'s
    frame, compass worlds)."""
    start = np.asarray(world.robot_by_id(rid).start, dtype=float)
    out = {}
    for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
        if not entries.is_landmark_kind(k):
            continue
        truth = truth_of_entry(e, k, world, {})
        if truth is None:
            continue
        err = M.x[entries.entry_columns(i)] - (truth - start)
        out[e] = float(err @ err)
    return out


def run(path: Path, seed: int, rounds: int) -> dict:
    """``{robot: {"sq": {landmark: squared error}, "summary": its summary.json entry}}``."""
    world = load_world(path)
    outside: dict = {}

    def on_round(r, loop, cores):  # every round's fused maps, not only the last
        for rid, core in cores.items():
            n = evaluate(core.fused_map(), world, rid, loop.sim.pose(rid), loop.sighting_truth)
            bad = not (inside(n["nees"], "landmarks") and inside(n["nees"], "map"))
            outside[rid] = outside.get(rid, 0) + bad

    loop, cores = run_in_process(world, seed, rounds, on_round=on_round, track_coverage=False)
    results = {rid: core_result(c) for rid, c in cores.items()}
    summary = build_summary(world, seed, rounds, "in-process", 0.0, loop, results)
    return {
        r["id"]: {
            "sq": landmark_errors(results[r["id"]]["fused"], world, r["id"]),
            "summary": r,
            "rounds_outside": outside.get(r["id"], 0),
        }
        for r in summary["robots"]
    }


def inside(nees: dict, key: str) -> bool:
    if nees.get(key) is None:
        return True
    dof = nees[f"{key}_dof"]
    return bool(chi2.ppf(0.0005, dof) <= nees[key] <= chi2.ppf(0.9995, dof))


def row(label: str, rid: int, runs: list, clean: list) -> str:
    """One robot's line: ``runs`` against ``clean``, seed by seed."""
    sq, sq_clean, sq_c, sq_cc, n_lm = [], [], [], [], []
    nees = {"landmarks": [0.0, 0], "map": [0.0, 0]}
    ok = refused = dropped = rounds_outside = 0
    for a, b in zip(runs, clean):
        ra, rb = a[rid], b[rid]
        sq += list(ra["sq"].values())
        sq_clean += list(rb["sq"].values())
        both = set(ra["sq"]) & set(rb["sq"])
        sq_c += [ra["sq"][e] for e in both]
        sq_cc += [rb["sq"][e] for e in both]
        n_lm.append(len(ra["sq"]))
        s = ra["summary"]
        for key in nees:
            if s["nees"].get(key) is not None:
                nees[key][0] += s["nees"][key]
                nees[key][1] += s["nees"][f"{key}_dof"]
        ok += inside(s["nees"], "landmarks") and inside(s["nees"], "map")
        refused += s.get("fusion_refused", 0)
        dropped += s.get("anchors_dropped", 0)
        rounds_outside += ra["rounds_outside"]
    rmse = math.sqrt(np.mean(sq))
    ratio = rmse / math.sqrt(np.mean(sq_clean))
    common = math.sqrt(np.mean(sq_c) / np.mean(sq_cc))
    lm_anees = nees["landmarks"][0] / max(nees["landmarks"][1], 1)
    map_anees = nees["map"][0] / max(nees["map"][1], 1)
    return (
        f"{label:36s} {rid:5d}  {rmse:.4f}  {ratio:6.2f}  {common:6.2f}  {np.mean(n_lm):9.1f}  "
        f"{lm_anees:8.2f}  {map_anees:9.2f}  {ok:3d}/{len(runs):<3d} {rounds_outside:8d}  "
        f"{refused:7d}  {dropped:7d}"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=10)
    p.add_argument("--rounds", type=int, default=100)
    p.add_argument("--worlds", nargs="+", default=list(FAULT_WORLDS))
    args = p.parse_args()
    print(f"seeds 0-{args.seeds - 1}, {args.rounds} rounds; ratios to the world without its fault")
    print(
        f"{'world':36s} robot  RMSE m    ratio  common  landmarks  lm ANEES  map ANEES  "
        "inside  rounds out  refused  dropped"
    )
    tmp = Path(tempfile.mkdtemp(prefix="fault_vs_clean-"))
    for name in args.worlds:
        path = Path(f"config/worlds/{name}.yaml")
        clean = [run(without_fault(path, tmp), s, args.rounds) for s in range(args.seeds)]
        runs = [run(path, s, args.rounds) for s in range(args.seeds)]
        for label, these in ((f"{name} (no fault)", clean), (name, runs)):
            for rid in sorted(these[0]):
                print(row(label, rid, these, clean), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
