"""Stand-in simulation of the paper's gathering question (2.3, issue 16): a first slice.

**This is not the full-system benchmark.** It runs no EKF, no exchange over ROS and no
robot core: robots move without noise, know their true poses and the true map, and
learn each other's origins exactly at a meeting. It exists to exercise the pure parts
of :mod:`maslam_robot.gather` (task, shared state, managers, strategies) and
:mod:`maslam_robot.planner` together and to give first, provisional numbers; later
sessions wire the task through the real robot core and map exchange, and the answer to
the issue comes from that benchmark, not from this one.

Model
-----
Robots of a world file start where it says. Each round every robot takes one command
(a TURN, or a MOVE of at most ``step`` m), as in the testbed. A robot that does not GO
*roams*: it plans (:func:`maslam_robot.planner.plan_path`, margins of the robot radius)
to a random free point (seeded) and follows the plan, then picks the next. At round
``post_round`` the task (way-point ``waypoint_world``, moved into robot ``post_to``'s
frame) is posted to robot ``post_to``. After the moves, every pair within radio range
(true distance) *meets*: each sends the other its :class:`GatherState` (2 messages; the
bytes are those of its JSON form), both merge, both learn each other's and all the
origins the other knows (so relays pass origins on); under ``managed`` the
higher-ranked one then assigns the pair's roles. Goodness is the trace of the position
covariance a robot's odometry alone would give (``sum (forward * d)^2`` over its
moves; a stand-in for the EKF's). A GOing robot plans to the disc of ``0.7 radius``
around the way-point, with robots already there as obstacles, and stops at the end of
its plan.

Outputs, per run (rounds counted from the post): ``done`` (first round at which
``robots_needed`` robots are within ``radius`` of the way-point, true positions),
``known`` (first round some robot's state shows enough committed), ``all_committed_know``
(first round every committed robot's does), ``learned`` and ``committed`` (robot ->
round), ``messages``, ``bytes``, ``collisions`` (moves whose swept disc touched an
obstacle or wall, true geometry) and ``robot_overlaps`` (robot discs that overlapped
at the end of a round: robots do not avoid each other while roaming in this slice).

Run ``python -m maslam_testbed.gather_sim --help``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from typing import Dict, List, Optional

import numpy as np

from maslam_robot import gather
from maslam_robot.models import MOVE, wrap_angle
from maslam_robot.planner import REACHED, PlanOptions, free_grid, plan_path, segment_clearance

from .world import World, load_world

__all__ = ["GatherConfig", "run_gather", "summarise", "main"]


@dataclass(frozen=True)
class GatherConfig:
    strategy: str = "go_straight"
    robots_needed: Optional[int] = None  # default ceil(n / 2)
    radius: float = 2.0
    post_round: int = 0
    post_to: Optional[int] = None  # default the first robot
    max_rounds: int = 600
    step: float = 1.0
    resolution: float = 0.5
    radio_range: Optional[float] = None  # default the world's


class _Robot:
    def __init__(self, spec):
        self.id = spec.id
        self.start = np.asarray(spec.start, dtype=float)
        self.pose = spec.start_pose.copy()  # world frame
        self.commands: List[tuple] = []
        self.going = False
        self.arrived = False
        self.var = 0.0
        self.state = gather.empty_state()
        self.origins: Dict[int, np.ndarray] = {}  # robot -> its origin in this robot's frame


def _free_points(world: World, grid, rng, n: int) -> np.ndarray:
    rows, cols = np.nonzero(grid.free)
    pick = rng.integers(0, len(rows), size=n)
    return np.stack([grid.xs[cols[pick]], grid.ys[rows[pick]]], axis=1)


def _plan(world, grid, pose, goal, goal_radius, extra=()):
    obstacles = list(world.obstacles) + list(extra)
    free = grid.grid
    if extra:  # robots standing at the way-point are obstacles to the ones coming
        free = free_grid(world.bounds, obstacles, None, world.robot_radius, 0.0, grid.options)
    plan = plan_path(
        pose, goal, goal_radius, world.bounds, obstacles, None, world.robot_radius,
        options=grid.options, grid=free,
    )  # fmt: skip
    return list(plan.commands) if plan.status == REACHED else None


class _Grid:
    def __init__(self, grid, options):
        self.grid = grid
        self.options = options
        self.free = grid.free
        self.xs = grid.xs
        self.ys = grid.ys


def run_gather(world: World, config: GatherConfig, seed: int, waypoint_world=None) -> dict:
    """One run of the stand-in (module docstring); returns its outputs."""
    rng = np.random.default_rng(seed)
    options = PlanOptions(resolution=config.resolution, step=config.step)
    base = free_grid(world.bounds, world.obstacles, None, world.robot_radius, 0.0, options)
    grid = _Grid(base, options)
    robots = [_Robot(spec) for spec in world.robots]
    by_id = {r.id: r for r in robots}
    n = len(robots)
    needed = config.robots_needed or int(math.ceil(n / 2))
    post_to = config.post_to if config.post_to is not None else robots[0].id
    radio = world.radio_range if config.radio_range is None else config.radio_range
    if waypoint_world is None:
        waypoint_world = _free_points(world, grid, rng, 1)[0]
    waypoint_world = np.asarray(waypoint_world, dtype=float)
    poster = by_id[post_to]
    w_own = waypoint_world - poster.start
    task = gather.GatherTask(
        task_id=1,
        frame=post_to,
        waypoint=(float(w_own[0]), float(w_own[1])),
        robots_needed=needed,
        radius=float(config.radius),
    )
    own_bounds = np.array(world.bounds, dtype=float) - np.tile(poster.start, 2)
    own_obstacles = [(p - poster.start, r, h) for p, r, h in world.obstacles]
    gather.check_task(task, world.robot_ids, own_bounds, own_obstacles, None, world.robot_radius)
    out: dict = {"seed": seed, "strategy": config.strategy, "robots_needed": needed}
    out.update(done=None, known=None, all_committed_know=None, messages=0, bytes=0)
    out.update(collisions=0, robot_overlaps=0, waypoint_world=waypoint_world.tolist())
    for rnd in range(config.max_rounds):
        if rnd == config.post_round:
            poster.state = gather.learn(poster.state, task, post_to, rnd)
        for r in robots:
            _turn(world, grid, config, r, robots, task, waypoint_world, rnd, rng, out)
        _meet(robots, radio, config.strategy, task, waypoint_world, rnd, out)
        _record(robots, task, waypoint_world, world.robot_radius, rnd, config, out)
        if out["done"] is not None and out["known"] is not None:
            break
    out["rounds"] = rnd + 1
    first = robots[0].state
    for r in robots[1:]:
        first = gather.merge_states(first, r.state)
    out["learned"] = {str(b): v - config.post_round for (t, b), v in first.learned.items()}
    out["committed"] = {str(b): v - config.post_round for (t, b), v in first.committed.items()}
    return out


def _turn(world, grid, config, r, robots, task, waypoint_world, rnd, rng, out):
    placed = r.id == task.frame or task.frame in r.origins
    action = gather.EXPLORE
    if task.task_id in r.state.tasks:
        action, r.state = gather.step_commitment(
            config.strategy, r.id, r.state, task.task_id, placed, rnd
        )
    if action == gather.GO and not r.going:
        r.going, r.commands = True, []
    if r.arrived:
        return
    if r.going and not r.commands:
        extra = [(o.pose[:2], world.robot_radius, np.zeros(2)) for o in robots if o.arrived]
        plan = _plan(world, grid, r.pose, waypoint_world, 0.7 * task.radius, extra)
        if plan is None or not plan:
            r.arrived = plan is not None  # an empty plan: already there
            return
        r.commands = plan
    if not r.going and not r.commands:
        goal = _free_points(world, grid, rng, 1)[0]
        r.commands = _plan(world, grid, r.pose, goal, config.resolution) or []
        if not r.commands:
            return
    kind, amount = r.commands.pop(0)
    if kind == MOVE:
        p = r.pose[:2].copy()
        q = p + amount * np.array([math.cos(r.pose[2]), math.sin(r.pose[2])])
        gap = segment_clearance(p, q, world.obstacles, None, world.robot_radius, world.bounds)
        out["collisions"] += int(gap < 0.0)
        r.pose[:2] = q
        r.var += (world.motion.forward * amount) ** 2
    else:
        r.pose[2] = wrap_angle(r.pose[2] + amount)
    if r.going and not r.commands:
        r.arrived = True


def _meet(robots, radio, strategy, task, waypoint_world, rnd, out):
    n = len(robots)
    for i in range(n):
        for j in range(i + 1, n):
            a, b = robots[i], robots[j]
            if np.hypot(*(a.pose[:2] - b.pose[:2])) > radio:
                continue
            a.state = gather.report_goodness(a.state, a.id, rnd, 2.0 * a.var)
            b.state = gather.report_goodness(b.state, b.id, rnd, 2.0 * b.var)
            out["messages"] += 2
            out["bytes"] += _size(a.state) + _size(b.state)
            merged = gather.merge_states(a.state, b.state)
            for x, y in ((a, b), (b, a)):  # origins: direct, then y's relayed ones
                x.origins[y.id] = y.start - x.start
                for k in y.origins:
                    if k != x.id:
                        x.origins.setdefault(k, (y.start + y.origins[k]) - x.start)
            if task.task_id in merged.tasks:
                for x in (a, b):
                    merged = gather.learn(merged, task, x.id, rnd)
                if strategy == "managed":
                    mgr, oth = sorted(
                        (a, b), key=lambda x: gather.rank_key(x.id, merged.goodness[x.id][1])
                    )
                    dist = {x.id: float(np.hypot(*(x.pose[:2] - waypoint_world))) for x in (a, b)}
                    merged = gather.assign_roles(merged, task.task_id, mgr.id, oth.id, dist, rnd)
            a.state = b.state = merged


def _size(state) -> int:
    return len(
        json.dumps(
            {
                "tasks": {k: list(v.__dict__.values()) for k, v in state.tasks.items()},
                "learned": [list(k) + [v] for k, v in state.learned.items()],
                "committed": [list(k) + [v] for k, v in state.committed.items()],
                "roles": [list(k) + list(v) for k, v in state.roles.items()],
                "goodness": [[k, *v] for k, v in state.goodness.items()],
            }
        )
    )


def _record(robots, task, waypoint_world, robot_radius, rnd, config, out):
    since = rnd - config.post_round
    if since < 0:
        return
    near = sum(np.hypot(*(r.pose[:2] - waypoint_world)) <= task.radius for r in robots)
    if out["done"] is None and near >= task.robots_needed:
        out["done"] = since
    if out["known"] is None and any(gather.knows_enough(r.state, 1) for r in robots):
        out["known"] = since
    committed = [r for r in robots if (1, r.id) in r.state.committed]
    if (
        out["all_committed_know"] is None
        and len(committed) >= task.robots_needed
        and all(gather.knows_enough(r.state, 1) for r in committed)
    ):
        out["all_committed_know"] = since
    for i, a in enumerate(robots):
        for b in robots[i + 1 :]:
            out["robot_overlaps"] += int(np.hypot(*(a.pose[:2] - b.pose[:2])) < 2 * robot_radius)


def summarise(runs: List[dict], key: str, max_rounds: int) -> dict:
    """Median and quartiles of ``key`` over runs; unfinished runs count as ``max_rounds``."""
    values = np.array([r[key] if r[key] is not None else max_rounds for r in runs], dtype=float)
    q1, med, q3 = np.percentile(values, [25, 50, 75])
    unfinished = sum(r[key] is None for r in runs)
    return {"median": float(med), "q1": float(q1), "q3": float(q3), "unfinished": unfinished}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m maslam_testbed.gather_sim",
        description="Stand-in simulation of the gathering task (NOT the full-system benchmark).",
    )
    ap.add_argument("--world", action="append", required=True)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--strategy", action="append", choices=gather.STRATEGIES)
    ap.add_argument("--robots-needed", type=int)
    ap.add_argument("--radius", type=float, default=2.0)
    ap.add_argument(
        "--radio-range", type=float, action="append", help="m; repeat for several cases"
    )
    ap.add_argument("--max-rounds", type=int, default=600)
    ap.add_argument("--out", help="write every run's outputs as JSON here")
    ap.add_argument("--plot", help="write box plots of done and known per case here (PNG)")
    args = ap.parse_args(argv)
    table, everything = [], []
    for path in args.world:
        world = load_world(path)
        for radio in args.radio_range or [world.radio_range]:
            case = f"{world.name} r{radio:g}"
            for strategy in args.strategy or gather.STRATEGIES:
                config = GatherConfig(
                    strategy=strategy,
                    robots_needed=args.robots_needed,
                    radius=args.radius,
                    radio_range=radio,
                    max_rounds=args.max_rounds,
                )
                runs = [run_gather(world, config, seed) for seed in range(args.seeds)]
                everything += [dict(run, world=world.name, case=case) for run in runs]
                row = {"world": world.name, "case": case, "strategy": strategy}
                for key in ("done", "known", "all_committed_know"):
                    row[key] = summarise(runs, key, args.max_rounds)
                row["messages"] = float(np.median([r["messages"] for r in runs]))
                row["collisions"] = sum(r["collisions"] for r in runs)
                table.append(row)
                print(_row_text(row), flush=True)
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"table": table, "runs": everything}, fh, indent=1)
    if args.plot:
        plot_cases(everything, args.plot, args.max_rounds)
    return 0


def plot_cases(
    runs: List[dict],
    path: str,
    max_rounds: int,
    title: str = "gather_sim (stand-in, not the full system)",
) -> None:
    """Box plots (median, quartiles, 1.5 IQR whiskers) of ``done`` and ``known`` per case
    and strategy; unfinished runs drawn at ``max_rounds``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(r["case"] for r in runs))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    colours = {"recruit_first": "tab:blue", "go_straight": "tab:orange", "managed": "tab:green"}
    for ax, key in zip(axes, ("done", "known")):
        for k, case in enumerate(cases):
            for j, strategy in enumerate(gather.STRATEGIES):
                vals = [
                    max_rounds if r[key] is None else r[key]
                    for r in runs
                    if r["case"] == case and r["strategy"] == strategy
                ]
                if not vals:
                    continue
                box = ax.boxplot([vals], positions=[4 * k + j], widths=0.8, patch_artist=True)
                box["boxes"][0].set_facecolor(colours[strategy])
        ax.set_xticks([4 * k + 1 for k in range(len(cases))], cases)
        ax.set_title(f"rounds from the post until {key}")
        ax.set_yscale("symlog", linthresh=10.0)  # 0 rounds (known at the post) stays visible
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colours.values()]
    axes[0].legend(handles, list(colours), loc="upper left")
    n = len({r["seed"] for r in runs})
    fig.suptitle(f"{title}: {n} seeds per box")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _row_text(row) -> str:
    def q(s):
        return f"{s['median']:.0f} [{s['q1']:.0f}, {s['q3']:.0f}]" + (
            f" ({s['unfinished']} unfinished)" if s["unfinished"] else ""
        )

    return (
        f"{row['case']:<16} {row['strategy']:<14} done {q(row['done']):<22} "
        f"known {q(row['known']):<22} all committed know {q(row['all_committed_know']):<22} "
        f"messages {row['messages']:.0f} collisions {row['collisions']}"
    )


if __name__ == "__main__":
    sys.exit(main())
