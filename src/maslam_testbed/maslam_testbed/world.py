"""The true MASLAM world: landmarks, robots and noise, loaded from a YAML world file.

Units are metres and radians, in the world frame (x east, y north, headings
counter-clockwise from +x). The world is a rectangle ``bounds = (xmin, ymin, xmax, ymax)``
with walls on its sides; landmarks are circles and line segments (paper 3.1), each one
landmark with a unique positive id from the oracle; its *point* (what the sensor
measures) is the circle's centre or the segment's midpoint. Robots are discs of
``robot_radius``.

World file schema (every key is checked; unknown keys are errors)::

    name: courtyard
    bounds: [0.0, 0.0, 40.0, 30.0]        # xmin, ymin, xmax, ymax
    compass: true                         # optional (default true): see below
    safe_scripts: false                   # optional: scripted/route moves through the
                                          # explorers' safety check (moves_refused)
    sharing: full                         # optional: full (default) or lean (issue 14:
                                          # fewer map resends, coverage merged per turn)
    relay_hops: 2                         # optional, lean only: a map or coverage reaches
                                          # robots at most this many replies away
    relay_memory: 40                      # optional, with relay_hops: a held map this many
                                          # rounds old is forgotten (not relayed either)
    concurrent_exchange: false            # optional: every robot asks all its neighbours
                                          # at once (the robot parameter; results differ)
    meet_for_frames: false                # optional, compass: false only: explorers meet
                                          # at the walls' centre for the frames first
    noise:
      sensor: {range: 6.0, sigma: 0.05}   # default sensor: range m, (dx, dy) std m per axis
      # or {range: 6.0, model: dxdy_robot, sigma: 0.05}, or
      # {range: 6.0, model: range_bearing, sigma_range: 0.05, sigma_bearing: 0.01} (m, rad)
      motion: {forward: 0.05, turn: 0.02} # std as a fraction of the commanded amount
    radio: {range: 15.0}
    robot_radius: 0.2
    landmarks:                            # may be empty
      - {id: 1, circle: {center: [5.0, 5.0], radius: 0.5}}
      - {id: 2, segment: {start: [10.0, 2.0], end: [10.0, 12.0]}, unique: true}
      - {id: 3, circle: {center: [15, 5], radius: 0.5}, unique: true, code: 2}  # optional
        # code: a fiducial that reads as another unique landmark's id (a twin; fault worlds)
    robots:                               # at least one
      - id: 1
        start: [2.0, 2.0]
        heading: 0.0
        sensor: {range: 8.0, sigma: 0.03} # optional; either key may be left out
        commands: [[move, 1.0], [turn, 1.5708]]  # optional scripted controller
        repeat: true                      # optional (needs commands or route): loop them
        # or, instead of commands, a closed-loop route (maslam_robot.route): way-points in
        # the world frame, driven from the robot's own pose estimate, moves of <= route_step
        route: [[10.0, 2.0], [2.0, 2.0]]
        route_step: 5.0                   # optional (needs route), m, default 5
        faults: {bias: [0.3, 0.0]}        # optional: overrides the world's faults key by key
    landmark_ids: known                   # optional: known (the oracle's, default) or hidden
    size_sigma: 0.05                      # optional (hidden only): m, std of a measured size
    tie_anchors: 2                        # optional: pairwise-consistent anchors a fusion
                                          # needs to tie two frames (default 1 with known
                                          # ids, the paper's; 2 with hidden ids)
    bias_test: false                      # optional: test every fusion for a biased sensor
                                          # of the other robot (fusion_check.py)
    first_estimates: false                # optional: first-estimates Jacobians in every
                                          # robot's filter (a robot-frame sensor model only)
    move_prediction: moments              # optional: a move's predicted mean in every filter:
                                          # moments (exact for a Gaussian heading, default)
                                          # or mode (the estimate's motion; no compass)
    tentative_update: full                # optional (hidden only): what a detection paired
                                          # with a tentative landmark updates: full (the
                                          # whole state, default) or own (the landmark alone)
    start_misses: 0                       # optional (hidden only): turns without a detection
                                          # a tentative landmark started in a robot's first
                                          # turn lives through (default 0)
    faults:                               # optional sensor faults (maslam_testbed.faults)
      detection_probability: 0.9          # in (0, 1], default 1
      clutter: 1.0                        # false detections per turn, >= 0 (hidden only)
      bias: [0.0, 0.0]                    # m, constant (dx, dy) offset, default none
      misidentify: [{round: 64, seen: 2, as: 3}]  # in that round robot 2 reads as robot 3

``compass``: with ``true`` (the paper's) every robot's frame has the world's axes and
``noise.sensor.model`` may be ``dxdy_world`` (the default: (dx, dy) in world axes),
``dxdy_robot`` or ``range_bearing`` (both in the robot's frame; see
``maslam_robot.models``). With ``false`` a robot's frame is its start pose (origin at its
start, x along its start heading) and it never learns its absolute heading, so every
sensor (the default and each robot's) must be ``dxdy_robot`` or ``range_bearing``. A
robot's ``sensor`` may override any key, the model too (then with that model's noise
keys). Robots see each other with their own sensor model.

Validation failures raise :class:`WorldError` with ``str(err) ==
"<file>: <field path>: <problem>"``; field paths use 0-based list indices, e.g.
``robots[1].sensor.sigma`` is the second robot in the file. Besides types and signs, a
world is rejected when a landmark sticks out of the bounds, a robot's disc at its start
overlaps a landmark, another robot or leaves the bounds, or ids repeat.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, cast

import numpy as np
import shapely
import yaml

from maslam_robot.association import TENTATIVE_FULL, TENTATIVE_UPDATES
from maslam_robot.entries import MAX_ROBOT_ID
from maslam_robot.models import (
    DXDY_WORLD,
    MOVE,
    MOVE_MOMENTS,
    MOVE_PREDICTIONS,
    RANGE_BEARING,
    SENSOR_MODELS,
    TURN,
    MotionNoise,
    SensorNoise,
    wrap_angle,
)

from maslam_robot import geometry
from maslam_robot.exchange import SHARING_MODES

from .faults import LANDMARK_IDS, SensorFaults

__all__ = [
    "WorldError",
    "Landmark",
    "RobotSpec",
    "TaskSpec",
    "World",
    "load_world",
    "world_from_dict",
]

COMMAND_KINDS = {"move": MOVE, "turn": TURN}
MAX_CLUTTER = 100.0  # false detections per turn


class WorldError(ValueError):
    """A malformed world file. ``str()`` is ``"<file>: <field path>: <problem>"``."""

    def __init__(self, file: str, field: str, problem: str):
        self.file = str(file)
        self.field = field
        self.problem = problem
        super().__init__(f"{self.file}: {field}: {problem}")


@dataclass(frozen=True)
class Landmark:
    """One landmark: a circle (``center``, ``radius``) or a segment (``start``, ``end``).

    Coordinates are stored as tuples (world frame, m); unused ones are ``None``.
    """

    id: int
    shape: str  # 'circle' or 'segment'
    center: Optional[tuple] = None
    radius: float = 0.0  # 0 for segments
    start: Optional[tuple] = None
    end: Optional[tuple] = None
    unique: bool = False
    # a fiducial's code when it is not its id (issue 12's fault worlds: two posts with one
    # code); the sensor reports the code. None: the code is the id.
    code: Optional[int] = None

    @property
    def reported_id(self) -> int:
        """The id the sensor reads off this landmark (its code, for a fiducial)."""
        return self.id if self.code is None else self.code

    def __post_init__(self):
        if self.shape == "circle":
            if self.center is None or not self.radius > 0.0:
                raise ValueError(f"circle landmark {self.id} needs a center and radius > 0")
        elif self.shape == "segment":
            if self.start is None or self.end is None or self.radius != 0.0:
                raise ValueError(f"segment landmark {self.id} needs start, end and radius 0")
        else:
            raise ValueError(f"landmark shape must be 'circle' or 'segment', got {self.shape!r}")

    @property
    def point(self) -> np.ndarray:
        """The landmark's point in the world frame: circle centre or segment midpoint."""
        if self.shape == "circle":
            return np.array(self.center, dtype=float)
        return (np.array(self.start, dtype=float) + np.array(self.end, dtype=float)) / 2.0

    @property
    def half_extent(self) -> np.ndarray:
        """``(end - start) / 2`` for a segment, zeros for a circle (world axes, m)."""
        if self.shape == "circle":
            return np.zeros(2)
        return (np.array(self.end, dtype=float) - np.array(self.start, dtype=float)) / 2.0

    @property
    def obstacle(self) -> tuple:
        """The landmark as a capsule ``(point_xy, radius, half_extent_xy)`` (see geometry)."""
        return (self.point, float(self.radius), self.half_extent)

    def geometry(self, quad_segs: int = 64):
        """Shapely geometry in the world frame: a disc polygon or a LineString."""
        return geometry.capsule_polygon(self.obstacle, quad_segs=quad_segs)

    def distance_to(self, point_in_world) -> float:
        """Distance (m) from a world point to the landmark's surface (negative inside a circle)."""
        p = np.asarray(point_in_world, dtype=float)
        axis = self.point - self.half_extent, self.point + self.half_extent
        return geometry.point_segment_distance(p, *axis) - float(self.radius)


