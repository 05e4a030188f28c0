"""One robot's side of the gathering task (issue 16): posting, the exchange, driving.

Pure Python/numpy, no ROS: :class:`GatherAgent` sits in every
:class:`~maslam_robot.core.RobotCore` and is inert until it knows a task (paper mode:
no task posted, nothing it does is visible: requests and replies carry no gathering
state, every command is the explorer's or the script's, the report has no ``gather``).

Posting (:meth:`GatherAgent.post`): a task ``(task_id, way-point in this robot's own
frame, robots_needed, radius)`` is checked by :func:`maslam_robot.gather.check_task`
against what the robot believes now: the arena walls in its own frame, its fused map's
obstacles grown by the robot radius plus ``safety_sigmas`` standard deviations of each
obstacle's position and of its own (the margins exploration keeps), and the team it was
told (parameter ``team``). A refusal changes nothing and returns the reason.

Exchange (:meth:`outgoing`, :meth:`incoming`): once it knows a task, every map request
and every map reply it sends carries a JSON text with its whole
:class:`~maslam_robot.gather.GatherState` (tasks in the frame of the robot they were
posted to, who learned and committed when, roles, goodness), its goodness and its
distance to each way-point it can place. The receiver merges it (a semilattice join:
order and repetition do not matter), learns every task in it at that round, and, when
it is the higher ranked of the pair (:func:`maslam_robot.gather.rank_key`), assigns the
pair's roles (strategy ``managed``). A task stays in its poster's frame on the wire;
each robot places it in its own frame through the estimated origin of that robot in
its fused map, ``p_b = p_f + O_f^b`` (:func:`maslam_robot.gather.place_task`), and
WAITs (explores) while it cannot.

Goodness: the trace of the 2 x 2 position covariance of the robot's fused pose (m^2,
lower ranks higher; :func:`maslam_robot.gather.goodness`).

Distance to a way-point (for the manager's choice of who GOes): the straight line from
the robot's fused position to the placed way-point (m); inf when it cannot place it.

Driving (:meth:`command`): per turn, for each known task in id order the strategy
decides (:func:`maslam_robot.gather.step_commitment`, which also records commitments).
A robot that GOes plans a path (:func:`maslam_robot.planner.plan_path`) over what it
believes free (fused map, robots in view as obstacles, the arena walls; margins of
``safety_sigmas`` stds of each obstacle and of its pose, heading over one step
included, as exploration) to the disc of ``GOAL_FRACTION * radius`` around the
way-point, takes the plan's first command, and clips a MOVE to the longest that
exploration's own test accepts (:func:`maslam_robot.safety.max_safe_distance`, with the
overshoot margin); a way-point within the margins itself (a robot parked on it, an
obstacle its map places less well than the poster's) is replaced by the free cell of the
goal disc nearest to the robot; a MOVE that clipping makes shorter than a tenth of a step, a plan
that fails, or a start the planner cannot join, falls back to exploration's command
(safe by construction). Inside the goal disc it stops (``NONE``) for good. A robot that
does not GO explores; once exploration has nothing left (it would only turn on the
spot) it *roams*: plans to a random free point of its map (seeded by its id) and
follows it, so that it keeps meeting robots and passing the task on.

Release (robot parameter ``gather_release``, default off: then nothing below happens and
the wire carries no arrivals): a robot that stops inside a task's goal disc records its
arrival in the shared state (:func:`maslam_robot.gather.arrive`), which travels like the
rest; once its state shows ``robots_needed`` arrivals the task is DONE for it
(:func:`maslam_robot.gather.believes_done`): a parked robot leaves, one on its way stops
coming, and both explore (or roam) again, passing the news on at their meetings.

Meeting for the frames (:class:`FrameMeeting`, robot parameter ``meet_for_frames``, no
compass, explorers only; off by default, and then nothing below happens). Without a
compass another robot's frame is learned from a mutual sighting, two common unique
landmarks, or a robot that has it (relay): all need a meeting, and robots that explore
apart may never have one (the turned courtyard: 2 seeds in 20 where a robot never tied
a map it held). The one place every explorer can find in its own frame is the centre
of its walls: it is told the walls (a rectangle, in its arena frame when turned,
:mod:`maslam_robot.arena_frame`), and the centre is the same under the rectangle's
symmetries. So while a robot lacks the frame of a team member, it drives there, the way
a robot GOes to a task (the same planner and margins, in the arena frame), to within
``MEET_FRACTION`` of its sensor range, and waits (``NONE``) until it has every frame or
``meet_patience`` rounds have passed since it arrived; then, and whenever the planner
finds no safe way, it explores. A robot that does not share (fusion ``none``) explores:
no meeting can tie a frame then. Robots that arrive are within two thirds of the sensor
range of each other, so each pair sights each other and a map exchange ties the
frames (a robot that cannot be sighted is tied by relay).
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Dict, Optional

import numpy as np

from . import entries, gather
from .exploration import choose_command
from .models import MOVE, NONE, TURN, wrap_angle
from .planner import REACHED, REFUSED, PlanOptions, free_grid, plan_path, segment_clearance
from .safety import position_sigma

if TYPE_CHECKING:
    from .core import RobotCore

__all__ = ["FrameMeeting", "GatherAgent", "state_to_wire", "state_from_wire", "GOAL_FRACTION"]

GOAL_FRACTION = 0.7  # a GOing robot aims for this fraction of the task's radius
PLAN_RESOLUTION = 0.5  # m, the planner's cells
TURN_TOLERANCE = 0.05  # rad: smaller heading errors are driven, not turned for
LOOK_AHEAD = 0.3  # m: path vertices nearer than this are passed, not aimed at
_EXPLORED = ("explored", "frontier unreachable", "nothing safe")
MEET_FRACTION = 1.0 / 3.0  # the meeting disc's radius, a fraction of the sensor range


def state_to_wire(state: gather.GatherState) -> dict:
    """A :class:`GatherState` as plain JSON types (lists, numbers, strings)."""
    return {
        "tasks": [
            [t.task_id, t.frame, t.waypoint[0], t.waypoint[1], t.robots_needed, t.radius]
            for t in state.tasks.values()
        ],
        "learned": [[t, r, v] for (t, r), v in state.learned.items()],
        "committed": [[t, r, v] for (t, r), v in state.committed.items()],
        "roles": [[t, r, *v] for (t, r), v in state.roles.items()],
        "goodness": [[r, *v] for r, v in state.goodness.items()],
        # only with release on (so a run without it sends what it always sent)
        **(
            {"arrived": [[t, r, v] for (t, r), v in state.arrived.items()]}
            if state.arrived
            else {}
        ),
    }


def _int(v, what: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ValueError(f"{what} must be an integer, got {v!r}")
    return int(v)


def _num(v, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{what} must be a finite number, got {v!r}")
    return float(v)


def state_from_wire(data) -> gather.GatherState:
    """The inverse of :func:`state_to_wire`; ValueError naming the bad field."""
    if not isinstance(data, dict):
        raise ValueError("gathering state must be a mapping")
    try:
        tasks = {}
        for row in data.get("tasks", []):
            tid, frame, x, y, needed, radius = row
            t = gather.GatherTask(
                _int(tid, "task id"),
                _int(frame, "task frame"),
                (_num(x, "way-point x"), _num(y, "way-point y")),
                _int(needed, "robots needed"),
                _num(radius, "radius"),
            )
            if t.task_id <= 0 or t.robots_needed < 1 or t.radius <= 0.0:
                raise ValueError(f"task {t.task_id}: id, robots needed and radius must be > 0")
            tasks[t.task_id] = t
        learned = {
            (_int(t, "task"), _int(r, "robot")): _int(v, "round")
            for t, r, v in data.get("learned", [])
        }
        committed = {
            (_int(t, "task"), _int(r, "robot")): _int(v, "round")
            for t, r, v in data.get("committed", [])
        }
        roles = {}
        for t, r, rnd, role, by in data.get("roles", []):
            if role not in (gather.GO, gather.RECRUIT, gather.EXPLORE):
                raise ValueError(f"unknown role {role!r}")
            roles[(_int(t, "task"), _int(r, "robot"))] = (_int(rnd, "round"), role, _int(by, "by"))
        good = {
            _int(r, "robot"): (_int(rnd, "round"), _num(v, "goodness"))
            for r, rnd, v in data.get("goodness", [])
        }
        arrived = {
            (_int(t, "task"), _int(r, "robot")): _int(v, "round")
            for t, r, v in data.get("arrived", [])
        }
    except (TypeError, ValueError) as exc:  # wrong shapes unpack into TypeError/ValueError
        raise ValueError(f"malformed gathering state: {exc}") from None
    for key in list(learned) + list(committed) + list(roles) + list(arrived):
        if key[0] not in tasks:
            raise ValueError(f"malformed gathering state: entry for unknown task {key[0]}")
    return gather.GatherState(tasks, learned, committed, roles, good, arrived)


class GatherAgent:
    """The gathering side of one robot (module docstring)."""

    def __init__(
        self, core: "RobotCore", strategy: str = "go_straight", team=(), release: bool = False
    ):
        if strategy not in gather.STRATEGIES:
            raise ValueError(
                f"gather_strategy must be one of {gather.STRATEGIES}, got {strategy!r}"
            )
        self.core = core
        self.strategy = strategy
        self.release = bool(release)
        self.team = tuple(sorted(set(int(r) for r in team if int(r) > 0) | {core.id}))
        self.state = gather.empty_state()
        self.knew_enough: Dict[int, int] = {}  # task -> first round our state showed enough
        self.actions: Dict[int, str] = {}  # task -> this turn's decision
        self.arrived: Dict[int, int] = {}  # task -> round we stopped inside its goal disc
        self.released: Dict[int, int] = {}  # task -> first round our state showed it done
        self.posted: Dict[int, int] = {}  # task -> round it was posted to us
        self.learned_from: Dict[int, int] = {}  # task -> the robot we first heard it from
        self.refused: list = []  # reasons of refused posts
        self.messages_sent = 0
        self.bytes_sent = 0
        self.messages_received = 0
        self.bytes_received = 0
        self._rng = np.random.default_rng([core.id, 0x6A7])
        self._roam_goal: Optional[np.ndarray] = None
        # (round, goal, vertex) the last _follow aimed at (see _kept_target)
        self._target: Optional[tuple] = None

    @property
    def active(self) -> bool:
        return bool(self.state.tasks)

    # ------------------------------------------------------------------ posting
    def post(self, task_id, waypoint_x, waypoint_y, robots_needed, radius, round_=None) -> str:
        """Accept a task posted to this robot (way-point in its own frame): "" when
        accepted, else the reason; a refusal changes nothing."""
        core = self.core
        try:
            task = gather.GatherTask(
                int(task_id),
                core.id,
                (float(waypoint_x), float(waypoint_y)),
                int(robots_needed),
                float(radius),
            )
        except (TypeError, ValueError) as exc:
            return self._refuse(f"malformed task: {exc}")
        if task.task_id in self.state.tasks:
            return self._refuse(f"task {task.task_id} is already known")
        if not core.config.compass:
            return self._refuse("gathering needs the compass (frames differ by a translation)")
        M = core.fused_map()
        obstacles, covs = core._obstacles(M)
        sigmas = [float(position_sigma(c)) for c in covs]
        reason = gather.validate_task(
            task,
            self.team,
            core.config.arena_in_own,
            obstacles,
            sigmas,
            core.config.robot_radius,
            float(position_sigma(M.P[:2, :2])),
            core.config.safety_sigmas,
        )
        if reason:
            return self._refuse(reason)
        rnd = core.round + 1 if round_ is None else int(round_)
        self.state = gather.learn(self.state, task, core.id, rnd)
        self.posted[task.task_id] = rnd
        return ""

    def _refuse(self, reason: str) -> str:
        if len(self.refused) < 100:
            self.refused.append(reason)
        return reason

    # ------------------------------------------------------------------ frames
    def origins_in_own(self) -> dict:
        """Every other robot's origin in our fused map (own frame): ``{robot: (2,)}``."""
        M = self.core.fused_map()
        out = {}
        for i, (e, k) in enumerate(zip(M.ids.tolist(), M.kinds.tolist())):
            if k == entries.ORIGIN and e != entries.origin_id(self.core.id):
                out[-int(e)] = M.x[entries.entry_slice(i)].copy()
        return out

    def waypoint_in_own(self, task_id: int) -> Optional[np.ndarray]:
        task = self.state.tasks[task_id]
        origins = {} if task.frame == self.core.id else self.origins_in_own()
        return gather.place_task(task, self.core.id, origins)

    def _goodness(self) -> float:
        return gather.goodness(self.core.fused_map().P[:2, :2])

    def _distances(self) -> dict:
        M = self.core.fused_map()
        out = {}
        for tid in sorted(self.state.tasks):
            w = self.waypoint_in_own(tid)
            out[tid] = math.inf if w is None else float(np.hypot(*(M.x[:2] - w)))
        return out

    # ------------------------------------------------------------------ exchange
    def outgoing(self) -> str:
        """The text a request or reply carries ("" while we know no task)."""
        if not self.active:
            return ""
        rnd = max(self.core.round, 0)
        g = self._goodness()
        self.state = gather.report_goodness(self.state, self.core.id, rnd, g)
        dist = {str(t): (d if math.isfinite(d) else None) for t, d in self._distances().items()}
        text = json.dumps(
            {
                "from": self.core.id,
                "round": rnd,
                "goodness": g,
                "distance": dist,
                "state": state_to_wire(self.state),
            },
            separators=(",", ":"),
        )
        self.messages_sent += 1
        self.bytes_sent += len(text.encode())
        return text

    def incoming(self, sender: int, text: str) -> None:
        """Merge a peer's text (module docstring); a malformed one is refused, counted."""
        if not text:
            return
        core = self.core
        try:
            msg = json.loads(text)
            if not isinstance(msg, dict):
                raise ValueError("not a mapping")
            if _int(msg.get("from"), "from") != int(sender):
                raise ValueError(f"says it is from robot {msg.get('from')!r}")
            their_round = _int(msg.get("round"), "round")
            their_goodness = _num(msg.get("goodness"), "goodness")
            dist_raw = msg.get("distance", {})
            if not isinstance(dist_raw, dict):
                raise ValueError("distance must be a mapping")
            their_dist = {
                int(k): (math.inf if v is None else _num(v, "distance"))
                for k, v in dist_raw.items()
            }
            theirs = state_from_wire(msg.get("state"))
        except (ValueError, TypeError) as exc:
            core.reject(f"gathering state from robot {sender!r}: {exc}")
            return
        self.messages_received += 1
        self.bytes_received += len(text.encode())
        # A peer answering between its turns is one round behind or level with us.
        rnd = max(core.round, 0)
        if their_round in (rnd, rnd + 1):
            rnd = their_round
        merged = gather.merge_states(self.state, theirs)
        for tid in merged.tasks:
            if tid not in self.state.tasks:
                self.learned_from[tid] = int(sender)
        for tid, task in sorted(merged.tasks.items()):
            merged = gather.learn(merged, task, core.id, rnd)
            merged = gather.learn(merged, task, int(sender), rnd)
        self.state = merged
        if self.strategy != "managed":
            return
        mine = self._goodness()
        if gather.rank_key(core.id, mine) >= gather.rank_key(int(sender), their_goodness):
            return  # the peer ranks higher: it assigns
        ours = self._distances()
        for tid in sorted(self.state.tasks):
            d = {core.id: ours.get(tid, math.inf), int(sender): their_dist.get(tid, math.inf)}
            self.state = gather.assign_roles(self.state, tid, core.id, int(sender), d, rnd)

    # ------------------------------------------------------------------ driving
    def command(self) -> Optional[tuple]:
        """This turn's command while a task is known, else None (the core decides)."""
        if not self.active:
            return None
        core = self.core
        rnd = core.round
        going: Optional[tuple] = None
        for tid in sorted(self.state.tasks):
            w = self.waypoint_in_own(tid)
            action, self.state = gather.step_commitment(
                self.strategy, core.id, self.state, tid, w is not None, rnd
            )
            self.actions[tid] = action
            if action == gather.DONE and tid not in self.released:
                self.released[tid] = rnd
            if gather.knows_enough(self.state, tid) and tid not in self.knew_enough:
                self.knew_enough[tid] = rnd
            if action == gather.GO and going is None and w is not None:
                going = (tid, w)
        if going is not None:
            return self._go(*going)
        if not core.config.explores:
            return None  # a scripted robot that does not GO keeps to its script
        return self._explore_or_roam()

    def _margins(self):
        """Fused pose, its covariance (heading over one step included, as exploration),
        the obstacles (robots in view too) and their covariances."""
        M, obstacles, covs, P_pose = self.core._safety_view(self.core.config.explore_step)
        return M.x[:3].copy(), P_pose, obstacles, covs

    def _go(self, tid: int, w: np.ndarray) -> tuple:
        core = self.core
        if tid in self.arrived:
            return NONE, 0.0
        task = self.state.tasks[tid]
        pose, P_pose, obstacles, covs = self._margins()
        goal_r = max(GOAL_FRACTION * task.radius, PLAN_RESOLUTION)
        if float(np.hypot(*(pose[:2] - w))) <= goal_r:
            self.arrived[tid] = core.round
            if self.release:  # stays this turn; DONE from the next once its state shows it
                self.state = gather.arrive(self.state, tid, core.id, core.round)
            return NONE, 0.0
        cmd = self._follow(pose, P_pose, obstacles, covs, w, goal_r)
        return cmd if cmd is not None else self._explore(pose, P_pose, obstacles, covs)[0]

    def _follow(self, pose, P_pose, obstacles, covs, goal, goal_r) -> Optional[tuple]:
        """The first command of a safe plan to the disc (goal, goal_r), or None."""
        cfg = self.core.config
        k = cfg.safety_sigmas
        sigmas = np.array([float(position_sigma(c)) for c in covs])
        pose_sigma = float(position_sigma(P_pose[:2, :2]))
        options = PlanOptions(
            resolution=PLAN_RESOLUTION,
            step=cfg.explore_step,
            k_sigma=k,
            turn_tolerance=TURN_TOLERANCE,
        )
        target = self._kept_target(
            pose, obstacles, k * sigmas, cfg.robot_radius + k * pose_sigma, goal
        )
        if target is None:
            target = self._plan_target(pose, obstacles, sigmas, pose_sigma, options, goal, goal_r)
            if target is None:
                return None
        self._target = (self.core.round, np.array(goal, dtype=float), target)
        d = target - pose[:2]
        turn = wrap_angle(math.atan2(d[1], d[0]) - float(pose[2]))
        if abs(turn) > TURN_TOLERANCE:
            return TURN, float(turn)
        longest = self.core.longest_safe_move(pose, obstacles, sigmas, pose_sigma)
        amount = min(float(np.hypot(*d)), cfg.explore_step, float(longest) * (1.0 - 1e-9))
        if amount < 0.1 * cfg.explore_step:
            return None
        return MOVE, amount

    def _kept_target(self, pose, obstacles, grown_sigmas, disc, goal) -> Optional[np.ndarray]:
        """The path vertex we aimed at last turn, if we still head for the same goal (within
        PLAN_RESOLUTION: it moves as the estimate of its frame does), have
        not reached it (LOOK_AHEAD) and the straight way there is still safe under this
        turn's margins. Keeping it is what stops a robot at a narrow gap from turning back
        and forth: a turn grows the heading's share of the pose sigma, a move with
        landmarks in view shrinks it, and a plan made afresh each turn flipped between
        the two sides of an obstacle with it (a 145-round hover in the gather bench)."""
        if self._target is None:
            return None
        round_, kept_goal, target = self._target
        # the goal moves a little as our estimate of its frame improves
        if round_ != self.core.round - 1 or np.hypot(*(kept_goal - goal)) > PLAN_RESOLUTION:
            return None
        if float(np.hypot(*(target - pose[:2]))) <= LOOK_AHEAD:
            return None
        gap = segment_clearance(
            pose[:2], target, obstacles, grown_sigmas, disc, self.core.config.arena_in_own
        )
        return target if gap > 0.0 else None

    def _plan_target(self, pose, obstacles, sigmas, pose_sigma, options, goal, goal_r):
        """The first vertex of a safe plan to the disc (goal, goal_r) more than LOOK_AHEAD
        away, or None."""
        cfg = self.core.config
        args = (cfg.arena_in_own, obstacles, sigmas, cfg.robot_radius, pose_sigma, options)
        plan = plan_path(pose, goal, goal_r, *args)
        if plan.status == REFUSED:
            # The way-point itself may lie within the margins (of a robot parked there, or
            # of an obstacle our map places less well than the poster's): the goal is the
            # disc, so aim for its free cell nearest to us, and any free cell of the disc
            # around that cell which stays inside the goal disc.
            grid = free_grid(
                cfg.arena_in_own, obstacles, sigmas, cfg.robot_radius, pose_sigma, options
            )
            X, Y = np.meshgrid(grid.xs, grid.ys)
            inside = grid.free & (np.hypot(X - goal[0], Y - goal[1]) <= goal_r)
            if not inside.any():
                return None
            d = np.where(inside, np.hypot(X - pose[0], Y - pose[1]), np.inf)
            r, c = np.unravel_index(int(np.argmin(d)), d.shape)
            target = grid.centre((int(r), int(c)))
            slack = goal_r - float(np.hypot(*(target - goal)))
            plan = plan_path(pose, target, max(slack, 1e-6), *args, grid=grid)
        if plan.status != REACHED or len(plan.waypoints) < 2:
            return None
        # Head for the first vertex of the path more than LOOK_AHEAD away (the start's
        # join to the grid may be a few cm), at most a step along that direction.
        gaps = np.hypot(*(plan.waypoints[1:] - pose[:2]).T)
        far = np.flatnonzero(gaps > LOOK_AHEAD)
        return np.array(plan.waypoints[1 + int(far[0]) if len(far) else len(plan.waypoints) - 1])

    def _explore(self, pose, P_pose, obstacles, covs) -> tuple:
        info: dict = {}
        cmd = choose_command(
            pose, P_pose, obstacles, covs, self.core.coverage.planning_view(),
            self.core.explore_options, info=info,
        )  # fmt: skip
        return cmd, info.get("reason", "")

    def _explore_or_roam(self) -> tuple:
        pose, P_pose, obstacles, covs = self._margins()
        cmd, reason = self._explore(pose, P_pose, obstacles, covs)
        if reason not in _EXPLORED:
            self._roam_goal = None
            return cmd
        for _ in range(3):  # a goal reached or unreachable: draw the next
            if self._roam_goal is None:
                self._roam_goal = self._free_point(obstacles, covs, P_pose)
                if self._roam_goal is None:
                    return cmd
            if float(np.hypot(*(pose[:2] - self._roam_goal))) > PLAN_RESOLUTION:
                step = self._follow(
                    pose, P_pose, obstacles, covs, self._roam_goal, PLAN_RESOLUTION
                )
                if step is not None:
                    return step
            self._roam_goal = None
        return cmd

    def _free_point(self, obstacles, covs, P_pose) -> Optional[np.ndarray]:
        cfg = self.core.config
        k = cfg.safety_sigmas
        sigmas = np.array([float(position_sigma(c)) for c in covs])
        grid = free_grid(
            cfg.arena_in_own, obstacles, sigmas, cfg.robot_radius,
            float(position_sigma(P_pose[:2, :2])),
            PlanOptions(resolution=PLAN_RESOLUTION, step=cfg.explore_step, k_sigma=k),
        )  # fmt: skip
        rows, cols = np.nonzero(grid.free)
        if len(rows) == 0:
            return None
        j = int(self._rng.integers(0, len(rows)))
        return np.array([grid.xs[cols[j]], grid.ys[rows[j]]])

    # ------------------------------------------------------------------ report
    def report(self) -> dict:
        return {
            "strategy": self.strategy,
            "state": state_to_wire(self.state),
            "knew_enough": {str(t): r for t, r in self.knew_enough.items()},
            "arrived": {str(t): r for t, r in self.arrived.items()},
            **(
                {"released": {str(t): r for t, r in self.released.items()}} if self.release else {}
            ),
            "posted": {str(t): r for t, r in self.posted.items()},
            "learned_from": {str(t): r for t, r in self.learned_from.items()},
            "refused": list(self.refused),
            "messages_sent": self.messages_sent,
            "bytes_sent": self.bytes_sent,
            "messages_received": self.messages_received,
            "bytes_received": self.bytes_received,
        }


