#!/usr/bin/env python3
"""Behaviour check for refactors: every shipped world and seed gives the same summary.json.

    tools/same_summary.py record DIR [--top TREE] [--seeds 0 1 2] [--worlds a.yaml ...]
    tools/same_summary.py compare DIR_BEFORE DIR_AFTER

``record`` runs ``TREE/maslam run`` (``--no-record``) for every world in
``TREE/config/worlds`` and each seed, in both run modes (DDS and ``--in-process``), and
keeps each summary.json as ``DIR/<world>.<seed>.<mode>.json``. It only shells out to the
tree's own ``./maslam``, so the same script records a tree before and after a change of
its internals. Every run gets ``ROS_DOMAIN_ID`` from ``--domain`` (default 180) so it
cannot cross a test's graph.

``compare`` drops ``wall_s``, compares ``world_file`` by file name (the trees live in
different folders) and everything else exactly (floats to the bit, as JSON writes them);
it prints one line per pair and exits 1 if any differs or is missing.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile

IGNORED = ("wall_s", "run_id", "domain")  # per run by design


def record(out: pathlib.Path, top: pathlib.Path, seeds, worlds, domain: int, rounds) -> int:
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    world_files = (
        [pathlib.Path(w) for w in worlds]
        if worlds
        else sorted((top / "config" / "worlds").glob("*.yaml"))
    )
    failures = 0
    for wf in world_files:
        for seed in seeds:
            for mode in ("dds", "in-process"):
                with tempfile.TemporaryDirectory() as tmp:
                    cmd = [
                        str(top / "maslam"),
                        "run",
                        "--world",
                        str(wf.resolve()),
                        "--seed",
                        str(seed),
                        "--out",
                        tmp,
                        "--no-record",
                    ]
                    if rounds:
                        cmd += ["--rounds", str(rounds)]
                    if mode == "in-process":
                        cmd.append("--in-process")
                    res = subprocess.run(
                        cmd,
                        cwd=top,
                        env=env,
                        stdout=subprocess.PIPE,
                        stderr=subprocess.STDOUT,
                        text=True,
                    )
                    name = f"{wf.stem}.{seed}.{mode}.json"
                    summary = pathlib.Path(tmp) / "summary.json"
                    if res.returncode != 0 or not summary.exists():
                        failures += 1
                        print(f"FAILED {name}: exit {res.returncode}\n{res.stdout[-2000:]}")
                        continue
                    shutil.copy(summary, out / name)
                    print(f"recorded {name}", flush=True)
    return 1 if failures else 0


def _strip(d: dict) -> dict:
    out = {k: v for k, v in d.items() if k not in IGNORED}
    if "world_file" in out:
        out["world_file"] = pathlib.Path(out["world_file"]).name
    return out


def compare(before: pathlib.Path, after: pathlib.Path) -> int:
    names = sorted(
        {p.name for p in before.glob("*.json")} | {p.name for p in after.glob("*.json")}
    )
    bad = 0
    for n in names:
        a, b = before / n, after / n
        if not (a.exists() and b.exists()):
            print(f"MISSING {n} ({'after' if a.exists() else 'before'})")
            bad += 1
            continue
        da, db = _strip(json.loads(a.read_text())), _strip(json.loads(b.read_text()))
        if da == db:
            print(f"same    {n}")
        else:
            keys = sorted(k for k in set(da) | set(db) if da.get(k) != db.get(k))
            print(f"DIFFERS {n}: {keys}")
            bad += 1
    print(f"{len(names) - bad} same, {bad} differ or missing, of {len(names)}")
    return 1 if bad or not names else 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("out")
    r.add_argument("--top", default=str(pathlib.Path(__file__).resolve().parent.parent))
    r.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    r.add_argument("--worlds", nargs="*")
    r.add_argument("--rounds", type=int, default=None)
    r.add_argument("--domain", type=int, default=180)
    c = sub.add_parser("compare")
    c.add_argument("before")
    c.add_argument("after")
    a = p.parse_args(argv)
    if a.cmd == "record":
        return record(
            pathlib.Path(a.out),
            pathlib.Path(a.top).resolve(),
            a.seeds,
            a.worlds,
            a.domain,
            a.rounds,
        )
    return compare(pathlib.Path(a.before), pathlib.Path(a.after))


if __name__ == "__main__":
    sys.exit(main())
