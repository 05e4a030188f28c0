"""``./maslam bench --section gather``: the paper's gathering question on the real stack.

Every run is the in-process runner (:func:`maslam_testbed.runner.run_in_process`: the
same :class:`~maslam_robot.core.RobotCore` and map exchange as the DDS mode, EKF,
fusion, exploration, planned paths). Per case (a world and a radio range), strategy and
seed: the world's robots explore; at round ``post_round`` the testbed posts one task to
the first robot, the way-point a free point of the true map drawn per seed (at least
``CLEARANCE`` m from every obstacle and wall, the same point for every strategy),
``robots_needed`` = half the team rounded up, ``radius`` 2 m. The run stops when the
task is done and some robot's state shows enough committed, or at ``max_rounds``.

Outputs per run (rounds from the post; :mod:`maslam_testbed.gather_track`): ``done``
(the required number truly within the radius), ``known`` (some robot's own state shows
enough committed), ``told`` (a second robot learned the task: the first meeting that
carried it, a measure of how rare meetings are), messages and bytes of gathering state,
collisions. Per case and strategy: median and quartiles over the seeds (an unfinished
run counts as ``max_rounds`` and is counted apart).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, List, Optional

import numpy as np

from maslam_robot import gather
from maslam_robot.planner import PlanOptions, free_grid

from .runner import build_summary, core_result, run_in_process
from .world import TaskSpec, World

__all__ = ["GATHER_CASES", "run_gather_bench", "format_gather_table", "plot_gather"]

CLEARANCE = 1.0  # m, the way-point's least distance to an obstacle or a wall
# (world file under config/worlds, radio range m): robots meet often (the courtyard at its
# own 15 m), rarely by a shorter radio (5 m), rarely by the layout (outposts: three rooms,
# robots starting far apart, its own 6 m radio)
GATHER_CASES = (("courtyard", 15.0), ("courtyard", 5.0), ("outposts", 6.0))


def waypoint_for(world: World, seed: int) -> np.ndarray:
    """A free point of the true map, drawn by ``seed`` (world frame, m)."""
    grid = free_grid(
        world.bounds, world.obstacles, None, world.robot_radius + CLEARANCE, 0.0,
        PlanOptions(resolution=0.5),
    )  # fmt: skip
    rows, cols = np.nonzero(grid.free)
    k = int(np.random.default_rng([seed, 0x9A7]).integers(0, len(rows)))
    return np.array([grid.xs[cols[k]], grid.ys[rows[k]]])


def run_one(world: World, strategy: str, seed: int, post_round: int, max_rounds: int) -> dict:
    needed = int(math.ceil(len(world.robots) / 2))
    w = waypoint_for(world, seed)
    task = TaskSpec(1, world.robots[0].id, post_round, (float(w[0]), float(w[1])), needed, 2.0)
    world = dataclasses.replace(world, tasks=(task,))
    loop, cores = run_in_process(
        world, seed, max_rounds, overrides={"gather_strategy": strategy}, track_coverage=False
    )
    results = {rid: core_result(c) for rid, c in cores.items()}
    summary = build_summary(world, seed, max_rounds, "in-process", 0.0, loop, results)
    (t,) = summary["gather"]
    return {
        "seed": seed,
        "strategy": strategy,
        "waypoint_world": t["waypoint_world"],
        "done": t["done_after_post"],
        "known": t["known_after_post"],
        "messages": t["messages"],
        "bytes": t["bytes"],
        "rounds": summary["rounds"],
        "collisions": int(sum(r["collisions"] for r in summary["robots"])),
        "learned": t["learned"],
        "committed": t["committed"],
        "spread": t["spread"],
    }


def told_after_post(run: dict, post_round: int) -> Optional[int]:
    """Rounds from the post until a second robot knew the task (None: nobody was told)."""
    rounds = sorted(run["learned"].values())
    return rounds[1] - post_round if len(rounds) > 1 else None


def _stats(runs: List[dict], key: str, cap: int) -> dict:
    v = np.array([cap if r[key] is None else r[key] for r in runs], dtype=float)
    q1, med, q3 = np.percentile(v, [25, 50, 75])
    return {
        "median": float(med),
        "q1": float(q1),
        "q3": float(q3),
        "unfinished": sum(r[key] is None for r in runs),
    }


def run_gather_bench(
    load: Callable[[str], World],
    seeds=range(20),
    cases=GATHER_CASES,
    strategies=gather.STRATEGIES,
    post_round: int = 5,
    max_rounds: int = 300,
    progress: Optional[Callable[[dict], None]] = None,
) -> dict:
    rows, runs = [], []
    for name, radio in cases:
        world = dataclasses.replace(load(name), radio_range=float(radio))
        case = f"{name} r{radio:g}"
        for strategy in strategies:
            these = [run_one(world, strategy, s, post_round, max_rounds) for s in seeds]
            these = [dict(r, told=told_after_post(r, post_round)) for r in these]
            runs += [dict(r, case=case) for r in these]
            cap = max_rounds - post_round
            row = {
                "case": case,
                "strategy": strategy,
                "seeds": len(these),
                "done": _stats(these, "done", cap),
                "known": _stats(these, "known", cap),
                "told": _stats(these, "told", cap),
                "messages": float(np.median([r["messages"] for r in these])),
                "bytes": float(np.median([r["bytes"] for r in these])),
                "collisions": int(sum(r["collisions"] for r in these)),
            }
            rows.append(row)
            if progress is not None:
                progress(row)
    return {"rows": rows, "runs": runs, "post_round": post_round, "max_rounds": max_rounds}


def _q(s: dict) -> str:
    text = f"{s['median']:.0f} [{s['q1']:.0f}, {s['q3']:.0f}]"
    return text + (f" ({s['unfinished']} unfinished)" if s["unfinished"] else "")


def format_gather_table(result: dict) -> str:
    lines = [
        "| case | strategy | done | known | told | messages | bytes | collisions |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in result["rows"]:
        lines.append(
            f"| {r['case']} | {r['strategy']} | {_q(r['done'])} | {_q(r['known'])} | "
            f"{_q(r['told'])} | "
            f"{r['messages']:.0f} | {r['bytes']:.0f} | {r['collisions']} |"
        )
    return "\n".join(lines)


def plot_gather(result: dict, path) -> None:
    """Box plots of done and known per case and strategy (the stand-in's picture)."""
    from .gather_sim import plot_cases

    cap = result["max_rounds"] - result["post_round"]
    plot_cases(result["runs"], str(path), cap, title="the real stack (in-process)")