@dataclass(frozen=True, eq=False)
class RobotSpec:
    """A robot as the world file describes it: start pose, sensor, optional script."""

    id: int
    start: np.ndarray  # (2,) world frame, m
    heading: float  # rad, world frame, wrapped to (-pi, pi]
    sensor: SensorNoise
    commands: Optional[tuple] = None  # ((kind MOVE/TURN, amount m or rad), ...)
    repeat: bool = False
    faults: SensorFaults = SensorFaults()
    route: Optional[tuple] = None  # ((x, y), ...) way-points, world frame, m
    route_step: float = 5.0  # m

    @property
    def explores(self) -> bool:
        """Exploration chooses this robot's moves (no commands, no route)."""
        return self.commands is None and self.route is None

    @property
    def start_pose(self) -> np.ndarray:
        """``(x, y, phi)`` at the start, world frame."""
        return np.array([self.start[0], self.start[1], self.heading], dtype=float)


@dataclass(frozen=True)
class TaskSpec:
    """A gathering task the testbed posts to robot ``robot`` at the start of round
    ``round`` (issue 16): ``waypoint`` in the world frame (m; the testbed moves it into
    the robot's own frame), ``robots_needed`` robots within ``radius`` m."""

    id: int
    robot: int
    round: int
    waypoint: tuple
    robots_needed: int
    radius: float


