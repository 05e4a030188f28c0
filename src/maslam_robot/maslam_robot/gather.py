"""Cooperation on a common goal: the paper's way-point gathering task (2.3, issue 16).

Pure Python/numpy, no ROS: the task, its validation, moving it between frames, the
shared state that travels with a map exchange and its merge, managers' goodness and the
roles they hand out, and the three strategies as decision functions. Each robot core
uses it through :mod:`maslam_robot.gather_robot` (posting, the exchange, driving);
:mod:`maslam_testbed.gather_sim` exercises it in a stand-in simulation.

Task
----
``GatherTask(task_id, frame, waypoint, robots_needed, radius)``: get ``robots_needed``
robots within ``radius`` (m) of ``waypoint`` (m), given in robot ``frame``'s own frame
(origin at that robot's start, compass-aligned axes: paper 3.1). The definition never
changes as the task travels; every robot that can place ``frame`` (knows its origin)
computes the way-point in its own frame. With the compass, frames differ by a
translation only: for robots a and b, ``p_b = p_a - O_b^a = p_a + O_a^b`` where
``O_b^a`` is b's origin in a's frame (:func:`move_to_frame`). A robot that knows the task
but not ``frame``'s origin *waits* (:func:`place_task` returns None) until a meeting
or relay gives it the origin.

Shared state
------------
:class:`GatherState` is what a robot knows of the team's tasks; it travels with every
map exchange and is merged on receipt (:func:`merge_states`), a join of a semilattice,
so the order and repetition of exchanges do not matter (commutative, associative,
idempotent):

- ``tasks``: id -> definition; the same id posted twice with different contents keeps
  the smaller definition (a total order on the tuple), so every robot keeps the same one;
- ``learned``: (task, robot) -> first round that robot knew the task (min);
- ``committed``: (task, robot) -> round that robot committed to come (min); a
  commitment is never withdrawn (a released robot keeps its entry), so the count only grows;
- ``roles``: (task, robot) -> (round, role, assigner): the latest assignment wins, ties
  by the assigner's id then the role, so merging never depends on order;
- ``goodness``: robot -> (round, value): the latest report of each robot's goodness;
- ``arrived``: (task, robot) -> first round that robot stopped inside its goal disc by
  its own estimate (min). Recorded only by robots that release their commitments
  (robot parameter ``gather_release``); a state showing ``robots_needed`` arrived
  robots shows the task done (:func:`believes_done`), and a robot whose state shows it
  DONE is released: it explores again. Like the commitments, arrivals only grow, so
  "done" is monotone and survives any order of merges.

Managers
--------
Goodness of a robot (:func:`goodness`): the trace of its 2 x 2 position covariance in
its own frame, m^2, **lower is better**: the robot whose pose is best known also has
the best-placed map relative to itself and the best estimate of where the way-point
is, which is what a manager needs to hand out a task (paper 2.3: "having a more
accurate map"). Ties are broken by the lower robot id (:func:`rank_key`), so the rank
is a total order. When two robots meet, the higher-ranked one (the manager) assigns the
roles of the pair for every task both now know (:func:`assign_roles`).

Strategies (:func:`decide`, what a robot does this turn for one task)
--------------------------------------------------------------------
- ``recruit_first``: a robot that learns a task commits if the team it knows of is still
  short, but keeps roaming (RECRUIT: meeting robots, passing the task on) until its
  state shows ``robots_needed`` committed; then it GOes.
- ``go_straight``: a robot that learns a task while the team is short commits and GOes
  at once; one that learns it when enough have committed carries on (EXPLORE) and
  passes it on at its meetings.
- ``managed``: the manager at a meeting sends the pair's robot nearer the way-point (by
  the distances its caller gives: path lengths; straight lines in ``gather_sim``) to GO
  and keeps one RECRUITing while more are missing than the pair can supply; an
  unassigned robot that alone completes the team GOes, else RECRUITs.

In every strategy a robot whose state shows the task done (enough arrivals, recorded
only with release on) is DONE: released, it explores again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, Iterable, Mapping, Optional, Tuple

import numpy as np

from .geometry import obstacle_arrays, point_segments_distance
from .safety import checked_sigmas

__all__ = [
    "GatherTask",
    "TaskRefused",
    "check_task",
    "validate_task",
    "move_to_frame",
    "place_task",
    "GatherState",
    "empty_state",
    "learn",
    "commit",
    "report_goodness",
    "merge_states",
    "committed_count",
    "knows_enough",
    "goodness",
    "rank_key",
    "assign_roles",
    "decide",
    "step_commitment",
    "STRATEGIES",
    "GO",
    "RECRUIT",
    "EXPLORE",
    "WAIT",
    "DONE",
    "arrive",
    "believes_done",
]

GO = "go"
RECRUIT = "recruit"
EXPLORE = "explore"
WAIT = "wait"  # knows the task, cannot place its frame yet
DONE = "done"  # its state shows enough robots arrived: released, explores again
STRATEGIES = ("recruit_first", "go_straight", "managed")


class TaskRefused(ValueError):
    """A task that cannot be accepted; ``reason`` says why (the PostTask reply's text)."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


@dataclass(frozen=True, order=True)
class GatherTask:
    """Get ``robots_needed`` robots within ``radius`` m of ``waypoint`` (frame ``frame``)."""

    task_id: int
    frame: int  # robot id whose own frame the way-point is in
    waypoint: Tuple[float, float]  # m
    robots_needed: int
    radius: float  # m


def check_task(
    task: GatherTask,
    robot_ids: Iterable[int],
    bounds_in_frame,
    obstacles=(),
    obstacle_sigmas=None,
    robot_radius: float = 0.0,
    pose_sigma: float = 0.0,
    k_sigma: float = 1.0,
) -> GatherTask:
    """``task`` if it can be accepted by robot ``task.frame``, else :class:`TaskRefused`.

    ``bounds_in_frame``: the arena walls (xmin, ymin, xmax, ymax) in that robot's frame;
    ``obstacles``/``obstacle_sigmas``: its known map (capsules, position stds m); a
    way-point is refused inside an obstacle grown by ``robot_radius`` plus ``k_sigma``
    times the obstacle's and the robot's own position std (no robot could stand there).
    """
    ids = set(int(i) for i in robot_ids)
    if not isinstance(task.task_id, (int, np.integer)) or task.task_id <= 0:
        raise TaskRefused(f"task id must be a positive integer, got {task.task_id!r}")
    if task.frame not in ids:
        raise TaskRefused(f"unknown robot {task.frame}")
    w = np.asarray(task.waypoint, dtype=float)
    if w.shape != (2,) or not np.all(np.isfinite(w)):
        raise TaskRefused(f"way-point must be two finite numbers, got {task.waypoint!r}")
    if not math.isfinite(task.radius) or task.radius <= 0.0:
        raise TaskRefused(f"radius must be finite and > 0, got {task.radius!r}")
    if not isinstance(task.robots_needed, (int, np.integer)) or task.robots_needed < 1:
        raise TaskRefused(f"robots needed must be an integer >= 1, got {task.robots_needed!r}")
    if task.robots_needed > len(ids):
        raise TaskRefused(f"robots needed ({task.robots_needed}) exceeds the team ({len(ids)})")
    xmin, ymin, xmax, ymax = (float(v) for v in bounds_in_frame)
    if not (xmin < w[0] < xmax and ymin < w[1] < ymax):
        raise TaskRefused(f"way-point ({w[0]:.3f}, {w[1]:.3f}) is outside the arena")
    caps = obstacle_arrays(obstacles)
    if len(caps.radii):
        sig = checked_sigmas(obstacle_sigmas, len(caps.radii))
        d = point_segments_distance(w[None, :], caps.starts, caps.ends)  # (n,)
        margin = caps.radii + k_sigma * sig + float(robot_radius) + k_sigma * float(pose_sigma)
        inside = np.flatnonzero(d <= margin)
        if len(inside):
            raise TaskRefused(
                f"way-point is inside known obstacle {int(inside[0])} "
                f"(grown by the robot radius and {k_sigma:g} sigma)"
            )
    return task


def validate_task(task: GatherTask, *args, **kwargs) -> str:
    """The refusal reason of :func:`check_task`, or "" when the task is accepted."""
    try:
        check_task(task, *args, **kwargs)
    except TaskRefused as err:
        return err.reason
    return ""


def move_to_frame(point_in_a, origin_of_b_in_a) -> np.ndarray:
    """A point of robot a's frame in robot b's frame: ``p_b = p_a - O_b^a`` (compass)."""
    return np.asarray(point_in_a, dtype=float) - np.asarray(origin_of_b_in_a, dtype=float)


def place_task(
    task: GatherTask, receiver: int, origins_in_receiver: Mapping[int, object]
) -> Optional[np.ndarray]:
    """The task's way-point in ``receiver``'s frame, or None while its frame is unknown.

    ``origins_in_receiver``: robot id -> that robot's estimated origin in the receiver's
    frame (``O_f^b``). Then ``p_b = p_f + O_f^b`` (= ``p_f - O_b^f``).
    """
    if task.frame == receiver:
        return np.asarray(task.waypoint, dtype=float)
    origin = origins_in_receiver.get(task.frame)
    if origin is None:
        return None
    return move_to_frame(task.waypoint, -np.asarray(origin, dtype=float))


# --------------------------------------------------------------------------- shared state


@dataclass(frozen=True)
class GatherState:
    """What one robot knows of the team's tasks (module docstring). Treat as immutable."""

    tasks: Dict[int, GatherTask] = field(default_factory=dict)
    learned: Dict[Tuple[int, int], int] = field(default_factory=dict)
    committed: Dict[Tuple[int, int], int] = field(default_factory=dict)
    roles: Dict[Tuple[int, int], Tuple[int, str, int]] = field(default_factory=dict)
    goodness: Dict[int, Tuple[int, float]] = field(default_factory=dict)
    arrived: Dict[Tuple[int, int], int] = field(default_factory=dict)


def empty_state() -> GatherState:
    return GatherState()


def _min_merge(a: Mapping, b: Mapping) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = v if k not in out else min(out[k], v)
    return out


def _max_merge(a: Mapping, b: Mapping) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = v if k not in out else max(out[k], v)
    return out


def merge_states(a: GatherState, b: GatherState) -> GatherState:
    """Join of two states: commutative, associative, idempotent (module docstring)."""
    return GatherState(
        tasks=_min_merge(a.tasks, b.tasks),
        learned=_min_merge(a.learned, b.learned),
        committed=_min_merge(a.committed, b.committed),
        # (round, role, assigner): latest round wins; ties broken by the tuple order.
        roles=_max_merge(a.roles, b.roles),
        goodness=_max_merge(a.goodness, b.goodness),
        arrived=_min_merge(a.arrived, b.arrived),
    )


def learn(state: GatherState, task: GatherTask, robot: int, round_: int) -> GatherState:
    """``robot`` knows ``task`` from ``round_`` on (a post, or a meeting)."""
    return merge_states(
        state, GatherState(tasks={task.task_id: task}, learned={(task.task_id, robot): round_})
    )


def commit(state: GatherState, task_id: int, robot: int, round_: int) -> GatherState:
    return merge_states(state, GatherState(committed={(task_id, robot): round_}))


def report_goodness(state: GatherState, robot: int, round_: int, value: float) -> GatherState:
    return merge_states(state, GatherState(goodness={robot: (round_, float(value))}))


def arrive(state: GatherState, task_id: int, robot: int, round_: int) -> GatherState:
    """``robot`` stopped inside the task's goal disc (its own estimate) at ``round_``."""
    return merge_states(state, GatherState(arrived={(task_id, robot): round_}))


def believes_done(state: GatherState, task_id: int) -> bool:
    """Does this state show ``robots_needed`` robots arrived at the task's way-point?"""
    task = state.tasks.get(task_id)
    arrived = sum(1 for (t, _) in state.arrived if t == task_id)
    return task is not None and arrived >= task.robots_needed


def committed_count(state: GatherState, task_id: int) -> int:
    return sum(1 for (t, _) in state.committed if t == task_id)


def knows_enough(state: GatherState, task_id: int) -> bool:
    """Does this state show ``robots_needed`` robots committed to the task?"""
    task = state.tasks.get(task_id)
    return task is not None and committed_count(state, task_id) >= task.robots_needed


# --------------------------------------------------------------------------- managers


def goodness(pose_cov) -> float:
    """Trace of the 2 x 2 position covariance (m^2): lower is better (module docstring)."""
    P = np.asarray(pose_cov, dtype=float)
    value = float(P[0, 0] + P[1, 1])
    if not math.isfinite(value) or value < 0.0:
        raise ValueError(f"a position covariance has a finite trace >= 0, got {value}")
    return value


def rank_key(robot: int, value: float) -> Tuple[float, int]:
    """Sort key: the first robot in ascending order is the higher ranked (the manager)."""
    return (float(value), int(robot))


def assign_roles(
    state: GatherState,
    task_id: int,
    manager: int,
    other: int,
    distances: Mapping[int, float],
    round_: int,
) -> GatherState:
    """The manager's assignment of roles to the pair (``managed`` strategy).

    ``distances``: path length (m, the manager's estimate) from each of the two robots to
    the way-point (inf when it cannot place it). Missing = needed - committed. The
    uncommitted of the pair nearest first get GO while more are missing than the rest
    of the pair; while more are missing than the pair can supply, the farthest
    uncommitted one RECRUITs (someone must carry the task on). With none missing,
    the uncommitted are released (EXPLORE).
    """
    task = state.tasks[task_id]
    missing = task.robots_needed - committed_count(state, task_id)
    free = [r for r in (manager, other) if (task_id, r) not in state.committed]
    free.sort(key=lambda r: (distances.get(r, math.inf), r))
    roles: Dict[Tuple[int, int], Tuple[int, str, int]] = {}
    committed: Dict[Tuple[int, int], int] = {}
    if missing <= 0:
        for r in free:
            roles[(task_id, r)] = (round_, EXPLORE, manager)
    else:
        n_go = min(missing, len(free))
        if missing > len(free) and len(free) > 0:
            n_go = len(free) - 1  # keep the farthest one recruiting
        for k, r in enumerate(free):
            placed = math.isfinite(distances.get(r, math.inf))
            role = GO if k < n_go and placed else RECRUIT
            roles[(task_id, r)] = (round_, role, manager)
            if role == GO:
                committed[(task_id, r)] = round_
    return merge_states(state, GatherState(roles=roles, committed=committed))


# --------------------------------------------------------------------------- strategies


def decide(strategy: str, robot: int, state: GatherState, task_id: int, placed: bool) -> str:
    """What ``robot`` does this turn for task ``task_id`` (GO, RECRUIT, EXPLORE, WAIT,
    DONE).

    Pure: commitments that follow from the decision are made by :func:`step_commitment`.
    ``placed``: the robot can put the way-point in its own frame. DONE (every strategy)
    once the state shows the task done (:func:`believes_done`): the robot is released.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"unknown strategy {strategy!r}; one of {', '.join(STRATEGIES)}")
    task = state.tasks.get(task_id)
    if task is None or (task_id, robot) not in state.learned:
        return EXPLORE
    if believes_done(state, task_id):
        return DONE
    if not placed:
        return WAIT
    mine = (task_id, robot) in state.committed
    enough = knows_enough(state, task_id)
    if strategy == "go_straight":
        return GO if mine or not enough else EXPLORE
    if strategy == "recruit_first":
        if not mine and enough:
            return EXPLORE
        short_after = committed_count(state, task_id) + (0 if mine else 1) < task.robots_needed
        return RECRUIT if short_after else GO
    # managed
    if mine:
        return GO
    if enough:
        return EXPLORE
    role = state.roles.get((task_id, robot))
    if role is not None:
        return role[1]
    short_after = committed_count(state, task_id) + 1 < task.robots_needed
    return RECRUIT if short_after else GO


def step_commitment(
    strategy: str, robot: int, state: GatherState, task_id: int, placed: bool, round_: int
) -> Tuple[str, GatherState]:
    """:func:`decide`, then record the commitment the decision implies.

    ``go_straight`` and ``recruit_first`` commit a robot that is needed (GO, or RECRUIT
    while short); ``managed`` commits only robots that GO (assigned or completing).
    """
    action = decide(strategy, robot, state, task_id, placed)
    mine = (task_id, robot) in state.committed
    needs_commit = action == GO or (strategy == "recruit_first" and action == RECRUIT)
    if needs_commit and not mine:
        state = commit(state, task_id, robot, round_)
    return action, state