class FrameMeeting:
    """Meeting at the centre of the walls for the frames (module docstring). ``arrived``:
    the round the robot reached the meeting disc (None before); ``done``: the round it
    stopped meeting (every frame known, or its patience gone; None before)."""

    def __init__(self, core: "RobotCore"):
        self.core = core
        self.arrived: Optional[int] = None
        self.done: Optional[int] = None

    def missing(self) -> set:
        """Team members whose frame the fused map does not hold."""
        core = self.core
        core.fused_map()  # brings the fusion's frames up to date
        frames = set(getattr(core.fusion, "frames", {}))
        return set(core.gather.team) - {core.id} - frames

    def centre(self) -> np.ndarray:
        """The centre of the walls in the arena frame (the own frame when not turned)."""
        arena = self.core.config.arena_in_own
        assert arena is not None  # explorers are told their walls
        xmin, ymin, xmax, ymax = arena
        return np.array([0.5 * (xmin + xmax), 0.5 * (ymin + ymax)])

    def command(self) -> Optional[tuple]:
        """This turn's command while meeting, else None (the robot explores)."""
        core = self.core
        if self.done is not None:
            return None
        patience_gone = (
            self.arrived is not None and core.round - self.arrived >= core.config.meet_patience
        )
        if patience_gone or not self.missing():
            self.done = core.round
            return None
        pose, P_pose, obstacles, covs = core.gather._margins()
        A = core.arena_frame
        if A.turned:  # the walls are a rectangle in A; a command is the same in any frame
            pose, P_pose, obstacles, covs = A.safety_view_in(pose, P_pose, obstacles, covs)
        goal, goal_r = self.centre(), MEET_FRACTION * core.config.sensor_range
        if self.arrived is not None or float(np.hypot(*(pose[:2] - goal))) <= goal_r:
            if self.arrived is None:
                self.arrived = core.round
            return NONE, 0.0
        return core.gather._follow(pose, P_pose, obstacles, covs, goal, goal_r)

    def report(self) -> dict:
        return {"arrived": self.arrived, "done": self.done}
