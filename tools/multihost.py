#!/usr/bin/env python3
"""Robots on separate hosts over lossy links, measured (README "Robots on separate hosts").

    tools/multihost.py [--world config/worlds/courtyard_scripted.yaml] [--rounds 40]
        [--links 20ms/0%,20ms/5%,20ms/20%] [--seed 0] [--out runs/multihost]

Network namespaces on a bridge of their own (maslam_testbed.netlab: no route off the
machine), the testbed and each robot in its own namespace, delay and loss on the robots'
links emulated in user space (this kernel has no tc netem), every host started with
``./maslam run --role ...``. For every link setting: completed, exit status, lost robots,
missed turns, exchange timeouts, the largest difference of the final estimates from the
in-process run, seconds per round and the ratio to the first setting, frames dropped of
frames forwarded and megabytes on the robots' links. Writes ``<out>/multihost.json``.
Run it from the built environment (``./maslam`` sets it up: ``. install/setup.bash``).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys

TOP = pathlib.Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    from maslam_testbed import multihost_bench as mb
    from maslam_testbed.netlab import unavailable

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--world", default=str(TOP / "config" / "worlds" / "courtyard_scripted.yaml"))
    p.add_argument("--rounds", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--links", default="20ms/0%,20ms/5%,20ms/20%")
    p.add_argument("--out", default="runs/multihost")
    a = p.parse_args(argv)
    why = unavailable()
    if why:
        print(f"multihost: cannot make test hosts here: {why}", file=sys.stderr)
        return 2
    out = pathlib.Path(a.out).resolve()
    links = [x.strip() for x in a.links.split(",") if x.strip()]
    for x in links:
        mb.parse_link(x)  # bad input: a clear error before anything runs
    print(mb.HEADER, flush=True)
    result = mb.run_bench(
        pathlib.Path(a.world).resolve(),
        a.seed,
        a.rounds,
        links,
        out,
        progress=lambda line: print(line, flush=True),
    )
    print(mb.format_table(result))
    out.mkdir(parents=True, exist_ok=True)
    (out / "multihost.json").write_text(json.dumps(result, indent=2))
    print(f"wrote {out / 'multihost.json'}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    sys.exit(main())
