"""Robot parameters: one table, used for the ROS node's declared parameters (with their
descriptors), the YAML files the runner writes, and the in-process runner's
:class:`RobotConfig`.

Units: m, rad (REP-103). ``arena`` is the walls (xmin, ymin, xmax, ymax) in the robot's
own frame (origin at its start), which the person who places the robot tells it.

Each parameter says what it means (the README's table has the same text), its range
where it has one (inclusive; ``inf`` for no upper bound), and when it may change
(:data:`READ_ONLY`, :data:`LIVE`, :data:`BEFORE_FIRST_TURN`), with the reason
(``rule``). A parameter is read-only when the core copied it into its parts at start
(the filter's motion model and gate, the explorer's geometry and margins, the drop
generator's seed), when it names the robot or its run, or when it is the script; the
live ones are read from :class:`RobotConfig` (or the node) every turn, so a change is
the next turn's value (:func:`config_with`).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, NamedTuple, Optional

from .core import RobotConfig
from .entries import MAX_ROBOT_ID
from .models import MOVE, TURN, MotionNoise

READ_ONLY = "read-only"
LIVE = "live"
BEFORE_FIRST_TURN = "before the first turn"
INT_MAX = 2**63 - 1  # int64: no upper bound


class ParameterSpec(NamedTuple):
    default: Any
    meaning: str
    low: Optional[float] = None  # inclusive range, where one exists
    high: Optional[float] = None
    change: str = READ_ONLY
    rule: str = ""  # why it cannot change, or when it can


_START = "read-only: the core copied it into the filter and the explorer at start"
_IDENTITY = "read-only: it names the robot, its frame and its run"
_SCRIPT = "read-only: the script, run in order from the first turn"
_NEXT_TURN = "live: the next turn uses the new value"

ROBOT_PARAMETERS = {
    "robot_id": ParameterSpec(
        1, "this robot's id (namespace /robot<id>)", 1, MAX_ROBOT_ID, READ_ONLY, _IDENTITY
    ),
    "heading": ParameterSpec(
        0.0,
        "rad, start heading, given by the testbed (compass)",
        -math.pi,
        math.pi,
        READ_ONLY,
        "read-only: the filter started from it (it fixes the frame's axes)",
    ),
    "motion_forward": ParameterSpec(
        0.05, "std of the move error as a fraction of the distance", 0.0, math.inf, rule=_START
    ),
    "motion_turn": ParameterSpec(
        0.02, "std of the turn error as a fraction of the angle", 0.0, math.inf, rule=_START
    ),
    "sensor_sigma": ParameterSpec(
        0.05,
        "m, std of the detection noise per (dx, dy) axis, or of the range (range_bearing)",
        0.0,
        math.inf,
        LIVE,
        _NEXT_TURN,
    ),
    "sensor_range": ParameterSpec(6.0, "m, sensor range", 0.0, math.inf, rule=_START),
    "sensor_model": ParameterSpec(
        "dxdy_world",
        "dxdy_world ((dx, dy) in world axes: needs the compass), dxdy_robot ((dx, dy) in "
        "the robot's axes) or range_bearing",
        rule=_START,
    ),
    "sensor_sigma_bearing": ParameterSpec(
        0.0, "rad, std of the bearing noise (range_bearing only)", 0.0, math.inf, rule=_START
    ),
    "compass": ParameterSpec(
        True,
        "the robot knows the world's axes (the paper's); false: its frame is its start pose",
        rule="read-only: it fixes the frame's axes and what may be shared",
    ),
    "first_estimates": ParameterSpec(
        False,
        "first-estimates Jacobians in the filter (nonlinear sensor models only)",
        rule=_START,
    ),
    "tentative_update": ParameterSpec(
        "full",
        "hidden ids: what a tentative landmark's detections update: full (the whole state, "
        "default) or own (the landmark alone, until the hit that confirms it)",
        rule=_START,
    ),
    "start_misses": ParameterSpec(
        0,
        "hidden ids: turns without a detection that a tentative landmark started in the "
        "robot's first turn lives through (0: it expires at its first miss, as every other)",
        0,
        INT_MAX,
        READ_ONLY,
        _START,
    ),
    "move_prediction": ParameterSpec(
        "moments",
        "a move's predicted mean: moments (exact for a Gaussian heading, default) or mode "
        "(the estimate's motion, for a robot without a compass)",
        rule=_START,
    ),
    "robot_radius": ParameterSpec(0.2, "m, the robot's radius", 0.0, math.inf, rule=_START),
    "command_kinds": ParameterSpec(
        ["none"], "scripted commands, move or turn each; ['none'] = explore", rule=_SCRIPT
    ),
    "command_amounts": ParameterSpec([0.0], "m or rad for each scripted command", rule=_SCRIPT),
    "repeat": ParameterSpec(
        False, "run the scripted commands (or the route) again and again", rule=_SCRIPT
    ),
    "route": ParameterSpec(
        [0.0],
        "m, way-points x1, y1, x2, y2, ... in the robot's own frame, driven closed-loop from "
        "the pose estimate (route.py); [0.0]: no route",
        rule=_SCRIPT,
    ),
    "route_step": ParameterSpec(
        5.0, "m, longest move along the route", 0.0, math.inf, rule=_SCRIPT
    ),
    "safe_scripts": ParameterSpec(
        False,
        "scripted and route moves go through exploration's safety check (cut short when "
        "unsafe, counted as moves_refused)",
        rule=_SCRIPT,
    ),
    "fusion": ParameterSpec(
        "exact",
        "exact (consistent, default), naive (the paper's), none (no sharing)",
        change=BEFORE_FIRST_TURN,
        rule=(
            "one of exact, naive, none; fixed once the robot has taken its first turn "
            "(what its filter holds depends on it: its own measurements alone, or others' "
            "maps fused in)"
        ),
    ),
    "sighting_interval": ParameterSpec(
        10, "rounds between two sightings of the same robot", 0, INT_MAX, LIVE, _NEXT_TURN
    ),
    "resend_interval": ParameterSpec(
        10,
        "rounds before a conditional request gets a refreshed map",
        0,
        INT_MAX,
        LIVE,
        _NEXT_TURN,
    ),
    "relay_interval": ParameterSpec(
        0,
        "sharing lean: rounds before a relayed map (another robot's, not the responder's "
        "own) is resent to an asker that holds it older; 0: resend_interval",
        0,
        INT_MAX,
        LIVE,
        _NEXT_TURN,
    ),
    "relay_hops": ParameterSpec(
        0,
        "sharing lean: the most robots a map or coverage passes through to reach a "
        "robot (1: first hand only, 2: also through one robot, ...); 0: no limit",
        0,
        INT_MAX,
        change=BEFORE_FIRST_TURN,
        rule=(
            "fixed once the robot has taken its first turn (what it holds and relays "
            "depends on the hops it counted from the start)"
        ),
    ),
    "relay_memory": ParameterSpec(
        0,
        "sharing lean with relay_hops: rounds after which a held map of another robot is "
        "forgotten (and no longer relayed) unless a newer one came; 0: never",
        0,
        INT_MAX,
        change=BEFORE_FIRST_TURN,
        rule="fixed once the robot has taken its first turn (as relay_hops)",
    ),
    "gate_probability": ParameterSpec(
        0.999, "chi-square gate of each detection (2 dof; 1: no gate)", 0.0, 1.0, rule=_START
    ),
    "exchange_timeout": ParameterSpec(
        2.0, "s, a silent peer is skipped for that turn", 0.0, math.inf, LIVE, _NEXT_TURN
    ),
    "arena": ParameterSpec(
        [-1e3, -1e3, 1e3, 1e3],
        "m, walls in the robot's own frame (xmin, ymin, xmax, ymax)",
        rule=_START,
    ),
    "arena_turn": ParameterSpec(
        0.0,
        "rad, the frame in which arena is given: the own frame turned by this (no compass, "
        "a start heading off the walls' axes; 0: the own frame)",
        -math.pi,
        math.pi,
        rule=_START,
    ),
    "explore_step": ParameterSpec(
        1.0, "m, length of an exploration move", 0.0, math.inf, rule=_START
    ),
    "drop_reply_probability": ParameterSpec(
        0.0,
        "fault injection: probability that a received map reply is discarded as lost",
        0.0,
        1.0,
        LIVE,
        _NEXT_TURN,
    ),
    "drop_seed": ParameterSpec(
        0,
        "seed of those drops (with robot_id): deterministic per robot, same in both run modes",
        0,
        INT_MAX,
        READ_ONLY,
        "read-only: the drops' generator was seeded at start",
    ),
    "turn_delay": ParameterSpec(
        0.0,
        "s, fault injection: answer every turn this much later (tests)",
        0.0,
        math.inf,
        LIVE,
        _NEXT_TURN,
    ),
    "outputs_interval": ParameterSpec(
        1,
        "rounds between two publications of fused_state, map_markers and coverage (the "
        "fused map's heavy outputs; the others every turn): on rounds that are multiples "
        "of it; a subscriber that matches in between gets the latest at once",
        1,
        INT_MAX,
        LIVE,
        _NEXT_TURN,
    ),
    "safety_sigmas": ParameterSpec(
        3.0,
        "collision margins in standard deviations (pose incl. heading over one step, "
        "overshoot, obstacles); the paper's tentativeMove uses 1",
        0.0,
        math.inf,
        rule=_START,
    ),
    "concurrent_exchange": ParameterSpec(
        False,
        "ask every neighbour at once, each request made from what the robot held before "
        "the exchange, replies taken in in the neighbours' order (false: one after "
        "another, the paper's); multi-host runs set it, and the world key "
        "concurrent_exchange",
        rule=_START,
    ),
    "sharing": ParameterSpec(
        "full",
        "full (the paper's exchange, default) or lean (issue 14, for many robots: a map is "
        "sent only when the asker lacks it or holds it resend_interval rounds older, and "
        "the coverage of a turn's replies is merged once, after the last; that of robots "
        "out of radio range every resend_interval rounds)",
        rule=_START,
    ),
    "peers": ParameterSpec(
        "",
        "ids of the run's other robots, comma-separated: their get_map is asked at the "
        "start-up handshake until each has answered ('': none; the launcher gives a run on one "
        "host the robots in radio range of the start, a multi-host run all the others)",
        rule=_IDENTITY,
    ),
    "executor": ParameterSpec(
        "default",
        "default (rclpy's MultiThreadedExecutor) or events (rclpy's EventsExecutor, where "
        "rclpy has it: one thread, fewer milliseconds per message; the same run)",
        rule="read-only: the node spins in it from the start",
    ),
    "handshake_timeout": ParameterSpec(
        2.0,
        "s, one attempt of the start-up handshake with the peers",
        0.0,
        math.inf,
        READ_ONLY,
        "read-only: read once, when the run starts",
    ),
    "exit_after_report": ParameterSpec(
        0.0,
        "s after answering the testbed's end-of-run report to exit (0: run until stopped, "
        "as single-host runs; multi-host robots: the report timeout, while a lost reply "
        "may still be repaired)",
        0.0,
        math.inf,
        READ_ONLY,
        "read-only: read once, when the run starts",
    ),
    "landmark_ids": ParameterSpec(
        "known",
        "known (the oracle's ids, the paper's) or hidden (detections carry none: the robot "
        "associates them itself, JCBB)",
        rule=_START,
    ),
    "size_sigma": ParameterSpec(
        0.05,
        "m, std of a measured landmark radius or half length (hidden ids)",
        0.0,
        math.inf,
        rule=_START,
    ),
    "clutter_rate": ParameterSpec(
        0.0,
        "false detections per turn the sensor reports (hidden ids; 0: none, no clutter "
        "test in the association)",
        0.0,
        1e6,
        rule=_START,
    ),
    "detection_probability": ParameterSpec(
        1.0,
        "probability that the sensor reports a visible landmark (hidden ids: the "
        "association's clutter test)",
        1e-9,
        1.0,
        rule=_START,
    ),
    "tie_anchors": ParameterSpec(
        0,
        "pairwise-consistent anchors a fusion needs to tie two frames (fusion_check); 0: "
        "1 with known landmark ids (the paper's three ways), 2 with hidden ones",
        0,
        INT_MAX,
        rule=_START,
    ),
    "bias_test": ParameterSpec(
        False,
        "test every fusion for a constant bias of the other robot's sensor (fusion_check: "
        "its measurements shifted against its positions, 2 dof at 99.9 %) and tie its map "
        "only where such a bias would show",
        rule=_START,
    ),
    "gather_strategy": ParameterSpec(
        "go_straight",
        "gathering tasks (gather_robot.py): recruit_first, go_straight or managed; unused "
        "until a task is posted",
        rule=_START,
    ),
    "gather_release": ParameterSpec(
        False,
        "gathering tasks: a robot that arrives says so, and robots whose state shows the task "
        "done (enough arrived) explore again; off: they stay at the way-point",
        rule=_START,
    ),
    "meet_for_frames": ParameterSpec(
        False,
        "no compass, explorers: while the robot lacks a team member's frame it drives to "
        "the centre of its walls and waits there (meet_patience rounds at most) to sight "
        "the others (gather_robot.FrameMeeting); off: it explores from the start",
        rule=_START,
    ),
    "meet_patience": ParameterSpec(
        40,
        "rounds a robot with meet_for_frames waits at the centre for the frames it lacks "
        "before it explores anyway",
        0,
        INT_MAX,
        rule=_START,
    ),
    "team": ParameterSpec(
        [0],
        "robot ids of the team, for checking posted tasks; [0]: not told (only this robot)",
        rule=_IDENTITY,
    ),
    # The run (maslam_robot.auth): only the adapter reads these, never RobotConfig. The key
    # is in a file, not a parameter: a declared parameter's value is published on
    # /parameter_events and served to any process of the domain.
    "run_id": ParameterSpec(
        "", "the run this robot belongs to: messages of other runs are refused", rule=_IDENTITY
    ),
    "key_file": ParameterSpec(
        "",
        "file holding the run's HMAC key (mode 0600); empty: nothing signed or checked but "
        "the run id",
        rule="read-only: the key was read at start",
    ),
}

# Live parameters that are fields of RobotConfig (the others live in the node: the
# exchange timeout, the turn delay).
CONFIG_FIELDS = (
    "sensor_sigma",
    "fusion",
    "sighting_interval",
    "resend_interval",
    "relay_interval",
    "relay_hops",
    "relay_memory",
    "drop_reply_probability",
)


def check_range(name: str, value) -> None:
    """ValueError unless a numeric parameter's ``value`` is inside its table range (the
    range the ROS node's descriptor declares): an in-process run, a YAML file and a live
    change are refused where the node would refuse them."""
    spec = ROBOT_PARAMETERS[name]
    if spec.low is None or spec.high is None or isinstance(spec.default, bool):
        return
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {value!r}")
    if not spec.low <= float(value) <= spec.high:
        high = "inf" if spec.high >= INT_MAX else f"{spec.high:g}"  # int64 max: no bound
        raise ValueError(
            f"{name} must be in [{spec.low:g}, {high}] ({spec.meaning}), got {value!r}"
        )


def config_with(config: RobotConfig, changes: dict, turn_taken: bool) -> RobotConfig:
    """``config`` with the parameter ``changes`` ``{name: value}`` applied, checked as
    RobotConfig checks a new one; ValueError (the reason) when a change is not allowed:
    a read-only parameter, ``fusion`` after the first turn, or a bad value."""
    fields = {}
    for name, value in changes.items():
        spec = ROBOT_PARAMETERS.get(name)
        if spec is None:
            raise ValueError(f"no parameter {name!r}")
        if spec.change == READ_ONLY:
            raise ValueError(f"{name} is {spec.rule}")
        if spec.change == BEFORE_FIRST_TURN and turn_taken:
            raise ValueError(f"{name} cannot change now: {spec.rule}")
        check_range(name, value)
        if name in CONFIG_FIELDS:
            fields[name] = value
    return dataclasses.replace(config, **fields) if fields else config


_KIND_BY_NAME = {"move": MOVE, "turn": TURN}


def commands_to_params(commands):
    if commands is None:
        return ["none"], [0.0]
    kinds = ["move" if k == MOVE else "turn" for k, _ in commands]
    return kinds or ["none"], [float(a) for _, a in commands] or [0.0]


def commands_from_params(kinds, amounts):
    kinds = list(kinds)
    if kinds == ["none"]:
        return None
    if len(kinds) != len(amounts):
        raise ValueError(f"command_kinds has {len(kinds)} items, command_amounts {len(amounts)}")
    out = []
    for k, a in zip(kinds, amounts):
        if k not in _KIND_BY_NAME:
            raise ValueError(f"command kind must be 'move' or 'turn', got {k!r}")
        out.append((_KIND_BY_NAME[k], float(a)))
    return tuple(out)


def route_to_params(route) -> list:
    if route is None:
        return [0.0]
    return [float(c) for point in route for c in point]


def route_from_params(flat) -> Optional[tuple]:
    flat = [float(v) for v in flat]
    if len(flat) == 1:
        return None
    if len(flat) % 2 or not all(math.isfinite(v) for v in flat):
        raise ValueError(f"route must be finite pairs x, y (or [0.0]), got {flat}")
    return tuple((flat[i], flat[i + 1]) for i in range(0, len(flat), 2))


def config_from_params(p: dict) -> RobotConfig:
    """RobotConfig from a parameter dict (missing names take the table's defaults)."""
    v = {name: p.get(name, spec.default) for name, spec in ROBOT_PARAMETERS.items()}
    for name, value in v.items():
        check_range(name, value)
    return RobotConfig(
        robot_id=int(v["robot_id"]),
        heading=float(v["heading"]),
        motion=MotionNoise(float(v["motion_forward"]), float(v["motion_turn"])),
        sensor_sigma=float(v["sensor_sigma"]),
        sensor_range=float(v["sensor_range"]),
        robot_radius=float(v["robot_radius"]),
        commands=commands_from_params(v["command_kinds"], v["command_amounts"]),
        repeat=bool(v["repeat"]),
        route=route_from_params(v["route"]),
        route_step=float(v["route_step"]),
        safe_scripts=bool(v["safe_scripts"]),
        fusion=str(v["fusion"]),
        sighting_interval=int(v["sighting_interval"]),
        resend_interval=int(v["resend_interval"]),
        relay_interval=int(v["relay_interval"]),
        relay_hops=int(v["relay_hops"]),
        relay_memory=int(v["relay_memory"]),
        gate_probability=float(v["gate_probability"]),
        arena_in_own=tuple(float(a) for a in v["arena"]),
        arena_turn=float(v["arena_turn"]),
        explore_step=float(v["explore_step"]),
        drop_reply_probability=float(v["drop_reply_probability"]),
        drop_seed=int(v["drop_seed"]),
        safety_sigmas=float(v["safety_sigmas"]),
        concurrent_exchange=bool(v["concurrent_exchange"]),
        sharing=str(v["sharing"]),
        landmark_ids=str(v["landmark_ids"]),
        size_sigma=float(v["size_sigma"]),
        clutter_rate=float(v["clutter_rate"]),
        detection_probability=float(v["detection_probability"]),
        tie_anchors=int(v["tie_anchors"]),
        bias_test=bool(v["bias_test"]),
        compass=bool(v["compass"]),
        sensor_model=str(v["sensor_model"]),
        sensor_sigma_bearing=float(v["sensor_sigma_bearing"]),
        first_estimates=bool(v["first_estimates"]),
        move_prediction=str(v["move_prediction"]),
        tentative_update=str(v["tentative_update"]),
        start_misses=int(v["start_misses"]),
        gather_strategy=str(v["gather_strategy"]),
        gather_release=bool(v["gather_release"]),
        team=tuple(int(r) for r in v["team"] if int(r) > 0),
        meet_for_frames=bool(v["meet_for_frames"]),
        meet_patience=int(v["meet_patience"]),
    )
