"""The testbed's turn loop and the in-process runner, shared by both run modes.

:class:`TurnLoop` runs the paper's turns (3.3.1): robots act one at a time in id order;
for each, the testbed computes its detections and radio neighbours from the truth,
hands them over through ``turn_fn`` (a direct call in-process, a ROS service call over
DDS) and applies the motion command it gets back with noise. The loop's random draws
come from per-robot streams, so the two modes give the same run for a seed.
"""

from __future__ import annotations

import numpy as np
import math
from dataclasses import dataclass, field
from typing import Callable, Optional, Protocol, Sequence, cast

from maslam_robot import entries
from maslam_robot.association import TENTATIVE_FULL
from maslam_robot.core import RobotCore
from maslam_robot.exchange import wire_copy
from maslam_robot.models import MOVE_MOMENTS, NONE, Detection
from maslam_robot.arena_frame import ArenaFrame, quarter_remainder
from maslam_robot.params import commands_to_params, config_from_params, route_to_params

from .association_metrics import association_metrics, between_robot_metrics, record_truth
from .gather_track import GatherTracker
from .true_coverage import TrueCoverage
from .metrics import evaluate
from .sim import Simulator
from .world import World


class TurnFunction(Protocol):
    """How the loop hands a robot its turn: a direct call in-process, a TakeTurn service
    call over DDS. Returns the motion command ``(kind, amount)``, or None when the robot
    did not answer (a missed turn).

    An :class:`OverlappingTurnFunction` (``play_round(..., overlap=True)``) also gets
    ``meanwhile``."""

    def __call__(
        self,
        rid: int,
        round_: int,
        detections: Sequence[Detection],
        neighbours: Sequence[int],
        bumped: bool,
    ) -> Optional[tuple[int, float]]: ...


class OverlappingTurnFunction(Protocol):
    """A :class:`TurnFunction` that also gets ``meanwhile``, a callable without arguments
    to call once the turn is handed over and before waiting for the answer: the loop's
    metric work for that turn, which nothing the robot does depends on, done while the
    robot's own process computes (the DDS testbed)."""

    def __call__(
        self,
        rid: int,
        round_: int,
        detections: Sequence[Detection],
        neighbours: Sequence[int],
        bumped: bool,
        meanwhile: Callable[[], None],
    ) -> Optional[tuple[int, float]]: ...


def _sharing_parameters(world) -> dict:
    """The exchange's world keys a robot gets: only those a world sets (the paper's
    worlds keep the defaults)."""
    p: dict = {}
    if world.sharing != "full":
        p["sharing"] = world.sharing
    if world.relay_hops:
        p["relay_hops"] = int(world.relay_hops)
    if world.relay_memory:
        p["relay_memory"] = int(world.relay_memory)
    if world.concurrent_exchange:
        p["concurrent_exchange"] = True
    return p


