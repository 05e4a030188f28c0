"""The testbed's side of the gathering task (issue 16): posting, truth, the record.

Pure Python/numpy, no ROS; :class:`~maslam_testbed.runner.TurnLoop` holds one
:class:`GatherTracker` in both run modes.

- Posting: a world file's ``tasks`` (:class:`~maslam_testbed.world.TaskSpec`, way-point
  in the world frame) are posted at the start of their round, before any robot's turn,
  to their robot, with the way-point moved into that robot's own frame
  (``p_own = p_world - start``, compass); ``post_fn`` is the mode's way of reaching the
  robot (a direct call in-process, the ``post_task`` service over DDS) and returns ""
  or the robot's reason for refusing it.
- Truth: after every round the true positions of all robots (world frame). A task is
  *done* at the first round ``r >= posted`` at whose end ``robots_needed`` robots are
  within ``radius`` of its way-point (true positions, true way-point).
- Record (:meth:`GatherTracker.summary`, ``summary.json``'s ``gather``): per task, from
  the robots' final reports merged (their states are a semilattice: the merge is what
  all of them together knew): round posted, per robot the rounds it learned and
  committed, ``known`` (the first round some robot's own state showed enough committed),
  ``done``, the messages and bytes of gathering state sent, and per round how many
  robots knew, had committed and were within the radius (the spread, for the picture).
  Rounds are the run's round numbers; ``*_after_post`` count from the post.
"""

from __future__ import annotations

from typing import Callable, Dict, List, Optional

import numpy as np

from maslam_robot import gather
from maslam_robot.gather_robot import state_from_wire

__all__ = ["GatherTracker"]

PostFn = Callable[[int, int, float, float, int, float, int], str]


class GatherTracker:
    def __init__(self, world):
        self.world = world
        self.ids = [spec.id for spec in world.robots]
        self.positions: List[np.ndarray] = []  # per round, (n robots, 2), world frame
        self.post_fn: Optional[PostFn] = None
        self.known_fn: Optional[Callable[[int], bool]] = None  # in-process: a robot knows enough
        self.posted: Dict[int, int] = {}  # task -> round posted (accepted)
        self.refused: Dict[int, str] = {}  # task -> the robot's reason
        self.done: Dict[int, int] = {}  # task -> round done (world-file tasks)

    @property
    def has_tasks(self) -> bool:
        return bool(self.world.tasks)

    def start_round(self, round_: int) -> None:
        for spec in self.world.tasks:
            if spec.round != round_ or self.post_fn is None:
                continue
            w = self.world.to_own_frame(spec.robot, [spec.waypoint])[0]
            reason = self.post_fn(
                spec.robot, spec.id, float(w[0]), float(w[1]), spec.robots_needed,
                spec.radius, round_,
            )  # fmt: skip
            if reason:
                self.refused[spec.id] = reason
            else:
                self.posted[spec.id] = round_

    def end_round(self, round_: int, sim) -> None:
        self.positions.append(np.array([sim.pose(rid)[:2] for rid in self.ids]))
        for spec in self.world.tasks:
            if spec.id in self.posted and spec.id not in self.done:
                if self._near(len(self.positions) - 1, spec.waypoint, spec.radius) >= (
                    spec.robots_needed
                ):
                    self.done[spec.id] = round_

    def _near(self, k: int, waypoint_world, radius: float) -> int:
        d = np.hypot(*(self.positions[k] - np.asarray(waypoint_world, dtype=float)).T)
        return int(np.sum(d <= radius))

    def finished(self) -> bool:
        """Every accepted world-file task done (and, where the mode can tell, known)."""
        if not self.has_tasks or len(self.posted) + len(self.refused) < len(self.world.tasks):
            return False
        for tid in self.posted:
            if tid not in self.done:
                return False
            if self.known_fn is not None and not self.known_fn(tid):
                return False
        return True

    # ------------------------------------------------------------------ record
    def summary(self, reports: Dict[int, dict]) -> Optional[list]:
        """Per task, from the robots' final reports (``{robot: report}``); None when no
        task was posted or known (the paper's runs: summary.json has no ``gather``)."""
        state = gather.empty_state()
        gathers = {rid: r["gather"] for rid, r in reports.items() if r and r.get("gather")}
        for g in gathers.values():
            state = gather.merge_states(state, state_from_wire(g["state"]))
        if not state.tasks and not self.world.tasks:
            return None
        out = []
        for spec in self.world.tasks:
            if spec.id in self.refused:
                out.append({"id": spec.id, "robot": spec.robot, "refused": self.refused[spec.id]})
        n_rounds = len(self.positions)
        for tid, task in sorted(state.tasks.items()):
            posted = min(
                (int(g["posted"][str(tid)]) for g in gathers.values() if str(tid) in g["posted"]),
                default=min(r for (t, _), r in state.learned.items() if t == tid),
            )
            start = np.asarray(self.world.robot_by_id(task.frame).start, dtype=float)
            w_world = start + np.asarray(task.waypoint, dtype=float)
            learned = {r: v for (t, r), v in state.learned.items() if t == tid}
            committed = {r: v for (t, r), v in state.committed.items() if t == tid}
            known = [int(g["knew_enough"][str(tid)]) for g in gathers.values()
                     if str(tid) in g["knew_enough"]]  # fmt: skip
            near = [self._near(k, w_world, task.radius) for k in range(n_rounds)]
            done = next(
                (k for k in range(posted, n_rounds) if near[k] >= task.robots_needed), None
            )
            rounds = range(posted, n_rounds)
            out.append(
                {
                    "id": tid,
                    "robot": task.frame,
                    "waypoint_world": [float(v) for v in w_world],
                    "robots_needed": task.robots_needed,
                    "radius": task.radius,
                    "strategy": next(iter(gathers.values()))["strategy"] if gathers else None,
                    "posted": posted,
                    "learned": {str(r): v for r, v in sorted(learned.items())},
                    "committed": {str(r): v for r, v in sorted(committed.items())},
                    "known": min(known) if known else None,
                    "done": done,
                    "known_after_post": min(known) - posted if known else None,
                    "done_after_post": done - posted if done is not None else None,
                    "messages": int(sum(g["messages_sent"] for g in gathers.values())),
                    "bytes": int(sum(g["bytes_sent"] for g in gathers.values())),
                    "spread": {
                        "rounds": list(rounds),
                        "knowing": [sum(v <= k for v in learned.values()) for k in rounds],
                        "committed": [sum(v <= k for v in committed.values()) for k in rounds],
                        "within_radius": near[posted:],
                    },
                }
            )
        return out


