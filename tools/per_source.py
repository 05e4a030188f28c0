#!/usr/bin/env python3
"""What a robot takes in per turn, and what it costs, as the robots grow (issue 14).

    tools/per_source.py WORLD [WORLD ...] [--rounds 40] [--seed 0] [--sharing lean]

Runs each world in-process as ``./maslam bench --section scale`` does
(:func:`maslam_testbed.scale_bench.run_scale_world`) and counts, per robot turn: the
requests it answered, the held maps its replies replaced, the chain steps and the own
joins of the fused map (``fusion.fuse`` calls, eager and lazy), the time in ``fuse``, the
coverage cells it decoded from replies and the time decoding them. The counts do not
depend on the machine's load; the times do. Run in the built environment (after
``source install/setup.bash``).
"""

from __future__ import annotations

import argparse
import collections
import time

from maslam_robot import coverage_grid, exchange, fusion
from maslam_testbed import scale_bench
from maslam_testbed.world import load_world


def count_world(world, rounds: int = 40, seed: int = 0, sharing: str = "lean") -> dict:
    """One run of ``world``: ``{"turns", "turn_ms", "answers", "replaced", "chain_steps",
    "own_joins", "fuse_s", "cells", "decode_s"}`` (totals over every robot's turns)."""
    counts: collections.Counter = collections.Counter()
    fuse_maps = fusion._fuse_maps
    decode = coverage_grid.GridCoverage.decode
    receive = exchange.MapExchange.receive
    answer = exchange.MapExchange.answer

    def counted_fuse(F, M, anchor_kinds, check, lazy):
        t0 = time.perf_counter()
        try:
            return fuse_maps(F, M, anchor_kinds, check, lazy)
        finally:
            counts["fuse_s"] += time.perf_counter() - t0
            counts["own_joins" if lazy else "chain_steps"] += 1

    def counted_decode(self, packed, origin_in_own=None, frame=None):
        t0 = time.perf_counter()
        pieces = decode(self, packed, origin_in_own, frame)
        counts["decode_s"] += time.perf_counter() - t0
        counts["cells"] += sum(len(cells) for _, cells in pieces)
        return pieces

    def counted_receive(self, sender, reply):
        before = {r: h.map for r, h in self.held.items()}
        receive(self, sender, reply)
        counts["replaced"] += sum(1 for r, h in self.held.items() if before.get(r) is not h.map)

    def counted_answer(self, request):
        counts["answers"] += 1
        return answer(self, request)

    patched = [
        (fusion, "_fuse_maps", counted_fuse),
        (coverage_grid.GridCoverage, "decode", counted_decode),
        (exchange.MapExchange, "receive", counted_receive),
        (exchange.MapExchange, "answer", counted_answer),
    ]
    saved = [(owner, name, getattr(owner, name)) for owner, name, _ in patched]
    try:
        for owner, name, f in patched:
            setattr(owner, name, f)
        row = scale_bench.run_scale_world(world, seed, rounds, sharing)
    finally:
        for owner, name, f in saved:
            setattr(owner, name, f)
    out = {k: counts[k] for k in ("answers", "replaced", "chain_steps", "own_joins", "cells")}
    out.update(
        turns=len(world.robots) * rounds,
        turn_ms=row["turn_ms"]["mean"],
        fuse_s=counts["fuse_s"],
        decode_s=counts["decode_s"],
    )
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("worlds", nargs="+")
    p.add_argument("--rounds", type=int, default=40)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sharing", choices=("full", "lean"), default="lean")
    a = p.parse_args()
    print(
        "robots  answers  replaced  chain steps  own joins  fuse ms  cells  decode ms  turn ms"
        "   (per robot turn)"
    )
    for path in a.worlds:
        world = load_world(path)
        c = count_world(world, a.rounds, a.seed, a.sharing)
        n = c["turns"]
        print(
            f"{len(world.robots):>6} {c['answers'] / n:>8.2f} {c['replaced'] / n:>9.2f} "
            f"{c['chain_steps'] / n:>12.2f} {c['own_joins'] / n:>10.2f} "
            f"{1e3 * c['fuse_s'] / n:>8.2f} {c['cells'] / n:>6.0f} "
            f"{1e3 * c['decode_s'] / n:>10.2f} {c['turn_ms']:>8.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
