"""DDS against in-process: time per round of one world in both run modes (issue 14).

``./maslam bench --section dds``: ``pairs`` times, back to back, an in-process run, a DDS
run with the default executors, one with ``executor: events`` (where rclpy has the
EventsExecutor) and the in-process run again, of the same world, seed and rounds
(``sharing: lean`` by default, as the scale targets are measured). Each run's ``wall_s``
is its turn loop's time (process start-up and the outputs written afterwards are outside
it). Each DDS time is divided by the mean of the two in-process times around it (the
issue's target: at most 1.5): the host's speed drifts over minutes (by a quarter between
two runs of the same world, README "Scale"), and a reference taken on one side only
carries that drift into the ratio; the two in-process times are printed, so the drift
within a pair shows. The ratio of one pair is still a noisy figure on shared cores,
hence several pairs and their median.

Every DDS summary must equal the in-process one but for the fields that say how or when
it ran (:data:`RUN_FIELDS`): a DDS run that computed something else is no timing of
the same work, so it is reported (``same`` false) rather than hidden; so must the two
in-process runs of a pair (``repeatable``).
"""

from __future__ import annotations

import pathlib
import statistics
from typing import Callable, Optional

# What the runs are given unless told otherwise: lean sharing, as the scale targets are
# measured.
DDS_OVERRIDES: dict = {"fusion": "exact", "sharing": "lean"}

# Summary fields that describe the run, not what it computed.
RUN_FIELDS = ("wall_s", "mode", "run_id", "domain", "pending_requests", "health")


def computed(summary):
    """``summary`` without :data:`RUN_FIELDS`, at every depth."""
    if isinstance(summary, dict):
        return {k: computed(v) for k, v in summary.items() if k not in RUN_FIELDS}
    if isinstance(summary, list):
        return [computed(v) for v in summary]
    return summary


def run_dds_bench(
    world,
    out: pathlib.Path,
    domain: int,
    rounds: int = 20,
    pairs: int = 3,
    seed: int = 0,
    overrides: Optional[dict] = None,
    executors: Optional[tuple] = None,
    progress: Optional[Callable[[dict], None]] = None,
) -> dict:
    """``pairs`` rows ``{"pair", "in_process_s", "dds_s": {executor: s}, "ratio":
    {executor: dds / in-process}, "same": {executor: bool}}`` and the world's name,
    rounds and overrides. DDS runs go to ROS domain ``domain``."""
    from maslam_robot.ros.executors import events_executor_class

    from .cli import run_in_process_cmd
    from .ros.launcher import run_dds

    overrides = dict(DDS_OVERRIDES) if overrides is None else overrides
    if executors is None:
        executors = ("default", "events") if events_executor_class() else ("default",)
    rows = []
    for pair in range(1, pairs + 1):
        here = out / f"pair{pair}"

        def in_process(name):
            return run_in_process_cmd(world, seed, rounds, here / name, overrides, progress=False)

        before = in_process("in_process")
        dds = {}
        for executor in executors:
            over = {**overrides, **({"executor": executor} if executor != "default" else {})}
            dds[executor] = run_dds(
                world,
                seed,
                rounds,
                here / f"dds_{executor}",
                over,
                progress=False,
                record=False,
                domain=domain,
            )
        after = in_process("in_process_after")
        t_before, t_after = float(before["wall_s"]), float(after["wall_s"])
        t_local = (t_before + t_after) / 2
        row = {
            "pair": pair,
            "in_process_s": t_local,
            "in_process_before_s": t_before,
            "in_process_after_s": t_after,
            "dds_s": {e: float(s["wall_s"]) for e, s in dds.items()},
            "ratio": {e: float(s["wall_s"]) / t_local for e, s in dds.items()},
            "same": {e: computed(s) == computed(before) for e, s in dds.items()},
            "repeatable": computed(before) == computed(after),
        }
        rows.append(row)
        if progress is not None:
            progress(row)
    return {"world": world.name, "rounds": rounds, "overrides": overrides, "pairs": rows}


def format_dds_table(result: dict) -> str:
    rows = result["pairs"]
    executors = list(rows[0]["dds_s"]) if rows else []
    head = "pair " + "".join(f"{'DDS ' + e:>16} {'ratio':>6} {'same':>5}" for e in executors)
    lines = [
        f"DDS against in-process: {result['world']}, {result['rounds']} rounds, "
        f"overrides {result['overrides']} (target: ratio <= 1.5; ratio: DDS over the mean "
        "of the in-process runs before and after)",
        head + f" {'in-process before, after':>25} {'repeatable':>10}",
    ]
    for r in rows:
        cells = "".join(
            f"{r['dds_s'][e]:>15.1f}s {r['ratio'][e]:>6.2f} {str(r['same'][e]):>5}"
            for e in executors
        )
        local = f"{r['in_process_before_s']:.1f}s, {r['in_process_after_s']:.1f}s"
        lines.append(f"{r['pair']:>4} {cells} {local:>25} {str(r['repeatable']):>10}")
    for e in executors:
        ratios = sorted(r["ratio"][e] for r in rows)
        if ratios:
            met = sum(x <= 1.5 for x in ratios)
            lines.append(
                f"{e}: ratio {ratios[0]:.2f}-{ratios[-1]:.2f}, median "
                f"{statistics.median(ratios):.2f}, <= 1.5 in {met} of {len(ratios)}"
            )
    return "\n".join(lines)