def in_radio_range(positions: dict, robot_id: int, radio_range: float) -> list:
    """The ids of ``positions`` (id -> true (x, y), m) other than ``robot_id`` within
    ``radio_range`` of it (true distance), ascending: the testbed's neighbour rule."""
    here = np.asarray(positions[robot_id], dtype=float)[:2]
    return [
        r
        for r in sorted(positions)
        if r != robot_id
        and float(np.linalg.norm(np.asarray(positions[r], dtype=float)[:2] - here)) <= radio_range
    ]


@dataclass(frozen=True, eq=False)
class World:
    """The whole true world. ``robots`` and ``landmarks`` are sorted by id."""

    name: str
    path: str
    bounds: tuple  # (xmin, ymin, xmax, ymax), m
    sensor: SensorNoise  # default sensor
    motion: MotionNoise
    radio_range: float  # m
    robot_radius: float  # m
    landmarks: tuple
    robots: tuple
    landmark_ids: str = "known"  # or "hidden" (maslam_testbed.faults)
    size_sigma: float = 0.05  # m, std of a measured radius / half length (hidden ids)
    # anchors a fusion needs to tie two frames (maslam_robot.fusion_check); 0: the
    # default of landmark_ids (1 known, 2 hidden)
    tie_anchors: int = 0
    bias_test: bool = False  # fusions tested for a biased sensor (maslam_robot.fusion_check)
    first_estimates: bool = False  # FEJ in every robot's filter (maslam_robot.ekf)
    move_prediction: str = MOVE_MOMENTS  # a move's predicted mean (maslam_robot.models)
    # what a tentative landmark's detections update (maslam_robot.association; hidden ids)
    tentative_update: str = TENTATIVE_FULL
    start_misses: int = 0  # misses a robot's first-turn tentative landmarks live through
    compass: bool = True  # False: each robot's frame is its start pose
    tasks: tuple = ()  # TaskSpec: gathering tasks posted during the run (none: the paper's)
    safe_scripts: bool = False  # scripted/route moves through the safety check (issue 10)
    sharing: str = "full"  # or "lean": the robots' sharing mode (exchange.SHARING_MODES)
    relay_hops: int = 0  # sharing lean: the robots' horizon in hops (0: none)
    relay_memory: int = 0  # with relay_hops: rounds after which a held map is forgotten
    concurrent_exchange: bool = False  # every robot asks all its neighbours at once
    meet_for_frames: bool = False  # no compass: explorers meet for the frames first (issue 11)

    def frame_of(self, robot_id: int) -> tuple:
        """Robot ``robot_id``'s own frame in the world: ``(start_xy, rotation angle)``;
        the angle is its start heading without a compass, else 0 (world axes)."""
        spec = self.robot_by_id(robot_id)
        return np.asarray(spec.start, dtype=float), (0.0 if self.compass else spec.heading)

    def to_own_frame(self, robot_id: int, points_in_world) -> np.ndarray:
        """World points (k, 2) in robot ``robot_id``'s own frame."""
        start, angle = self.frame_of(robot_id)
        d = np.asarray(points_in_world, dtype=float).reshape(-1, 2) - start
        c, s = math.cos(angle), math.sin(angle)
        return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)

    def to_world_frame(self, robot_id: int, points_in_own) -> np.ndarray:
        """Points (k, 2) of robot ``robot_id``'s own frame in the world."""
        start, angle = self.frame_of(robot_id)
        p = np.asarray(points_in_own, dtype=float).reshape(-1, 2)
        c, s = math.cos(angle), math.sin(angle)
        return np.stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]], axis=1) + start

    def start_neighbours(self, robot_id: int) -> list:
        """The robots within radio range of robot ``robot_id``'s start: its neighbour list
        in round 0 (:func:`in_radio_range`)."""
        starts = {spec.id: spec.start for spec in self.robots}
        return in_radio_range(starts, self.robot_by_id(robot_id).id, self.radio_range)

    def landmark_by_id(self, landmark_id: int) -> Landmark:
        for landmark in self.landmarks:
            if landmark.id == landmark_id:
                return landmark
        raise KeyError(f"world {self.name!r} has no landmark with id {landmark_id}")

    def robot_by_id(self, robot_id: int) -> RobotSpec:
        for robot in self.robots:
            if robot.id == robot_id:
                return robot
        raise KeyError(f"world {self.name!r} has no robot with id {robot_id}")

    @property
    def robot_ids(self) -> tuple:
        return tuple(r.id for r in self.robots)

    @property
    def obstacles(self) -> list:
        """Every landmark as a capsule ``(point_xy, radius, half_extent_xy)``, by id."""
        return [lm.obstacle for lm in self.landmarks]

    def bounds_polygon(self):
        return geometry.bounds_polygon(self.bounds)

    def obstacles_geometry(self, quad_segs: int = 64):
        """Union of the landmarks' areas (circles; segments have no area), clipped to bounds."""
        discs = [lm.geometry(quad_segs) for lm in self.landmarks if lm.shape == "circle"]
        if not discs:
            return shapely.Polygon()
        return shapely.union_all(discs).intersection(self.bounds_polygon())

    def free_area(self, quad_segs: int = 64) -> float:
        """Area (m^2) of the bounds minus the obstacles' areas."""
        return float(self.bounds_polygon().difference(self.obstacles_geometry(quad_segs)).area)


