"""The testbed's simulator: it holds the truth and moderates every action (paper 3.1).

Pure Python (no ROS). World frame, metres and radians; poses are ``(x, y, phi)``.

Model
-----
- Motion (``maslam_robot.models``): a ``MOVE f`` drives ``f (1 + e_f)`` along the *true*
  heading, never sideways; a ``TURN theta`` turns ``theta (1 + e_t)`` in place;
  ``e ~ N(0, s^2)`` with ``s`` the world's fractional motion noise
  (:meth:`MotionNoise.sample_actual`). A move whose swept disc (``robot_radius``) would
  touch a landmark, a wall or another robot's disc stops ``CONTACT_EPSILON`` short of
  contact and counts as a collision. Turns never collide (the disc turns in place).
- Sensing (:meth:`SensorNoise.wire`): every landmark point and every other robot's
  position within the robot's sensor range (true distance) and in clear line of sight
  (circles and segments block sight, the target landmark does not hide its own point,
  robots block nothing) is reported by the robot's sensor model: ``(dx, dy) = point -
  robot position`` in world axes plus ``N(0, sigma^2 I)`` (``dxdy_world``), the same in
  the robot's axes (``dxdy_robot``), or a noisy range and bearing (``range_bearing``),
  sent as ``r (cos b, sin b)``.
- Hidden ids and sensor faults (world keys ``landmark_ids``, ``faults``): the
  detections above, then :func:`maslam_testbed.faults.corrupt` (misses, noisy sizes,
  id 0, clutter, bias) from a third generator per robot; the true source of each
  detection stays in ``detection_sources`` for the metrics.
- Radio: the neighbours of a robot are the other robots within ``radio_range``
  (true distance).

Randomness and determinism
--------------------------
The same world and seed give the same run bit for bit. Every robot has two independent
generators, one for motion and one for sensing, built as
``SeedSequence(seed, spawn_key=(robot_id, purpose))``: the children that
``SeedSequence(seed).spawn`` would give, addressed by robot id rather than by position,
so adding a robot or calling one robot more often never changes another robot's noise.
Each command draws exactly one normal from the robot's motion stream whatever its
outcome (a ``NONE`` command draws and discards one). Each :meth:`Simulator.detections`
call draws the noise of *every* object in a fixed order (landmarks by id, then the other
robots by id, two normals each) and reports only the visible ones, so the noise a given
object gets in the n-th call does not depend on what else was visible.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from maslam_robot import geometry
from maslam_robot.entries import DETECTED_LANDMARK, DETECTED_ROBOT
from maslam_robot.models import (
    CONTACT_EPSILON,
    MOVE,
    NONE,
    TURN,
    Detection,
    move_pose,
    turn_pose,
)
from maslam_robot.visibility import visibility_polygon

from . import faults
from .world import World, in_radio_range

__all__ = ["Simulator", "MotionOutcome", "Detection", "CONTACT_EPSILON"]


_MOTION_STREAM = 0
_SENSING_STREAM = 1


@dataclass
class PreparedDetections:
    """:meth:`Simulator.prepare_detections`: a robot's detections computed ahead, with
    what they depend on that may still change (the other robots' positions) and the
    state their draws started from (to draw them again when one of those moved)."""

    robot_id: int
    detections: list
    here: np.ndarray  # the robot's own position then
    others: dict  # other robot id -> its position then
    start: tuple  # (sensing state, fault state or None, turn count or None, sources or None)


@dataclass(frozen=True)
class MotionOutcome:
    """What one command did. Amounts in m (move) or rad (turn)."""

    commanded: float
    actual: float  # what the robot really moved or turned (after any collision)
    collided: bool


class Simulator:
    """The true state of one world, advanced one command at a time.

    Parameters
    ----------
    world : the validated world.
    seed : non-negative integer; with the world it fixes the whole run.
    """

    def __init__(self, world: World, seed: int):
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.world = world
        self.seed = int(seed)
        self._obstacles = geometry.obstacle_arrays(world.obstacles)  # built once
        self._landmark_index = {lm.id: i for i, lm in enumerate(world.landmarks)}
        self._landmark_points = np.array([lm.point for lm in world.landmarks]).reshape(-1, 2)
        self._poses = {}
        self._paths = {}
        self._motion_rng = {}
        self._sensing_rng = {}
        self.collisions = {}
        # True landmark id of each detection of the last detections() call of a robot
        # (0: clutter, None: a robot), kept only when faults or hidden ids are on: for
        # the metrics (maslam_testbed.faults); it never reaches a robot.
        self.detection_sources: dict = {}
        self._fault_rng = {}
        self._turns: dict = {}  # detections() calls per robot: its round (misidentify)
        self.prepared_taken = 0  # take_prepared(): detections taken as prepared ...
        self.prepared_redrawn = 0  # ... and drawn again (another robot moved in range)
        for spec in world.robots:
            self._poses[spec.id] = spec.start_pose
            self._paths[spec.id] = [spec.start_pose]
            self._motion_rng[spec.id] = self._generator(spec.id, _MOTION_STREAM)
            self._sensing_rng[spec.id] = self._generator(spec.id, _SENSING_STREAM)
            self.collisions[spec.id] = 0
            if spec.faults.active or world.landmark_ids == "hidden":
                self._fault_rng[spec.id] = self._generator(spec.id, faults.FAULT_STREAM)

    def _generator(self, robot_id: int, purpose: int) -> np.random.Generator:
        seq = np.random.SeedSequence(self.seed, spawn_key=(int(robot_id), purpose))
        return np.random.default_rng(seq)

    # ------------------------------------------------------------------ truth
    @property
    def robot_ids(self) -> tuple:
        return self.world.robot_ids

    def _check_robot(self, robot_id) -> int:
        if robot_id not in self._poses:
            raise ValueError(f"unknown robot id {robot_id!r}; robots are {list(self._poses)}")
        return robot_id

    def pose(self, robot_id: int) -> np.ndarray:
        """True pose ``(x, y, phi)`` in the world frame (a copy)."""
        return self._poses[self._check_robot(robot_id)].copy()

    def position_in_world(self, robot_id: int) -> np.ndarray:
        return self._poses[self._check_robot(robot_id)][:2].copy()

    def start(self, robot_id: int) -> np.ndarray:
        """True start pose ``(x, y, phi)`` (the origin of the robot's own frame)."""
        return self._paths[self._check_robot(robot_id)][0].copy()

    def path(self, robot_id: int) -> list:
        """True poses: the start, then one after each command."""
        return [p.copy() for p in self._paths[self._check_robot(robot_id)]]

    # ------------------------------------------------------------------ motion
    def apply(self, robot_id: int, kind: int, amount: float) -> MotionOutcome:
        """Carry out one command of ``robot_id`` (MOVE m >= 0, TURN rad, or NONE)."""
        self._check_robot(robot_id)
        amount = float(amount)
        if not math.isfinite(amount):
            raise ValueError(f"command amount must be finite, got {amount}")
        if kind not in (MOVE, TURN, NONE):
            raise ValueError(
                f"command kind must be MOVE ({MOVE}), TURN ({TURN}) or NONE ({NONE}), got {kind!r}"
            )
        if kind == MOVE and amount < 0.0:
            raise ValueError(f"move amount must be >= 0, got {amount}")
        rng = self._motion_rng[robot_id]
        pose = self._poses[robot_id]
        collided = False
        if kind == NONE:
            rng.standard_normal()  # keep one draw per command
            actual = 0.0
            new_pose = pose.copy()
        else:
            actual = self.world.motion.sample_actual(rng, kind, amount)
            if kind == TURN:
                new_pose = turn_pose(pose, actual)
            else:
                actual, collided = self._clip_move(robot_id, pose, actual)
                new_pose = move_pose(pose, actual)
        if collided:
            self.collisions[robot_id] += 1
        self._poses[robot_id] = new_pose
        self._paths[robot_id].append(new_pose.copy())
        return MotionOutcome(commanded=amount, actual=float(actual), collided=collided)

    def _clip_move(self, robot_id: int, pose: np.ndarray, distance: float):
        """Signed distance actually travelled for a signed ``distance``, and collision flag."""
        if distance == 0.0:
            return 0.0, False
        sign = 1.0 if distance > 0.0 else -1.0
        heading = np.array([math.cos(pose[2]), math.sin(pose[2])])
        others = [
            (self._poses[r][:2], self.world.robot_radius) for r in self._poses if r != robot_id
        ]
        # Only obstacles within reach of the move can stop it (a contact farther than the
        # move changes nothing): the rest are left out of the exact, per-obstacle search.
        A, B, r = self._obstacles
        gap = geometry.point_segments_distance(pose[:2][None, :], A, B) - r
        near = gap <= abs(distance) + self.world.robot_radius + 1e-6
        contact = geometry.swept_disc_contact_distance(
            pose[:2],
            sign * heading,
            self.world.robot_radius,
            geometry.Capsules(A[near], B[near], r[near]),
            bounds=self.world.bounds,
            other_discs=others,
        )
        if contact < abs(distance):
            return sign * max(0.0, contact - CONTACT_EPSILON), True
        return distance, False

    # ------------------------------------------------------------------ sensing
    def detections(self, robot_id: int) -> list:
        """What ``robot_id``'s sensor returns now: landmarks by id, then robots by id."""
        self._check_robot(robot_id)
        spec = self.world.robot_by_id(robot_id)
        sensor = spec.sensor
        rng = self._sensing_rng[robot_id]
        here = self._poses[robot_id][:2]
        others = [other for other in self.world.robots if other.id != robot_id]
        points = np.concatenate(
            [
                self._landmark_points,
                np.array([self._poses[o.id][:2] for o in others]).reshape(-1, 2),
            ]
        )
        offsets = points - here
        # Every object's noise in one draw: the same numbers, in the same fixed order
        # (landmarks by id, then robots by id, two each), as one sample per object.
        # The wire's (dx, dy) of the robot's sensor model (maslam_robot.models).
        measured = sensor.wire(
            offsets, self._poses[robot_id][2], rng.standard_normal(offsets.shape)
        )
        # Only objects about in range can be seen; _visible decides (exactly as before).
        near = np.flatnonzero(np.hypot(offsets[:, 0], offsets[:, 1]) <= sensor.range + 1e-6)
        n_landmarks = len(self.world.landmarks)
        out = []
        for index in near[near < n_landmarks].tolist():
            landmark = self.world.landmarks[index]
            if self._visible(here, landmark.point, sensor.range, skip=(index,)):
                half = landmark.half_extent
                if not self.world.compass:  # a segment's extent in the robot's frame axes
                    half = (
                        self.world.to_own_frame(robot_id, [half])[0]
                        - self.world.to_own_frame(robot_id, [(0.0, 0.0)])[0]
                    )
                out.append(
                    Detection(
                        DETECTED_LANDMARK,
                        landmark.reported_id,
                        landmark.unique,
                        float(measured[index, 0]),
                        float(measured[index, 1]),
                        float(landmark.radius),
                        float(half[0]),
                        float(half[1]),
                    )
                )
        for index in near[near >= n_landmarks].tolist():
            other = others[index - n_landmarks]
            if self._visible(here, points[index], sensor.range, skip=()):
                out.append(
                    Detection(
                        DETECTED_ROBOT,
                        other.id,
                        False,
                        float(measured[index, 0]),
                        float(measured[index, 1]),
                        float(self.world.robot_radius),
                        0.0,
                        0.0,
                    )
                )
        if robot_id in self._fault_rng:  # faults, hidden ids: maslam_testbed.faults
            sources = [d.id if d.kind == DETECTED_LANDMARK else None for d in out]
            out, self.detection_sources[robot_id] = faults.corrupt(
                out,
                sources,
                self.world,
                spec.faults,
                self.world.landmark_ids == "hidden",
                self.world.size_sigma,
                self._fault_rng[robot_id],
                here,
                sensor.range,
                self._obstacles,
                None if sensor.model == "dxdy_world" else float(self._poses[robot_id][2]),
            )
        turn = self._turns.get(robot_id, 0)
        self._turns[robot_id] = turn + 1
        for k, seen, reported in spec.faults.misidentify:  # faults.py: a wrong robot id
            if k == turn:
                out = [
                    d._replace(id=reported)
                    if int(d.kind) == DETECTED_ROBOT and int(d.id) == seen
                    else d
                    for d in out
                ]
        return out

    def prepare_detections(self, robot_id: int) -> PreparedDetections:
        """:meth:`detections` of ``robot_id`` computed now, to be taken later by
        :meth:`take_prepared` (the DDS testbed computes the next robot's while the robot
        before it takes its turn)."""
        self._check_robot(robot_id)
        fault = self._fault_rng.get(robot_id)
        start = (
            self._sensing_rng[robot_id].bit_generator.state,
            None if fault is None else fault.bit_generator.state,
            self._turns.get(robot_id),
            self.detection_sources.get(robot_id),
        )
        here = self._poses[robot_id][:2].copy()
        others = {r: p[:2].copy() for r, p in self._poses.items() if r != robot_id}
        return PreparedDetections(robot_id, self.detections(robot_id), here, others, start)

    def take_prepared(self, prepared: PreparedDetections) -> list:
        """What :meth:`detections` gives now, from ``prepared`` when nothing it depends
        on moved since. Landmarks do not move, every robot draws from its own
        generators, and a robot is seen only within the sensor range (robots hide
        nothing): so the detections are the same unless the robot itself moved or another
        robot moved from or to within that range. Then the generators, the turn count
        and the sources are put back where :meth:`prepare_detections` found them, and
        the detections drawn again: the same draws, as if never drawn ahead."""
        rid = prepared.robot_id
        here = self._poses[rid][:2]
        reach = self.world.robot_by_id(rid).sensor.range + 1e-3  # detections(): + 1e-6
        still = bool(np.array_equal(here, prepared.here)) and all(
            np.array_equal(self._poses[r][:2], then)
            or (
                float(np.hypot(*(then - here))) > reach
                and float(np.hypot(*(self._poses[r][:2] - here))) > reach
            )
            for r, then in prepared.others.items()
        )
        if still:
            self.prepared_taken += 1
            return prepared.detections
        sensing, fault, turn, sources = prepared.start
        self._sensing_rng[rid].bit_generator.state = sensing
        if fault is not None:
            self._fault_rng[rid].bit_generator.state = fault
        for table, value in ((self._turns, turn), (self.detection_sources, sources)):
            if value is None:
                table.pop(rid, None)
            else:
                table[rid] = value
        self.prepared_redrawn += 1
        return self.detections(rid)

    def _visible(self, here, point_in_world, sensor_range: float, skip) -> bool:
        if float(np.linalg.norm(point_in_world - here)) > sensor_range:
            return False
        return geometry.line_of_sight(here, point_in_world, self._obstacles, skip=skip)

    def visible_ids(self, robot_id: int) -> tuple:
        """Noise-free: (landmark ids, robot ids) ``robot_id`` would detect now (no draws)."""
        self._check_robot(robot_id)
        sensor_range = self.world.robot_by_id(robot_id).sensor.range
        here = self._poses[robot_id][:2]
        landmarks = [
            lm.id
            for i, lm in enumerate(self.world.landmarks)
            if self._visible(here, lm.point, sensor_range, skip=(i,))
        ]
        robots = [
            r
            for r in sorted(self._poses)
            if r != robot_id and self._visible(here, self._poses[r][:2], sensor_range, skip=())
        ]
        return landmarks, robots

    def neighbours(self, robot_id: int) -> list:
        """Other robots within radio range (true distance), ascending ids."""
        self._check_robot(robot_id)
        return in_radio_range(self._poses, robot_id, self.world.radio_range)

    def true_visibility(self, robot_id: int, circle_segments: int = 64):
        """Shapely region the robot's sensor covers now (true pose, true obstacles).

        The same visibility construction the robots use (maslam_robot.visibility), with
        the true obstacles and no growth."""
        self._check_robot(robot_id)
        sensor_range = self.world.robot_by_id(robot_id).sensor.range
        return visibility_polygon(
            self._poses[robot_id][:2],
            sensor_range,
            self._obstacles,
            bounds=self.world.bounds,
            circle_segments=circle_segments,
        )

    # ------------------------------------------------------------------ scripts
    def scripted_command(self, robot_id: int, step: int):
        """The ``step``-th (0-based) scripted command ``(kind, amount)`` of a robot, or None.

        With ``repeat`` the script wraps around; without, it ends (None) after its last
        command. Robots without commands always give None.
        """
        spec = self.world.robot_by_id(self._check_robot(robot_id))
        if not spec.commands:
            return None
        if spec.repeat:
            return spec.commands[step % len(spec.commands)]
        return spec.commands[step] if step < len(spec.commands) else None

    def run_scripted(self, rounds: int, sense: bool = False) -> list:
        """Run every scripted robot for ``rounds`` rounds (robots by id, one command each).

        Returns, per round, ``{robot_id: visible_ids}`` after all robots moved if ``sense``
        (noise-free, no random draws), else an empty list. For tests and world design.
        """
        log = []
        for step in range(int(rounds)):
            for robot_id in self.robot_ids:
                command = self.scripted_command(robot_id, step)
                if command is not None:
                    self.apply(robot_id, *command)
            if sense:
                log.append({r: self.visible_ids(r) for r in self.robot_ids})
        return log