def robot_parameters(world, spec, overrides: dict | None = None) -> dict:
    """Parameters of robot ``spec`` in ``world`` (the YAML the node gets, as a dict)."""
    kinds, amounts = commands_to_params(spec.commands)
    xmin, ymin, xmax, ymax = world.bounds
    sx, sy = float(spec.start[0]), float(spec.start[1])
    arena_turn = 0.0
    if not world.compass:
        # The walls in the start frame: a rectangle when the start heading is a multiple
        # of pi/2; else a rectangle in the start frame turned by arena_turn, which an
        # explorer is told (arena_frame.py), and left unknown to a scripted robot.
        corners = world.to_own_frame(spec.id, [[xmin, ymin], [xmax, ymax]])
        (xmin, ymin), (xmax, ymax) = corners.min(axis=0), corners.max(axis=0)
        if abs(math.sin(2.0 * spec.heading)) > 1e-9:
            xmin, ymin, xmax, ymax = -1e3, -1e3, 1e3, 1e3
            if spec.explores:
                arena_turn, (xmin, ymin, xmax, ymax) = turned_arena(world, spec)
        sx = sy = 0.0
    p = {
        "robot_id": int(spec.id),
        "heading": float(spec.heading) if world.compass else 0.0,
        "motion_forward": float(world.motion.forward),
        "motion_turn": float(world.motion.turn),
        "sensor_sigma": float(spec.sensor.sigma),
        "sensor_range": float(spec.sensor.range),
        "robot_radius": float(world.robot_radius),
        "command_kinds": kinds,
        "command_amounts": amounts,
        "repeat": bool(spec.repeat),
        "arena": [float(v) for v in (xmin - sx, ymin - sy, xmax - sx, ymax - sy)],
        "team": [int(s.id) for s in world.robots],
    }
    if arena_turn != 0.0:
        p["arena_turn"] = arena_turn
    if spec.route is not None:  # way-points into the robot's own frame
        if world.compass:
            route = np.asarray(spec.route, dtype=float) - np.asarray(spec.start, dtype=float)
        else:
            route = world.to_own_frame(spec.id, spec.route)
        p["route"] = route_to_params(route.tolist())
        p["route_step"] = float(spec.route_step)
    if world.safe_scripts:
        p["safe_scripts"] = True
    p.update(_sharing_parameters(world))
    if world.meet_for_frames:
        p["meet_for_frames"] = True
    if world.landmark_ids != "known":  # the paper's worlds keep the defaults
        p["landmark_ids"] = world.landmark_ids
        p["size_sigma"] = float(world.size_sigma)
        # the sensor's calibration, as a real robot's configuration would state it
        if spec.faults.clutter > 0.0:
            p["clutter_rate"] = float(spec.faults.clutter)
            p["detection_probability"] = float(spec.faults.detection_probability)
    if world.tie_anchors:  # only worlds that set it (else the robot's default)
        p["tie_anchors"] = int(world.tie_anchors)
    if world.bias_test:
        p["bias_test"] = True
    if world.first_estimates:
        p["first_estimates"] = True
    if world.move_prediction != MOVE_MOMENTS:
        p["move_prediction"] = world.move_prediction
    if world.tentative_update != TENTATIVE_FULL:
        p["tentative_update"] = world.tentative_update
    if world.start_misses:
        p["start_misses"] = int(world.start_misses)
    if not world.compass or spec.sensor.model != "dxdy_world":
        p["compass"] = bool(world.compass)
        p["sensor_model"] = spec.sensor.model
        p["sensor_sigma_bearing"] = float(spec.sensor.sigma_bearing)
    p.update(overrides or {})
    return p