def with_oracle_ids(world: World) -> World:
    """The same world with the oracle's landmark ids: the same misses and bias, no
    clutter (an oracle would tell every false detection apart). Unchanged if its ids are
    known already. The reference an association run is compared with."""
    if world.landmark_ids == "known":
        return world
    robots = tuple(
        dataclasses.replace(r, faults=dataclasses.replace(r.faults, clutter=0.0))
        for r in world.robots
    )
    return dataclasses.replace(world, landmark_ids="known", robots=robots)


# --------------------------------------------------------------------------- loading


def load_world(path) -> World:
    """Read and validate a world file; raises :class:`WorldError` on any problem."""
    return world_from_dict(read_world_data(path), str(path))


def read_world_data(path):
    """A world file parsed, not yet validated; :class:`WorldError` when it cannot be read
    or is not YAML."""
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise WorldError(file, "(root)", f"cannot read file: {exc.strerror or exc}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        problem = " ".join(str(exc).split())
        raise WorldError(file, "(root)", f"not valid YAML: {problem}") from None


def world_from_dict(data, path: str = "<memory>") -> World:
    """Validate an already parsed world (a mapping as in the schema) and build the World."""
    return WorldFileReader(str(path)).world(data)


def _type_name(value) -> str:
    return type(value).__name__


class WorldFileReader:
    def __init__(self, file: str):
        self.file = file

    def fail(self, field: str, problem: str):
        raise WorldError(self.file, field, problem)

    # ---- primitives
    def mapping(self, value, field: str, required=(), optional=()) -> dict:
        if not isinstance(value, dict):
            self.fail(field, f"must be a mapping, got {_type_name(value)}")
        for key in value:
            if not isinstance(key, str):
                self.fail(field, f"keys must be strings, got {key!r}")
            if key not in required and key not in optional:
                allowed = ", ".join(list(required) + list(optional))
                self.fail(_join(field, key), f"unknown key (allowed: {allowed})")
        for key in required:
            if key not in value:
                self.fail(_join(field, key), "missing")
        return value

    def number(self, value, field: str, positive=False, nonnegative=False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(field, f"must be a number, got {_type_name(value)} {value!r}")
        value = float(value)
        if not math.isfinite(value):
            self.fail(field, f"must be finite, got {value}")
        if positive and not value > 0.0:
            self.fail(field, f"must be > 0, got {value}")
        if nonnegative and not value >= 0.0:
            self.fail(field, f"must be >= 0, got {value}")
        return value

    def point(self, value, field: str) -> tuple:
        if not isinstance(value, (list, tuple)) or len(value) != 2:
            self.fail(field, f"must be a list [x, y], got {value!r}")
        return tuple(self.number(v, f"{field}[{i}]") for i, v in enumerate(value))

    def sharing_options(self, top) -> tuple:
        """``(sharing, relay_hops, relay_memory)``: the exchange's keys, the horizon only
        with lean sharing and its memory only with the horizon."""
        sharing = self.choice(top, "sharing", SHARING_MODES)
        relay_hops = self.identifier(top["relay_hops"], "relay_hops") if "relay_hops" in top else 0
        if relay_hops and sharing != "lean":
            self.fail("relay_hops", "needs sharing: lean (the horizon of lean's relays)")
        relay_memory = (
            self.identifier(top["relay_memory"], "relay_memory") if "relay_memory" in top else 0
        )
        if relay_memory and not relay_hops:
            self.fail("relay_memory", "needs relay_hops (it forgets what the horizon left)")
        return sharing, relay_hops, relay_memory

    def identifier(self, value, field: str) -> int:
        if isinstance(value, bool) or not isinstance(value, int):
            self.fail(field, f"must be an integer, got {_type_name(value)} {value!r}")
        if value <= 0:
            self.fail(field, f"must be a positive integer, got {value}")
        return int(value)

    def boolean(self, value, field: str) -> bool:
        if not isinstance(value, bool):
            self.fail(field, f"must be true or false, got {_type_name(value)} {value!r}")
        return value

    def track_options(self, top: dict, landmark_ids: str) -> tuple:
        """``(tentative_update, start_misses)``: the tentative landmarks' keys (hidden ids
        only)."""
        tentative_update = self.choice(top, "tentative_update", TENTATIVE_UPDATES)
        if tentative_update != TENTATIVE_FULL and landmark_ids != "hidden":
            self.fail("tentative_update", "needs landmark_ids: hidden (tentative landmarks)")
        start_misses = (
            self.identifier(top["start_misses"], "start_misses") if "start_misses" in top else 0
        )
        if start_misses and landmark_ids != "hidden":
            self.fail("start_misses", "needs landmark_ids: hidden (tentative landmarks)")
        return tentative_update, start_misses

    def choice(self, top: dict, key: str, choices: tuple) -> str:
        """``top[key]``, one of ``choices`` (the first is the default when absent)."""
        value = top.get(key, choices[0])
        if value not in choices:
            self.fail(key, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def sequence(self, value, field: str) -> list:
        if not isinstance(value, list):
            self.fail(field, f"must be a list, got {_type_name(value)}")
        return value

    # ---- sections
    def world(self, data) -> World:
        top = self.mapping(
            data,
            "(root)",
            required=("name", "bounds", "noise", "radio", "robot_radius", "landmarks", "robots"),
            optional=(
                "landmark_ids",
                "size_sigma",
                "tie_anchors",
                "bias_test",
                "first_estimates",
                "move_prediction",
                "tentative_update",
                "start_misses",
                "faults",
                "compass",
                "tasks",
                "safe_scripts",
                "sharing",
                "relay_hops",
                "relay_memory",
                "concurrent_exchange",
                "meet_for_frames",
            ),
        )
        compass = self.boolean(top["compass"], "compass") if "compass" in top else True
        safe_scripts = (
            self.boolean(top["safe_scripts"], "safe_scripts") if "safe_scripts" in top else False
        )
        sharing, relay_hops, relay_memory = self.sharing_options(top)
        concurrent_exchange = (
            self.boolean(top["concurrent_exchange"], "concurrent_exchange")
            if "concurrent_exchange" in top
            else False
        )
        meet_for_frames = (
            self.boolean(top["meet_for_frames"], "meet_for_frames")
            if "meet_for_frames" in top
            else False
        )
        if meet_for_frames and compass:
            self.fail("meet_for_frames", "needs compass: false (with a compass frames are known)")
        name = top["name"]
        if not isinstance(name, str) or not name.strip():
            self.fail("name", f"must be a non-empty string, got {name!r}")
        bounds = self.bounds(top["bounds"])
        noise = self.mapping(top["noise"], "noise", required=("sensor", "motion"))
        sensor = self.sensor(noise["sensor"], "noise.sensor", None)
        self.check_sensor_model(sensor, "noise.sensor", noise["sensor"], compass)
        motion = self.motion(noise["motion"])
        radio = self.mapping(top["radio"], "radio", required=("range",))
        radio_range = self.number(radio["range"], "radio.range", positive=True)
        robot_radius = self.number(top["robot_radius"], "robot_radius", positive=True)
        landmark_ids, size_sigma, faults = self.id_options(top)
        tie_anchors = (
            self.identifier(top["tie_anchors"], "tie_anchors") if "tie_anchors" in top else 0
        )
        bias_test = self.boolean(top["bias_test"], "bias_test") if "bias_test" in top else False
        if bias_test and not compass:
            self.fail("bias_test", "needs compass: true (the frames differ by a translation)")
        first_estimates = (
            self.boolean(top["first_estimates"], "first_estimates")
            if "first_estimates" in top
            else False
        )

        move_prediction = self.choice(top, "move_prediction", MOVE_PREDICTIONS)
        tentative_update, start_misses = self.track_options(top, landmark_ids)

        landmarks = []
        seen: dict[int, int] = {}
        for i, raw in enumerate(self.sequence(top["landmarks"], "landmarks")):
            landmark = self.landmark(raw, f"landmarks[{i}]", bounds)
            if landmark.id in seen:
                self.fail(
                    f"landmarks[{i}].id",
                    f"duplicate id {landmark.id} (also landmarks[{seen[landmark.id]}])",
                )
            seen[landmark.id] = i
            landmarks.append(landmark)
        for i, landmark in enumerate(landmarks):
            if landmark.code is not None:
                twin = seen.get(landmark.code)
                if twin is None or not landmarks[twin].unique or landmark.code == landmark.id:
                    self.fail(
                        f"landmarks[{i}].code",
                        f"{landmark.code} must be the id of another unique landmark",
                    )

        robots_raw = self.sequence(top["robots"], "robots")
        if not robots_raw:
            self.fail("robots", "must list at least one robot")
        robots: list[RobotSpec] = []
        seen = {}
        for i, raw in enumerate(robots_raw):
            field = f"robots[{i}]"
            robot = self.robot(raw, field, sensor, faults, landmark_ids)
            if robot.sensor is not sensor:
                self.check_sensor_model(robot.sensor, f"{field}.sensor", raw["sensor"], compass)
            if robot.id in seen:
                self.fail(
                    f"{field}.id", f"duplicate id {robot.id} (also robots[{seen[robot.id]}])"
                )
            seen[robot.id] = i
            self.check_start(robot, f"{field}.start", bounds, robot_radius, landmarks, robots)
            for j, w in enumerate(robot.route or ()):
                self.check_disc(w, f"{field}.route[{j}]", bounds, robot_radius, landmarks)
            robots.append(robot)
        if first_estimates and all(r.sensor.model == DXDY_WORLD for r in robots):
            self.fail(
                "first_estimates",
                "needs a robot-frame sensor model (dxdy_robot or range_bearing): with "
                "dxdy_world every robot's measurement is linear and there is no first estimate",
            )
        robot_ids = {r.id for r in robots}
        for i, r in enumerate(robots):
            for j, (_, seen_id, reported) in enumerate(r.faults.misidentify):
                for key, v in (("seen", seen_id), ("as", reported)):
                    if v not in robot_ids or v == r.id:
                        self.fail(
                            f"robots[{i}].faults.misidentify[{j}].{key}",
                            f"must be another robot of this world, got {v}",
                        )
        tasks = self.tasks(top.get("tasks", []), bounds, robot_radius, landmarks, robots, compass)

        return World(
            name=name,
            path=self.file,
            bounds=bounds,
            sensor=sensor,
            motion=motion,
            radio_range=radio_range,
            robot_radius=robot_radius,
            landmarks=tuple(sorted(landmarks, key=lambda lm: lm.id)),
            robots=tuple(sorted(robots, key=lambda r: r.id)),
            landmark_ids=landmark_ids,
            size_sigma=size_sigma,
            tie_anchors=tie_anchors,
            bias_test=bias_test,
            first_estimates=first_estimates,
            move_prediction=move_prediction,
            tentative_update=tentative_update,
            start_misses=start_misses,
            compass=compass,
            tasks=tasks,
            safe_scripts=safe_scripts,
            sharing=sharing,
            relay_hops=relay_hops,
            relay_memory=relay_memory,
            concurrent_exchange=concurrent_exchange,
            meet_for_frames=meet_for_frames,
        )

    def tasks(self, value, bounds, robot_radius, landmarks, robots, compass) -> tuple:
        """Gathering tasks: the way-point inside the arena and clear of every true
        obstacle by the robot radius (no robot could stand there otherwise), a known
        robot, at most the team, ids unique."""
        out: list = []
        ids = {r.id for r in robots}
        for i, raw in enumerate(self.sequence(value, "tasks")):
            field = f"tasks[{i}]"
            keys = ("id", "robot", "round", "waypoint", "robots_needed", "radius")
            t = self.mapping(raw, field, required=keys)
            tid = self.identifier(t["id"], f"{field}.id")
            if any(o.id == tid for o in out):
                self.fail(f"{field}.id", f"duplicate task id {tid}")
            robot = self.identifier(t["robot"], f"{field}.robot")
            if robot not in ids:
                self.fail(f"{field}.robot", f"unknown robot {robot}")
            rnd = t["round"]
            if isinstance(rnd, bool) or not isinstance(rnd, int) or rnd < 0:
                self.fail(f"{field}.round", f"must be an integer >= 0, got {rnd!r}")
            w = self.point(t["waypoint"], f"{field}.waypoint")
            xmin, ymin, xmax, ymax = bounds
            if not (xmin < w[0] < xmax and ymin < w[1] < ymax):
                self.fail(f"{field}.waypoint", f"{list(w)} is outside bounds {list(bounds)}")
            for landmark in landmarks:
                if landmark.distance_to(np.array(w)) <= robot_radius:
                    self.fail(
                        f"{field}.waypoint",
                        f"{list(w)} is inside landmark {landmark.id} grown by the robot radius",
                    )
            needed = self.identifier(t["robots_needed"], f"{field}.robots_needed")
            if needed > len(ids):
                self.fail(f"{field}.robots_needed", f"{needed} exceeds the team ({len(ids)})")
            radius = self.number(t["radius"], f"{field}.radius", positive=True)
            if not compass:
                self.fail(field, "gathering tasks need compass: true")
            out.append(TaskSpec(tid, robot, int(rnd), w, needed, radius))
        return tuple(out)

    def id_options(self, top) -> tuple:
        """``(landmark_ids, size_sigma, faults)`` of the world (defaults: the paper's)."""
        landmark_ids = self.choice(top, "landmark_ids", LANDMARK_IDS)
        size_sigma = 0.05
        if "size_sigma" in top:
            if landmark_ids != "hidden":
                self.fail("size_sigma", "needs landmark_ids: hidden (known ids give exact sizes)")
            size_sigma = self.number(top["size_sigma"], "size_sigma", positive=True)
        faults = SensorFaults()
        if "faults" in top:
            faults = self.faults(top["faults"], "faults", faults, landmark_ids)
        return landmark_ids, size_sigma, faults

    def faults(self, value, field: str, default: SensorFaults, landmark_ids: str) -> SensorFaults:
        raw = self.mapping(
            value, field, optional=("detection_probability", "clutter", "bias", "misidentify")
        )
        p = default.detection_probability
        if "detection_probability" in raw:
            p = self.number(raw["detection_probability"], f"{field}.detection_probability")
            if not 0.0 < p <= 1.0:
                self.fail(f"{field}.detection_probability", f"must be in (0, 1], got {p}")
        clutter = default.clutter
        if "clutter" in raw:
            clutter = self.number(raw["clutter"], f"{field}.clutter", nonnegative=True)
            if clutter > MAX_CLUTTER:
                self.fail(f"{field}.clutter", f"must be <= {MAX_CLUTTER}, got {clutter}")
            if clutter > 0.0 and landmark_ids != "hidden":
                self.fail(
                    f"{field}.clutter",
                    "needs landmark_ids: hidden (a false detection has no id to carry)",
                )
        bias = default.bias
        if "bias" in raw:
            bias = self.point(raw["bias"], f"{field}.bias")
        misidentify = default.misidentify
        if "misidentify" in raw:
            rules = []
            for i, rule in enumerate(self.sequence(raw["misidentify"], f"{field}.misidentify")):
                sub = f"{field}.misidentify[{i}]"
                rule = self.mapping(rule, sub, required=("round", "seen", "as"))
                k = rule["round"]
                if not isinstance(k, int) or isinstance(k, bool) or k < 0:
                    self.fail(f"{sub}.round", f"must be an integer >= 0, got {k!r}")
                seen = self.identifier(rule["seen"], f"{sub}.seen")
                reported = self.identifier(rule["as"], f"{sub}.as")
                if seen == reported:
                    self.fail(f"{sub}.as", f"must differ from seen ({seen})")
                rules.append((int(k), seen, reported))
            misidentify = tuple(rules)
        return SensorFaults(
            detection_probability=p, clutter=clutter, bias=bias, misidentify=misidentify
        )

    def bounds(self, value) -> tuple:
        if not isinstance(value, list) or len(value) != 4:
            self.fail("bounds", f"must be a list [xmin, ymin, xmax, ymax], got {value!r}")
        xmin, ymin, xmax, ymax = (self.number(v, f"bounds[{i}]") for i, v in enumerate(value))
        if not xmin < xmax:
            self.fail("bounds", f"xmin must be < xmax, got xmin {xmin} >= xmax {xmax}")
        if not ymin < ymax:
            self.fail("bounds", f"ymin must be < ymax, got ymin {ymin} >= ymax {ymax}")
        return (xmin, ymin, xmax, ymax)

    def sensor(self, value, field: str, default: Optional[SensorNoise]) -> SensorNoise:
        keys = ("range", "model", "sigma", "sigma_range", "sigma_bearing")
        if default is None:
            raw = self.mapping(value, field, required=("range",), optional=keys[1:])
        else:
            raw = self.mapping(value, field, optional=keys)
            if not raw:
                self.fail(field, "must set range and/or sigma (or be left out)")
        model = default.model if default is not None else DXDY_WORLD
        if "model" in raw:
            model = raw["model"]
            if model not in SENSOR_MODELS:
                self.fail(
                    f"{field}.model", f"must be one of {', '.join(SENSOR_MODELS)}, got {model!r}"
                )
        same = default is not None and default.model == model
        rng = (
            self.number(raw["range"], f"{field}.range", positive=True)
            if "range" in raw
            else cast(SensorNoise, default).range  # "range" is required when no default
        )
        noise_keys = ("sigma_range", "sigma_bearing") if model == RANGE_BEARING else ("sigma",)
        for key in ("sigma", "sigma_range", "sigma_bearing"):
            if key in raw and key not in noise_keys:
                self.fail(
                    f"{field}.{key}",
                    f"not a parameter of sensor model {model} "
                    f"(its noise: {', '.join(noise_keys)})",
                )
        values = []
        for key in noise_keys:
            if key in raw:
                values.append(self.number(raw[key], f"{field}.{key}", positive=True))
            elif same:
                known = cast(SensorNoise, default)  # same model: there is a default
                values.append(known.sigma if key != "sigma_bearing" else known.sigma_bearing)
            else:
                self.fail(f"{field}.{key}", f"missing (sensor model {model})")
        bearing = values[1] if model == RANGE_BEARING else 0.0
        return SensorNoise(range=rng, sigma=values[0], model=model, sigma_bearing=bearing)

    def check_sensor_model(self, sensor: SensorNoise, field: str, raw, compass: bool) -> None:
        """dxdy_world measures in world axes: only a robot with a compass knows them."""
        if not compass and sensor.model == DXDY_WORLD:
            where = f"{field}.model"
            said = "is dxdy_world" if "model" in raw else "is missing (default dxdy_world)"
            self.fail(
                where,
                f"{said}, which needs compass: true (world axes); without a "
                f"compass use dxdy_robot or range_bearing",
            )

    def motion(self, value) -> MotionNoise:
        raw = self.mapping(value, "noise.motion", required=("forward", "turn"))
        forward = self.number(raw["forward"], "noise.motion.forward", nonnegative=True)
        turn = self.number(raw["turn"], "noise.motion.turn", nonnegative=True)
        return MotionNoise(forward=forward, turn=turn)

    def landmark(self, value, field: str, bounds) -> Landmark:
        raw = self.mapping(
            value, field, required=("id",), optional=("circle", "segment", "unique", "code")
        )
        landmark_id = self.identifier(raw["id"], f"{field}.id")
        unique = self.boolean(raw["unique"], f"{field}.unique") if "unique" in raw else False
        code = None
        if "code" in raw:
            code = self.identifier(raw["code"], f"{field}.code")
            if not unique:
                self.fail(f"{field}.code", "only a unique landmark (a fiducial) has a code")
        shapes = [key for key in ("circle", "segment") if key in raw]
        if len(shapes) != 1:
            self.fail(field, f"must have exactly one of circle, segment; got {shapes or 'none'}")
        xmin, ymin, xmax, ymax = bounds
        if shapes[0] == "circle":
            sub = f"{field}.circle"
            circle = self.mapping(raw["circle"], sub, required=("center", "radius"))
            center = self.point(circle["center"], f"{sub}.center")
            radius = self.number(circle["radius"], f"{sub}.radius", positive=True)
            if not (
                xmin <= center[0] - radius
                and center[0] + radius <= xmax
                and ymin <= center[1] - radius
                and center[1] + radius <= ymax
            ):
                self.fail(
                    sub,
                    f"circle at {list(center)} radius {radius} is not inside "
                    f"bounds {list(bounds)}",
                )
            return Landmark(
                id=landmark_id,
                shape="circle",
                center=center,
                radius=radius,
                unique=unique,
                code=code,
            )
        sub = f"{field}.segment"
        segment = self.mapping(raw["segment"], sub, required=("start", "end"))
        start = self.point(segment["start"], f"{sub}.start")
        end = self.point(segment["end"], f"{sub}.end")
        if start == end:
            self.fail(sub, f"start and end must differ, both are {list(start)}")
        for key, p in (("start", start), ("end", end)):
            if not (xmin <= p[0] <= xmax and ymin <= p[1] <= ymax):
                self.fail(f"{sub}.{key}", f"{list(p)} is not inside bounds {list(bounds)}")
        return Landmark(
            id=landmark_id, shape="segment", start=start, end=end, unique=unique, code=code
        )

    def robot(
        self,
        value,
        field: str,
        default_sensor: SensorNoise,
        default_faults: SensorFaults = SensorFaults(),
        landmark_ids: str = "known",
    ) -> RobotSpec:
        raw = self.mapping(
            value,
            field,
            required=("id", "start", "heading"),
            optional=("sensor", "commands", "repeat", "faults", "route", "route_step"),
        )
        robot_id = self.identifier(raw["id"], f"{field}.id")
        if robot_id > MAX_ROBOT_ID:  # sighting ids pack robot ids (maslam_robot.entries)
            self.fail(f"{field}.id", f"must be <= {MAX_ROBOT_ID}, got {robot_id}")
        start = np.array(self.point(raw["start"], f"{field}.start"))
        start.setflags(write=False)
        heading = wrap_angle(self.number(raw["heading"], f"{field}.heading"))
        sensor = (
            self.sensor(raw["sensor"], f"{field}.sensor", default_sensor)
            if "sensor" in raw
            else default_sensor
        )
        commands = None
        if "commands" in raw:
            commands = self.commands(raw["commands"], f"{field}.commands")
        route = None
        if "route" in raw:
            if commands is not None:
                self.fail(f"{field}.route", "a robot has either commands or a route, not both")
            items = self.sequence(raw["route"], f"{field}.route")
            if not items:
                self.fail(f"{field}.route", "must list at least one way-point (or be left out)")
            route = tuple(self.point(v, f"{field}.route[{j}]") for j, v in enumerate(items))
        route_step = 5.0
        if "route_step" in raw:
            if route is None:
                self.fail(f"{field}.route_step", "route_step needs a route")
            route_step = self.number(raw["route_step"], f"{field}.route_step")
            if not route_step > 0.0:
                self.fail(f"{field}.route_step", f"must be > 0, got {route_step}")
        repeat = self.boolean(raw["repeat"], f"{field}.repeat") if "repeat" in raw else False
        if repeat and commands is None and route is None:
            self.fail(f"{field}.repeat", "repeat: true needs commands or a route")
        faults = default_faults
        if "faults" in raw:
            faults = self.faults(raw["faults"], f"{field}.faults", default_faults, landmark_ids)
        if math.hypot(*faults.bias) > sensor.range:
            where = f"{field}.faults.bias" if "faults" in raw else "faults.bias"
            self.fail(
                where, f"offset {list(faults.bias)} is beyond the sensor range {sensor.range}"
            )
        return RobotSpec(
            id=robot_id,
            start=start,
            heading=heading,
            sensor=sensor,
            commands=commands,
            repeat=repeat,
            faults=faults,
            route=route,
            route_step=route_step,
        )

    def commands(self, value, field: str) -> tuple:
        items = self.sequence(value, field)
        if not items:
            self.fail(field, "must list at least one command (or be left out)")
        out = []
        for j, item in enumerate(items):
            sub = f"{field}[{j}]"
            if not isinstance(item, list) or len(item) != 2:
                self.fail(sub, f"must be [move|turn, amount], got {item!r}")
            name, amount = item
            if name not in COMMAND_KINDS:
                self.fail(f"{sub}[0]", f"must be 'move' or 'turn', got {name!r}")
            amount = self.number(amount, f"{sub}[1]")
            if name == "move" and amount < 0.0:
                self.fail(f"{sub}[1]", f"move amount must be >= 0, got {amount}")
            out.append((COMMAND_KINDS[name], amount))
        return tuple(out)

    def check_disc(self, point, field: str, bounds, robot_radius: float, landmarks):
        """The robot's disc at ``point`` (a start or a way-point) must lie inside the walls
        and on no landmark."""
        x, y = float(point[0]), float(point[1])
        xmin, ymin, xmax, ymax = bounds
        if not (
            xmin + robot_radius <= x <= xmax - robot_radius
            and ymin + robot_radius <= y <= ymax - robot_radius
        ):
            self.fail(
                field,
                f"robot disc (radius {robot_radius}) at {[x, y]} is not inside "
                f"bounds {list(bounds)}",
            )
        for landmark in landmarks:
            gap = landmark.distance_to(np.asarray(point, dtype=float)) - robot_radius
            if gap < 0.0:
                self.fail(
                    field,
                    f"robot disc (radius {robot_radius}) at {[x, y]} overlaps "
                    f"landmark {landmark.id} ({landmark.shape}) by {-gap:.3g} m",
                )

    def check_start(
        self, robot: RobotSpec, field: str, bounds, robot_radius: float, landmarks, robots
    ):
        self.check_disc(robot.start, field, bounds, robot_radius, landmarks)
        x, y = float(robot.start[0]), float(robot.start[1])
        for other in robots:
            if float(np.linalg.norm(robot.start - other.start)) < 2.0 * robot_radius:
                self.fail(
                    field,
                    f"robot disc (radius {robot_radius}) at {[x, y]} overlaps robot {other.id}",
                )


def _join(field: str, key: str) -> str:
    return key if field == "(root)" else f"{field}.{key}"