def plot_gather_run(path, summary: dict, world, positions) -> None:
    """``gather.png``: per task, left the spread over the rounds (robots that know it,
    have committed, are truly within its radius; the post, known and done marked), right
    the true paths (``positions``: per round, robots x 2, world frame), dotted before the
    robot learned the task and solid after, with the way-point and its radius."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in summary.get("gather", []) if "spread" in t]
    if not tasks:
        return
    pos = np.asarray(positions, dtype=float)
    ids = [spec.id for spec in world.robots]
    fig, axes = plt.subplots(len(tasks), 2, figsize=(12, 4.5 * len(tasks)), squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (ax, mp), t in zip(axes, tasks):
        s = t["spread"]
        ax.step(s["rounds"], s["knowing"], where="post", label="know the task")
        ax.step(s["rounds"], s["committed"], where="post", label="committed")
        ax.step(s["rounds"], s["within_radius"], where="post", label="truly within radius")
        ax.axhline(t["robots_needed"], color="k", lw=0.8, ls=":", label="robots needed")
        for key, style in (("posted", "--"), ("known", "-."), ("done", "-")):
            if t.get(key) is not None:
                ax.axvline(t[key], color="0.4", ls=style, lw=0.8)
                ax.annotate(key, (t[key], len(ids) + 0.1), fontsize=7, color="0.3")
        ax.set_xlabel("round")
        ax.set_ylabel("robots")
        ax.set_ylim(0, len(ids) + 0.5)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="center right")
        ax.set_title(f"task {t['id']} ({t['strategy']}): spread over the rounds", fontsize=9)
        xmin, ymin, xmax, ymax = world.bounds
        mp.plot([xmin, xmax, xmax, xmin, xmin], [ymin, ymin, ymax, ymax, ymin], "k-", lw=1.5)
        for lm in world.landmarks:
            if lm.shape == "circle":
                mp.add_patch(plt.Circle(lm.point, lm.radius, color="0.6"))
            else:
                mp.plot([lm.start[0], lm.end[0]], [lm.start[1], lm.end[1]], "-", color="0.45")
        w = t["waypoint_world"]
        mp.add_patch(plt.Circle(w, t["radius"], fill=False, color="k", ls="--"))
        mp.plot(*w, "k*", ms=10)
        for n, rid in enumerate(ids):
            if len(pos) == 0:
                break
            c = colors[n % len(colors)]
            k = t["learned"].get(str(rid))
            cut = len(pos) if k is None else min(int(k) + 1, len(pos))
            mp.plot(pos[:cut, n, 0], pos[:cut, n, 1], ":", color=c, lw=1)
            if k is not None:
                mp.plot(pos[cut - 1 :, n, 0], pos[cut - 1 :, n, 1], "-", color=c, lw=1.5,
                        label=f"robot {rid} (learned round {k})")  # fmt: skip
            mp.plot(*pos[-1, n], "o", color=c, mfc="none")
        mp.set_aspect("equal")
        mp.legend(fontsize=7, loc="upper right")
        mp.set_title("true paths: dotted before learning the task, solid after", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