def turned_arena(world, spec) -> tuple:
    """``(beta, (xmin, ymin, xmax, ymax))``: robot ``spec``'s walls (no compass) as a
    rectangle in its start frame turned by ``beta`` (:mod:`maslam_robot.arena_frame`),
    ``beta`` the world's x axis seen from the robot less the nearest quarter turn."""
    xmin, ymin, xmax, ymax = world.bounds
    beta = quarter_remainder(-float(spec.heading))
    corners_own = world.to_own_frame(
        spec.id, [[xmin, ymin], [xmax, ymin], [xmax, ymax], [xmin, ymax]]
    )
    corners = ArenaFrame(beta).points_in(corners_own)
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    return beta, (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


@dataclass
class TurnLoop:
    world: World
    seed: int
    sim: Optional[Simulator] = None  # None: a new Simulator(world, seed)
    sighting_truth: dict = field(default_factory=dict)
    lost: set = field(default_factory=set)
    turn_failures: dict = field(default_factory=dict)
    track_coverage: bool = True
    coverage_stop: float = 1.0  # stop once the true free area is covered to this fraction
    coverage: Optional[TrueCoverage] = None
    rounds_played: int = 0
    bumped: dict = field(default_factory=dict)  # robot -> its last move was stopped by contact
    # hidden ids / faults: robot -> {(round, dx, dy): true source} (association_metrics)
    detection_truth: dict = field(default_factory=dict)
    gather: Optional[GatherTracker] = None  # gathering tasks: posting, truth, record

    def __post_init__(self):
        if self.sim is None:
            self.sim = Simulator(self.world, self.seed)
        if self.gather is None:
            self.gather = GatherTracker(self.world)
        if self.track_coverage and self.coverage is None:
            self.coverage = TrueCoverage(self.world, [s.id for s in self.world.robots])

    def done(self) -> bool:
        """True once exploring robots (any without scripted commands) have, all robots
        together, seen ``coverage_stop`` of the free area. Scripted runs go to the end. A
        world with gathering tasks stops once they are done instead
        (:meth:`GatherTracker.finished`)."""
        if self.gather is not None and self.gather.has_tasks:
            return self.gather.finished()
        explorers = any(spec.explores for spec in self.world.robots)
        return (
            explorers
            and self.coverage is not None
            and self.coverage_stop < 1.0
            and self.coverage.world_fraction() >= self.coverage_stop
        )

    def play_round(
        self,
        round_: int,
        turn_fn: TurnFunction | OverlappingTurnFunction,
        overlap: bool = False,
    ) -> None:
        """One round: each robot's turn in id order. With ``overlap`` (the DDS testbed)
        the true coverage of a turn's view is computed while the robot takes that turn
        (:class:`TurnFunction`'s ``meanwhile``) instead of before handing it over; it is
        read only at the round's end, and the truth does not move before the answer, so
        the run is the same. Then the next robot's detections are drawn too
        (:meth:`Simulator.prepare_detections`), and taken at its turn as they are, or
        drawn again from the same state when the robot before it moved within its
        sensor range (:meth:`Simulator.take_prepared`): the same detections."""
        assert self.sim is not None  # set by __post_init__
        if self.gather is not None:
            self.gather.start_round(round_)
        robots = self.world.robots
        ahead: list = []  # overlap: the next robot's detections, prepared meanwhile
        for i, spec in enumerate(robots):
            rid = spec.id
            detections = self.sim.take_prepared(ahead[0]) if ahead else self.sim.detections(rid)
            ahead = []
            after = robots[i + 1].id if overlap and i + 1 < len(robots) else None
            if rid in self.sim.detection_sources:  # for the metrics only, never sent
                truth = self.detection_truth.setdefault(rid, {})
                record_truth(truth, round_, detections, self.sim.detection_sources[rid])
            neighbours = self.sim.neighbours(rid)
            view_done: list = []

            def add_true_view(rid=rid, done=view_done, sim=self.sim, after=after, ahead=ahead):
                if done:  # what it truly saw, once; and the next robot's detections ahead
                    return
                done.append(True)
                if self.coverage is not None:
                    self.coverage.add_view(rid, sim.true_visibility(rid))
                if after is not None:
                    ahead.append(sim.prepare_detections(after))

            if not overlap:
                add_true_view()
            for d in detections:
                if int(d.kind) == entries.DETECTED_ROBOT:
                    self.sighting_truth[entries.sighting_id(int(d.id), round_, rid)] = (
                        self.sim.pose(int(d.id))[:2].copy()
                    )
            bumped = self.bumped.get(rid, False)
            if overlap:
                overlapping = cast(OverlappingTurnFunction, turn_fn)
                command = overlapping(rid, round_, detections, neighbours, bumped, add_true_view)
                add_true_view()  # if the turn function did not (nothing was sent)
            else:
                command = cast(TurnFunction, turn_fn)(rid, round_, detections, neighbours, bumped)
            self.bumped[rid] = False
            if command is None:  # robot did not answer its turn
                self.turn_failures[rid] = self.turn_failures.get(rid, 0) + 1
                self.lost.add(rid)
                continue
            self.lost.discard(rid)
            kind, amount = command
            if kind != NONE:
                # the bump sensor: told in the robot's next turn (never how far it got)
                self.bumped[rid] = self.sim.apply(rid, kind, amount).collided
        self.rounds_played = round_ + 1
        if self.gather is not None:
            self.gather.end_round(round_, self.sim)
        if self.coverage is not None:
            self.coverage.end_round(round_)


class InProcessPeers:
    """Peers called directly; messages are copied as they would be on the wire
    (:func:`maslam_robot.exchange.wire_copy`: nothing shared with the sender)."""

    def __init__(self, cores: dict):
        self.cores = cores

    def request(self, target: int, request):
        core = self.cores.get(target)
        if core is None:
            return None
        return wire_copy(core.handle_request(wire_copy(request)))


def make_cores(world, overrides=None) -> dict:
    return {
        spec.id: RobotCore(config_from_params(robot_parameters(world, spec, overrides)))
        for spec in world.robots
    }


def run_in_process(
    world,
    seed: int,
    rounds: int,
    overrides=None,
    progress=None,
    on_round=None,
    track_coverage=True,
    coverage_stop=1.0,
):
    """Run ``rounds`` rounds without ROS (fewer if coverage reaches ``coverage_stop``).
    Returns ``(loop, cores)``."""
    cores = make_cores(world, overrides)
    peers = InProcessPeers(cores)
    loop = TurnLoop(world, seed, track_coverage=track_coverage, coverage_stop=coverage_stop)
    assert loop.gather is not None
    loop.gather.post_fn = lambda rid, *task: cores[rid].gather.post(*task)
    loop.gather.known_fn = lambda tid: any(tid in c.gather.knew_enough for c in cores.values())

    def turn_fn(rid, round_, detections, neighbours, bumped):
        return cores[rid].take_turn(round_, detections, neighbours, peers, previous_bumped=bumped)

    for r in range(rounds):
        loop.play_round(r, turn_fn)
        if on_round is not None:
            on_round(r, loop, cores)
        if progress is not None:
            progress(r + 1, rounds)
        if loop.done():
            break
    for rid, core in cores.items():  # the last move's bump, as the DDS report tells it
        core.end_of_run(previous_bumped=loop.bumped.get(rid, False))
    return loop, cores


def core_result(core: RobotCore) -> dict:
    """What the summary needs from a robot (the DDS mode gets it from get_report)."""
    report = core.report()
    report["path_in_own"] = [list(map(float, p)) for p in core.path_in_own]
    return {"own": core.own_map(), "fused": core.fused_map(), "stats": report}


def bandwidth(robots: list, rounds: int) -> dict:
    """Map-exchange traffic of a run: payload bytes of the map replies (maps and coverage,
    :meth:`MapReply.payload_bytes`) the robots received, per round, and per round and
    robot (robots that reported)."""
    received = [r["exchanges"]["bytes_received"] for r in robots if r.get("exchanges")]
    total = int(sum(received))
    per_round = total / max(rounds, 1)
    return {
        "bytes_received": total,
        "bytes_per_round": per_round,
        "bytes_per_round_per_robot": per_round / max(len(received), 1),
    }


def hidden_id_metrics(world, loop: TurnLoop, results: dict) -> tuple[dict, Optional[dict]]:
    """Hidden ids: ``({robot: association metrics}, labels)``, ``labels`` the true landmark
    of every landmark any robot started (:mod:`association_metrics`); ``({}, None)`` with
    the oracle's ids."""
    if world.landmark_ids != "hidden":
        return {}, None
    metrics, labels = {}, {}
    for rid, res in results.items():
        report = (res.get("stats") or {}).get("association")
        if report is None:
            continue
        metrics[rid], mine = association_metrics(loop.detection_truth.get(rid, {}), report)
        labels.update(mine)
    for rid, res in results.items():  # between robots: every robot's labels needed
        between = ((res.get("stats") or {}).get("association") or {}).get("between")
        if between is not None and rid in metrics:
            F = res["fused"]
            metrics[rid]["between"] = between_robot_metrics(between, labels, F.ids, F.kinds)
    return metrics, labels


def reported_origin_poses(stats: dict) -> dict:
    """``{robot: (T, P_T)}`` of the frames a robot's report gives (no compass)."""
    return {
        int(o["of"]): (o["pose"], o["pose_cov"]) for o in stats.get("origins", []) if "pose" in o
    }


def build_summary(world, seed, rounds, mode, wall_s, loop: TurnLoop, results: dict) -> dict:
    """summary.json content from the truth and each robot's final result."""
    assert loop.sim is not None  # set by TurnLoop.__post_init__
    robots = []
    association, labels = hidden_id_metrics(world, loop, results)
    for spec in world.robots:
        rid = spec.id
        res = results.get(rid)
        entry = {
            "id": rid,
            "collisions": int(loop.sim.collisions.get(rid, 0)),
            "lost": res is None or rid in loop.lost,
            "turn_failures": int(loop.turn_failures.get(rid, 0)),
        }
        if res is not None:
            stats = res["stats"]
            ev = evaluate(
                res["fused"],
                world,
                rid,
                loop.sim.pose(rid),
                loop.sighting_truth,
                labels,
                reported_origin_poses(stats) if not world.compass else None,
            )
            how = {o["of"]: o["how"] for o in stats.get("origins", [])}
            for o in ev["origins"]:
                o["how"] = how.get(o["of"], "sight")
            entry.update(
                {
                    "pose_error": ev["pose_error"],
                    "landmarks_known": ev["landmarks_known"],
                    "landmark_rmse": ev["landmark_rmse"],
                    "nees": ev["nees"],
                    "origins": ev["origins"],
                    "landmarks_own": stats.get("landmarks_own"),
                    "landmarks_received": stats.get("landmarks_received"),
                    "exchanges": stats.get("exchanges"),
                    "rejected": stats.get("rejected", 0),
                    "gated_out": stats.get("gated_out", 0),
                    "bumps": stats.get("bumps", 0),
                    "fusion": stats.get("fusion"),
                }
            )
            if "moves_refused" in stats:  # safe_scripts worlds only
                entry["moves_refused"] = stats["moves_refused"]
            if "meeting" in stats:  # meet_for_frames worlds only: rounds arrived, done
                entry["meeting"] = stats["meeting"]
            if stats.get("rejected_reasons"):  # why (the first 100), only when any
                entry["rejected_reasons"] = list(stats["rejected_reasons"])
            if rid in association:
                entry["association"] = association[rid]
            if stats.get("fusion_refused"):  # absent: every fusion passed its check
                entry["fusion_refused"] = stats["fusion_refused"]
                entry["fusion_refused_reasons"] = stats.get("fusion_refused_reasons", [])
            if stats.get("anchors_dropped"):  # fusions applied without their outlier anchors
                entry["anchors_dropped"] = stats["anchors_dropped"]
                entry["anchors_dropped_reasons"] = stats.get("anchors_dropped_reasons", [])
            if loop.coverage is not None:
                sources = stats.get("coverage_sources") or [rid]
                entry["coverage"] = {
                    "own": loop.coverage.fraction([rid]),
                    "fused": loop.coverage.fraction(set(sources) | {rid}),
                }
        robots.append(entry)
    out = {
        "world": world.name,
        "world_file": str(world.path),
        "seed": int(seed),
        "rounds": int(loop.rounds_played or rounds),
        "rounds_requested": int(rounds),
        "mode": mode,
        "wall_s": float(wall_s),
        "robots": robots,
        "bandwidth": bandwidth(robots, int(loop.rounds_played or rounds)),
    }
    gathering = loop.gather.summary(
        {rid: res.get("stats") for rid, res in results.items() if res is not None}
    ) if loop.gather is not None else None  # fmt: skip
    if gathering is not None:
        out["gather"] = gathering
    if loop.coverage is not None:
        out["world_coverage"] = loop.coverage.world_fraction()
        out["coverage_overlap"] = loop.coverage.overlap()
        out["coverage_series"] = loop.coverage.series
    return out
