"""One robot's turn: sense, talk, fuse, decide, predict. Pure Python, no ROS.

The same :class:`RobotCore` runs inside the ``slam_robot`` node (peers reached over
ROS services) and inside the in-process runner (peers called directly), so both modes
give the same numbers for the same world and seed.

A turn (paper 3.3.1), in the order the testbed drives it:

1. the testbed hands over this turn's detections and radio neighbours;
2. own EKF update with the detections (landmarks; robot sightings become
   ``SIGHTING`` points, see :mod:`maslam_robot.entries`);
3. map exchange with every neighbour: a hard request on first sight, else a
   conditional one (:class:`maslam_robot.exchange.MapExchange`, which also answers
   other robots' requests between our turns);
4. the fused map is recomputed (:mod:`maslam_robot.fusion`);
5. one motion command (scripted, or exploration) and the EKF prediction for it.

Fusion policies (parameter ``fusion``):

- ``exact`` (default): two layers. The EKF holds only what this robot's own sensors
  saw, and that is the only map it builds and sends; it relays the latest copy of other
  robots' own maps. A receiver *replaces* its copy of robot ``b``'s map (newest version
  wins) and fuses the independent pieces again: nothing is ever counted twice, so
  fused covariances are exact, not merely bounded. The held maps stay fused between
  turns (:class:`maslam_robot.fusion.IncrementalFusion`): a replaced map is fused again
  from its step of the chain on, a new own map costs one fusion per chain. Each fusion
  is O(n^2 r) for a fused map of size n and r constraint rows; bandwidth grows with the
  number of relayed maps.
- ``naive``: the paper's: the reply is fused as a measurement into the running EKF,
  which is then sent on. Kept as a negative control: it over-counts (data incest).
- ``none``: no exchange at all (``--no-share``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from . import entries, validate
from .arena_frame import ArenaFrame
from .association import MATCHED, NEW, TENTATIVE_FULL, TENTATIVE_OWN, TENTATIVE_UPDATES, Associator
from .consistency import nees
from .contact import apply_blocked_move, blocked_move
from .coverage import Coverage, seen_area
from .coverage_grid import GridCoverage
from .ekf import EkfSlam
from .exchange import SHARING_MODES, MapExchange, MapReply, MapRequest, Peers
from .exploration import ExploreOptions, choose_command
from .fusion import GaussianMap, IncrementalFusion, fuse_all, how_learned
from .fusion_check import BIAS_PROBABILITY, FusionCheck
from .fusion_nocompass import Se2Fusion, origin_report, origins_learned_se2
from .gather_robot import FrameMeeting, GatherAgent
from .map_matching import MAX_PASSES, MapMatcher, renamed_maps
from .models import (
    DXDY_WORLD,
    MOVE,
    NONE,
    TURN,
    MotionNoise,
    SensorNoise,
    inverse_measurements,
    measurement_covariance,
    measurement_from_wire,
    wrap_angle,
)
from .geometry import point_segment_distance
from .route import RouteOptions, route_command
from .safety import first_contact, max_safe_distance, position_sigma

FUSION_POLICIES = ("exact", "naive", "none")
CONTACT_SIGMA = 1e-3  # m, least uncertainty of a position a bump stopped (contact.blocked_move)
# _in_contact after a bump nothing mapped explains: something unknown is in the way
UNKNOWN_CONTACT = ("unknown", 0)
CONTACT_CANDIDATES = 8  # known obstacles in the sampled model, nearest first
LEAN_COVERAGE_CELL = 0.25  # m, the grid of the coverage with sharing lean (coverage_grid)


@dataclass
class RobotConfig:
    robot_id: int
    heading: float  # rad, start heading given by the testbed (compass)
    motion: MotionNoise
    sensor_sigma: float  # m, std of this robot's (dx, dy) noise per axis
    sensor_range: float = 6.0  # m
    robot_radius: float = 0.2  # m
    commands: Optional[tuple] = None  # ((kind, amount), ...) or None: explore
    repeat: bool = False
    # way-points in the own frame, driven closed-loop (route.py); None: none
    route: Optional[tuple] = None
    route_step: float = 5.0  # m, longest move along the route
    # scripted and route MOVEs through exploration's safety check (_made_safe)
    safe_scripts: bool = False
    fusion: str = "exact"
    sighting_interval: int = 10  # rounds between sightings of the same robot
    resend_interval: int = 10  # rounds before a conditional request gets a refresh
    # sharing lean: rounds before a relayed map (not the responder's own) is resent to an
    # asker that holds it older; 0: resend_interval
    relay_interval: int = 0
    # sharing lean: a robot's map or coverage reaches at most this many robots along a
    # chain of replies (1: only first hand, 2: through one robot, ...); 0: no limit
    relay_hops: int = 0
    # ... and with it, a held map of another robot older than this many rounds is
    # forgotten (and never relayed): a robot holds its current neighbourhood; 0: never
    relay_memory: int = 0
    drop_reply_probability: float = 0.0  # fault injection: a received reply is lost
    drop_seed: int = 0  # seed of the drops (with robot_id): deterministic per robot
    gate_probability: float = 0.999
    arena_in_own: Optional[tuple] = None  # (xmin, ymin, xmax, ymax) walls in the own frame
    # ... or in the own frame turned by arena_turn rad (no compass: arena_frame.py)
    arena_turn: float = 0.0
    explore_step: float = 1.0  # m
    safety_sigmas: float = 3.0  # collision margins in stds (the paper's tentativeMove: 1)
    concurrent_exchange: bool = False  # ask all neighbours at once (exchange.talk)
    sharing: str = "full"  # or "lean": fewer map resends, coverage per turn (exchange.py)
    landmark_ids: str = "known"  # "hidden": detections carry no id (association.py)
    size_sigma: float = 0.05  # m, std of a measured landmark size (hidden ids)
    # hidden ids: the sensor's false detections per turn (0: none, no clutter test) and
    # the probability that it reports a visible landmark (association.py)
    clutter_rate: float = 0.0
    detection_probability: float = 1.0
    # hidden ids: what a tentative landmark's detections update (association.py)
    tentative_update: str = TENTATIVE_FULL
    start_misses: int = 0  # hidden ids: misses a first-turn tentative landmark lives through
    # pairwise-consistent anchors a fusion needs to tie two frames (fusion_check's
    # min_anchors); 0: 1 with known ids (the paper's three ways), 2 with hidden ones
    tie_anchors: int = 0
    # test fusions for a biased sensor of the other robot (fusion_check, "A biased sensor")
    bias_test: bool = False
    # Without a compass the frame is the start pose (heading 0) and the sensor measures in
    # the robot's frame (models.SENSOR_MODELS); sensor_sigma is then the range's std for
    # range_bearing, sensor_sigma_bearing its bearing's (rad).
    compass: bool = True
    sensor_model: str = DXDY_WORLD
    sensor_sigma_bearing: float = 0.0
    first_estimates: bool = False  # FEJ in the filter (nonlinear sensor models only)
    move_prediction: str = "moments"  # a move's mean: its moments, or the mode (models.py)
    # gathering (gather_robot.py): inert until a task is posted
    gather_strategy: str = "go_straight"
    gather_release: bool = False  # robots leave a task their state shows done
    team: tuple = ()  # robot ids of the team (0: not told)
    # no compass: meet at the walls' centre for the frames first (gather_robot.FrameMeeting)
    meet_for_frames: bool = False
    meet_patience: int = 40  # rounds waited there at most

    @property
    def anchors_to_tie(self) -> int:
        """:attr:`tie_anchors`, its default resolved: 2 with hidden ids, else 1."""
        if self.tie_anchors:
            return int(self.tie_anchors)
        return 2 if self.landmark_ids == "hidden" else 1

    @property
    def explores(self) -> bool:
        """Exploration chooses the moves (no scripted commands, no route)."""
        return self.commands is None and self.route is None

    def __post_init__(self):
        if self.fusion not in FUSION_POLICIES:
            raise ValueError(f"fusion must be one of {FUSION_POLICIES}, got {self.fusion!r}")
        if not self.sensor_sigma > 0:
            raise ValueError(f"sensor_sigma must be > 0, got {self.sensor_sigma}")
        if not self.relay_interval >= 0:
            raise ValueError(f"relay_interval must be >= 0, got {self.relay_interval}")
        if not self.relay_hops >= 0:
            raise ValueError(f"relay_hops must be >= 0, got {self.relay_hops}")
        if not self.relay_memory >= 0:
            raise ValueError(f"relay_memory must be >= 0, got {self.relay_memory}")
        if not 0.0 <= self.drop_reply_probability <= 1.0:
            raise ValueError(
                f"drop_reply_probability must be in [0, 1], got {self.drop_reply_probability}"
            )
        if self.drop_seed < 0:
            raise ValueError(f"drop_seed must be >= 0, got {self.drop_seed}")
        if self.sharing not in SHARING_MODES:
            raise ValueError(f"sharing must be one of {SHARING_MODES}, got {self.sharing!r}")
        if self.landmark_ids not in ("known", "hidden"):
            raise ValueError(f"landmark_ids must be known or hidden, got {self.landmark_ids!r}")
        if self.tie_anchors < 0:
            raise ValueError(f"tie_anchors must be >= 0, got {self.tie_anchors}")
        if not self.size_sigma > 0:
            raise ValueError(f"size_sigma must be > 0, got {self.size_sigma}")
        if not (self.clutter_rate >= 0.0 and math.isfinite(self.clutter_rate)):
            raise ValueError(f"clutter_rate must be finite and >= 0, got {self.clutter_rate}")
        if not 0.0 < self.detection_probability <= 1.0:
            raise ValueError(
                f"detection_probability must be in (0, 1], got {self.detection_probability}"
            )
        SensorNoise(
            self.sensor_range, self.sensor_sigma, self.sensor_model, self.sensor_sigma_bearing
        )  # ValueError: a bad model or its noise
        if not self.compass and self.sensor_model == DXDY_WORLD:
            raise ValueError("sensor_model dxdy_world needs compass: true (world axes)")
        if self.bias_test and not self.compass:
            raise ValueError("bias_test is for robots with a compass (fusion_check)")
        if self.meet_for_frames and self.compass:
            raise ValueError("meet_for_frames is for robots without a compass")
        if self.meet_patience < 0:
            raise ValueError(f"meet_patience must be >= 0, got {self.meet_patience}")
        if self.route is not None and self.commands is not None:
            raise ValueError("a robot has either commands or a route, not both")
        RouteOptions(step=self.route_step)  # ValueError: a bad step


@dataclass
class Stats:
    hard: int = 0
    conditional: int = 0
    answered: int = 0
    timeouts: int = 0
    bytes_sent: int = 0
    bytes_received: int = 0
    rejected: int = 0
    rejected_reasons: list = field(default_factory=list)
    dropped: int = 0  # replies discarded as lost (drop_reply_probability)
    out_of_range: int = 0  # requests refused: requester not in our (last) neighbour list
    unapplied_undone: int = 0  # commands the testbed did not carry out, prediction undone
    unapplied_kept: int = 0  # ... that could not be undone (entries added since)
    gated_out: int = 0
    updates: int = 0
    bumps: int = 0  # moves the bump sensor reported stopped by contact
    bumps_kept: int = 0  # ... whose prediction could not be replaced (entries added since)
    contacts_used: int = 0  # bumps the own map explains: conditioned on the contact
    contacts_unexplained: int = 0  # bumps with nothing known within reach (uniform alone)
    bumps_stuck: int = 0  # bumps while pinned against what it touched already (D = 0)
    bumps_robot: int = 0  # bumps most samples explain by a robot in view (robots move on)
    moves_refused: int = 0  # safe_scripts: scripted moves the safety check cut short
    clones_redone: int = 0  # sighting clones re-taken after a prediction was undone/replaced


class RobotCore:
    def __init__(self, config: RobotConfig):
        self.config = config
        self.id = int(config.robot_id)
        self.ekf = EkfSlam(
            self.id,
            config.motion,
            heading=config.heading,
            gate_probability=config.gate_probability,
            sensor_model=config.sensor_model,
            first_estimates=config.first_estimates,
            move_prediction=config.move_prediction,
        )
        self.round = -1
        self.neighbours: tuple = ()
        self.seen_robots: set = set()
        # Without a compass a sighting ties frames only with the seen robot's clone: one
        # whose request went unanswered (it had not taken a turn yet, say) is taken again
        # at the next sight instead of after sighting_interval (exchange.talk fills it).
        self.unanswered_sightings: set = set()
        self.last_sighting: dict = {}
        self.stats = Stats()
        self.on_reject = None  # callable(reason): the node logs every rejected input
        self.exchange = MapExchange(self)
        self._command_index = 0
        # cache of fused_map(); invalidate_fused() clears it
        self._fused: Optional[GaussianMap] = None
        # the held maps fused so far, kept between rebuilds: only what changed is redone
        # every fusion checked before it is applied (fusion_check): what fails is left out;
        # without a compass frames differ by a rotation too: fusion_nocompass (issue 11)
        # With hidden ids a fiducial's code and a sighting's identity are measurements that
        # can be wrong, and one anchor cannot be checked: a frame is tied through two
        # pairwise-consistent anchors at least (fusion_check, "One anchor is no tie").
        self.fusion_check = FusionCheck(
            min_anchors=config.anchors_to_tie,
            bias_probability=BIAS_PROBABILITY if config.bias_test else None,
            own_robot=self.id,
        )
        # sharing lean: the chains in the order the held maps arrived (fusion.py)
        self.fusion = (
            IncrementalFusion(
                check=self.fusion_check,
                stable_order=config.sharing == "lean",
                lazy_covariance=config.sharing == "lean",
            )
            if config.compass
            else Se2Fusion(check=self.fusion_check)
        )
        self.path_in_own = [self.ekf.x[:3].copy()]
        self.landmarks_own: set = set()
        self.nis: list = []
        self.last_nis: list = []
        self.last_nis_batch: Optional[tuple] = None  # (NIS, dof) of the last fused batch
        self.robots_in_view: list = []  # (robot id, offset in our frame's axes) this turn
        self._robot_offset_covs: dict = {}  # robot id -> that offset's covariance
        # pose block before the last prediction (to undo it)
        # (x3, pose rows, command index, kind, amount) of the last prediction, to settle it
        self._in_contact: Optional[tuple] = None  # what a bump left us touching
        self._before_predict: Optional[tuple] = None
        self._command_index_before = 0
        # sharing lean: the coverage as grid cells (a change costs its cells, not the
        # source's whole area: coverage_grid.py); the default keeps the polygons
        self.coverage: Coverage | GridCoverage = (
            GridCoverage(self.id, cell=LEAN_COVERAGE_CELL, wire_tolerance=0.1)
            if config.sharing == "lean"
            else Coverage(self.id, simplify_tolerance=0.1, sliver_width=0.2)
        )
        # hidden landmark ids: data association and tracks (None with the oracle's ids)
        self.associator: Optional[Associator] = None
        self._view_area = 0.0  # m^2 of the last own view (0: none yet; association)
        self.association_log: list = []  # [round, dx, dy, how, entry id] per detection
        # hidden ids, exact fusion: other robots' landmarks matched to ours (map_matching)
        self.map_matcher: Optional[MapMatcher] = None
        if config.tentative_update not in TENTATIVE_UPDATES:
            raise ValueError(f"tentative_update must be one of {TENTATIVE_UPDATES}")
        if config.landmark_ids == "hidden":
            self.associator = Associator(
                self.id,
                config.gate_probability,
                config.size_sigma,
                clutter_rate=config.clutter_rate,
                detection_probability=config.detection_probability,
                start_misses=int(config.start_misses),
            )
            if config.fusion == "exact":
                self.map_matcher = MapMatcher(self.id, config.gate_probability, config.size_sigma)
        # The walls are a rectangle in this frame (the own one unless turned: no compass)
        self.arena_frame = ArenaFrame(float(config.arena_turn))
        self.explore_options = ExploreOptions(
            config.sensor_range,
            config.robot_radius,
            config.motion,
            config.arena_in_own,
            step=config.explore_step,
            safety_sigmas=config.safety_sigmas,
        )
        self.gather = GatherAgent(
            self, config.gather_strategy, config.team, release=config.gather_release
        )
        self.meeting = FrameMeeting(self) if config.meet_for_frames else None

    @property
    def held(self) -> dict:
        """Latest own map of every other robot we hold: ``{robot: HeldMap}``."""
        return self.exchange.held

    @property
    def meeting_active(self) -> bool:
        """meet_for_frames and sharing (without it no meeting can tie a frame)."""
        return self.meeting is not None and self.config.fusion != "none"

    @property
    def lost_peers(self) -> set:
        return self.exchange.lost_peers

    # ------------------------------------------------------------------ maps
    def own_map(self) -> GaussianMap:
        e = self.ekf
        return GaussianMap(
            self.id,
            max(self.round, 0),
            e.x.copy(),
            e.P.copy(),
            np.asarray(e.ids, dtype=np.int64),
            np.asarray(e.kinds, dtype=np.uint8),
            np.asarray(e.shapes, dtype=float).reshape(-1, 3),
        )

    def fused_map(self) -> GaussianMap:
        """Own map fused with every held map (cached until something changes)."""
        if self._fused is None:
            self._rebuild_fused()
        assert self._fused is not None  # _rebuild_fused() sets it on every path
        return self._fused

    def invalidate_fused(self) -> None:
        """Our state or a held map changed: the fused map is rebuilt when next asked for."""
        self._fused = None

    def _rebuild_fused(self):
        own = self.own_map()
        if self.config.fusion == "exact":
            held = renamed_maps(self.map_matcher, [h.map for h in self.held.values()])
            refused_before = self.fusion_check.count()
            dropped_before = self.fusion_check.dropped_count()
            self._fused = self.fusion.fused(own, held)
            for reason in self.fusion_check.new_reasons(refused_before):
                self._log_refused(reason)
            for reason in self.fusion_check.new_dropped(dropped_before):
                self._log_refused(reason)
        else:
            self._fused = own

    def origins_learned(self) -> dict:
        """How each other robot's origin in the fused map was learned, ``{robot: how}``
        (paper 2.2.1's three ways, :func:`how_learned`), named by the anchor
        :func:`fuse_all` ties its map in with (its choice among several depends on
        spreads in the partial fusions, which the incremental fusion never builds: the
        batch is run here, once per report). Without exact fusion every origin in the
        own map came from a sighting."""
        own = self.own_map()
        if not self.config.compass:
            return origins_learned_se2(self, own)
        if self.config.fusion != "exact":
            return {
                -e: "sight"
                for e, k in zip(own.ids.tolist(), own.kinds.tolist())
                if k == entries.ORIGIN and e != entries.origin_id(self.id)
            }
        _, anchors = fuse_all(
            own, renamed_maps(self.map_matcher, [h.map for h in self.held.values()])
        )
        learned = {}
        for rid, anchor in anchors.items():
            direct = self.held[rid].via == rid
            how = how_learned(anchor, own)
            # A map that only ever came through a third robot was learned by relay,
            # whatever point tied it in.
            learned[rid] = how if direct or how == "relay" else "relay"
        return learned

    # ------------------------------------------------------------------ turn
    def take_turn(
        self,
        round_: int,
        detections,
        neighbours,
        peers: Peers | None = None,
        previous_applied: bool = True,
        previous_bumped: bool = False,
    ):
        """Run one turn; returns the motion command ``(kind, amount)``.

        ``previous_applied`` False says the testbed did not carry out our previous command
        (we answered after its timeout): the robot did not move, so that prediction is
        undone first. ``previous_bumped`` says the bump sensor fired: our previous move
        was stopped by contact somewhere along it, so its prediction is replaced by one
        with the travelled distance unknown in [0, f] (:meth:`_replace_blocked_move`).

        Inputs are checked first (:mod:`maslam_robot.validate`): a bad round, or
        detections or neighbours that are not lists, refuse the whole turn
        (:class:`validate.InputError`, nothing changed but ``stats.rejected``); a bad
        detection or neighbour entry is dropped and counted, and the turn goes on
        exactly as if it had not been sent.
        """
        try:
            round_ = validate.turn_round(round_, self.round)
            reach = self.config.sensor_range + validate.RANGE_SIGMAS * self.config.sensor_sigma
            detections, bad = validate.detections(
                detections, self.id, reach, self._known_kinds(), self.associator is not None
            )
            neighbours, bad_nb = validate.neighbours(neighbours, self.id)
        except validate.InputError as exc:
            self.reject(f"turn {round_!r}: {exc}")
            raise
        for reason in bad + bad_nb:
            self.reject(f"turn {round_}: {reason}")
        self.round = round_
        self.neighbours = neighbours
        self._settle_previous(previous_applied, previous_bumped)
        sightings = self._sense(detections)
        # The own map changed: a fused map cached since (e.g. published after our last
        # turn) is stale; replies that change nothing keep the one built in this turn.
        self.invalidate_fused()
        if self.config.fusion != "none" and peers is not None:
            self.exchange.talk(peers, sightings)
        # No invalidation here: every change in the exchange (a held map replaced, a
        # clone for a requester, a naive fusion) invalidated the fused map already, so
        # one the last reply's coverage built is this turn's (the same inputs, bit for bit).
        self._match_between_robots()
        if self.config.fusion == "exact" and self.held:
            # Fuse (and so check, fusion_check) the held maps at this point of every turn
            # in both run modes: the node also fuses to publish, so without it a scripted
            # robot in-process would check only the versions fused for its report.
            self.fused_map()
        self._add_own_view()
        kind, amount = self._decide()
        self._predict(kind, amount)
        return kind, amount

    def _sense(self, detections):
        """EKF update with this turn's (checked) detections; returns
        {robot_id: (sighting round, first sight)}."""
        cfg = self.config
        R = measurement_covariance(cfg.sensor_model, cfg.sensor_sigma, cfg.sensor_sigma_bearing)
        ids, kinds, zs, Rs, shapes = [], [], [], [], []
        sightings = {}
        self.last_nis = []
        self.last_nis_batch = None
        self.robots_in_view = []  # (robot id, offset): obstacles for this turn's move
        anonymous = []  # hidden ids: landmark detections without one
        self._robot_offset_covs = {}
        for d in detections:
            z = np.array([float(d.dx), float(d.dy)])
            if cfg.sensor_model != DXDY_WORLD:
                z = measurement_from_wire(cfg.sensor_model, z)[0]
            if int(d.kind) == entries.DETECTED_ROBOT:
                other = int(d.id)
                self.robots_in_view.append((other, self._offset_in_own(other, z, R)))
                if self.config.fusion == "none" or other not in self.neighbours:
                    # out of radio range (a sensor that reaches farther than the radio) it
                    # cannot be asked to clone its position this round: such a sighting
                    # would tie nothing, and first contact waits until it is in range
                    continue
                first = other not in self.seen_robots
                due = (
                    self.round - self.last_sighting.get(other, -(10**9))
                    >= self.config.sighting_interval
                ) or other in self.unanswered_sightings
                if first or due:
                    sid = entries.sighting_id(other, self.round, self.id)
                    ids.append(sid)
                    kinds.append(entries.SIGHTING)
                    zs.append(z)
                    Rs.append(R)
                    shapes.append((float(d.radius), 0.0, 0.0))
                    sightings[other] = (self.round, first)
                    self.last_sighting[other] = self.round
                    self.seen_robots.add(other)
                continue
            if self.associator is not None and int(d.id) == 0:
                anonymous.append(d)
                continue
            ids.append(int(d.id))
            kinds.append(entries.UNIQUE_LANDMARK if bool(d.unique) else entries.LANDMARK)
            zs.append(z)
            Rs.append(R)
            shapes.append((float(d.radius), float(d.half_extent_x), float(d.half_extent_y)))
        n_known = len(ids)
        decisions = self._associate(anonymous, ids, kinds, zs, Rs, shapes, R)
        own_only = None
        if self.associator is not None and self.config.tentative_update == TENTATIVE_OWN:
            paired = [d for d in decisions if d.how in (MATCHED, NEW)]
            own_only = [False] * n_known + [self.associator.own_update(d) for d in paired]
        if ids:
            before = self.ekf.gated_out
            self.ekf.observe(
                ids, kinds, np.array(zs), np.array(Rs), np.array(shapes), own_only=own_only
            )
            self.stats.gated_out += self.ekf.gated_out - before
            self.stats.updates += 1
            self.last_nis = [float(v) for v in self.ekf.last_nis]
            self.nis.extend(self.last_nis)
            if self.last_nis:
                # The batch's detections share our position error: their d^2 are
                # correlated, and only the joint nu^T S^-1 nu is chi-square (2 k dof).
                self.last_nis_batch = nees(self.ekf.last_innovation, self.ekf.last_S)
            for e, k in zip(ids, kinds):
                if entries.is_landmark_kind(k):
                    self.landmarks_own.add(e)
        if self.associator is not None:
            self._book_tracks(anonymous, decisions)
        return sightings

    def _match_between_robots(self) -> None:
        """Hidden ids: match the held maps' landmarks to ours in the fused map, once a
        turn at this point (so every run mode matches at the same moments), fusing
        again after each pass that matched (:mod:`maslam_robot.map_matching`)."""
        matcher, a = self.map_matcher, self.associator
        if matcher is None or a is None or not self.held:
            return
        held = [h.map for h in self.held.values()]

        def confirmed(e):
            t = a.tracks.get(int(e))
            return t is not None and t.confirmed

        for _ in range(MAX_PASSES):
            if not matcher.match(self.fused_map(), self.own_map(), held, confirmed, self.round):
                return
            self.invalidate_fused()

    def _associate(self, anonymous, ids, kinds, zs, Rs, shapes, R) -> list:
        """Hidden ids: pair this turn's id-less detections with the own landmarks
        (:mod:`maslam_robot.association`) and append the paired and new ones to the
        batch (``ids``, ...); returns the decisions, one per detection."""
        if self.associator is None or not anonymous:
            return []
        z = np.array([[float(d.dx), float(d.dy)] for d in anonymous])
        model = self.config.sensor_model
        if model != DXDY_WORLD:
            z = measurement_from_wire(model, z)  # the model's space, as the filter's
        shape = np.array(
            [[float(d.radius), float(d.half_extent_x), float(d.half_extent_y)] for d in anonymous]
        )
        # the false detections spread over what the sensor sees: the last own view's
        # area (the disc less what known obstacles may hide: at most the true area, so
        # the density at least the true one), the whole disc before the first view
        visible = self._view_area or math.pi * self.config.sensor_range**2
        decisions = self.associator.associate(
            self.ekf, z, shape, R, self.round, model, visible_area=visible
        )
        for d, decision, zi, si in zip(anonymous, decisions, z, shape):
            self.association_log.append(
                [self.round, float(d.dx), float(d.dy), decision.how, decision.entry_id]
            )
            if decision.how in (MATCHED, NEW):
                ids.append(decision.entry_id)
                kinds.append(entries.LANDMARK)
                zs.append(zi)
                Rs.append(R)
                shapes.append(tuple(si))
            else:
                self.stats.gated_out += 1  # left unpaired by joint compatibility
        return decisions

    def _book_tracks(self, anonymous, decisions) -> None:
        """After the update: count the hits, keep each landmark's mean measured size, and
        marginalise out the tentative landmarks not detected in this turn."""
        a = self.associator
        assert a is not None
        shapes = [
            (float(d.radius), float(d.half_extent_x), float(d.half_extent_y)) for d in anonymous
        ]
        a.record(decisions, shapes, self.round)
        for decision, shape in zip(decisions, shapes):
            i = self.ekf.index(decision.entry_id) if decision.how in (MATCHED, NEW) else None
            if i is not None:
                self.ekf.shapes[i] = a.mean_shape(decision.entry_id, shape)
        due = a.due_to_expire(self.round)
        if due:
            self.ekf.drop_entries([self.ekf.index(e) for e in due])
            a.expire(due, self.round)
            self.landmarks_own.difference_update(due)

    def _offset_in_own(self, other: int, z, R) -> np.ndarray:
        """A robot seen at ``z`` (the sensor model's space): its offset from us in our
        frame's axes, and (kept for :meth:`_robot_offset_cov`) that offset's covariance,
        the sensor's and our heading's, linearised."""
        if self.config.sensor_model == DXDY_WORLD:
            return z
        e = self.ekf
        pose = np.array([0.0, 0.0, e.x[2]])
        p, G_pose, G_z = inverse_measurements(self.config.sensor_model, pose, z)
        g_phi = G_pose[0, :, 2]
        self._robot_offset_covs[other] = G_z[0] @ R @ G_z[0].T + e.P[2, 2] * np.outer(g_phi, g_phi)
        return p[0]

    def _robot_offset_cov(self, other: int) -> np.ndarray:
        """Covariance of the offset :meth:`_offset_in_own` gave for robot ``other``."""
        if self.config.sensor_model == DXDY_WORLD:
            return self.config.sensor_sigma**2 * np.eye(2)
        return self._robot_offset_covs[other]

    def _obstacles(self, M: GaussianMap):
        """Known obstacles of map M: (point, radius, half_extent) and 2x2 covariances."""
        assert M.shapes is not None  # __post_init__ made it an array
        blocks = M.entry_blocks()  # (the marginals: a lazy fused map forms no full P)
        kinds = np.asarray(M.kinds)
        rows = np.flatnonzero((kinds == entries.LANDMARK) | (kinds == entries.UNIQUE_LANDMARK))
        # picked rows are copies: each obstacle's point and half extent its own 2-vector
        points = M.x[entries.POSE_DIM :].reshape(-1, entries.POINT_DIM)[rows]
        shapes = np.asarray(M.shapes, dtype=float)[rows]
        obstacles = list(zip(points, shapes[:, 0].tolist(), shapes[:, 1:3].copy()))
        return obstacles, (np.array(blocks[rows]) if len(rows) else np.zeros((0, 2, 2)))

    def _add_own_view(self):
        """Seen area this turn (paper 3.4): sensor disc minus what known obstacles,
        grown by their uncertainty, may hide."""
        if not self.config.explores:
            return  # scripted robots do not explore; skip the geometry
        M = self.fused_map()
        obstacles, covs = self._obstacles(M)
        sigmas = position_sigma(covs).tolist()  # elementwise: each block's own value
        A = self.arena_frame
        if A.turned:  # the walls are a rectangle in A: see there, and turn back
            area = A.geometry_out(
                seen_area(
                    A.points_in(M.x[:2]),
                    self.config.sensor_range,
                    A.obstacles_in(obstacles),
                    sigmas,
                    bounds=self.config.arena_in_own,
                )
            )
        else:
            area = seen_area(
                M.x[:2],
                self.config.sensor_range,
                obstacles,
                sigmas,
                bounds=self.config.arena_in_own,
            )
        self.coverage.add_view(self.id, area)
        self._view_area = float(area.area)

    def _log_refused(self, reason: str) -> None:
        """A fusion the check refused (counted there, as ``fusion_refused``): logged only."""
        if self.on_reject is not None:
            self.on_reject(reason)

    def reject(self, reason: str) -> None:
        """Count and log an input refused (it changes nothing else)."""
        self.stats.rejected += 1
        if len(self.stats.rejected_reasons) < 100:
            self.stats.rejected_reasons.append(reason)
        if self.on_reject is not None:
            self.on_reject(reason)

    def check_kinds(self, M):
        """InputError if map M gives an entry another kind than the own or a held map."""
        conflicts = validate.kind_conflicts(M, self._known_kinds(skip_robot=int(M.robot_id)))
        if conflicts:
            raise validate.InputError(
                f"map of robot {M.robot_id} gives entries {conflicts[:5]} another kind than known"
            )

    def _known_kinds(self, skip_robot=None) -> dict:
        """{entry id: kind} of the own map and the held maps (but ``skip_robot``'s)."""
        return validate.known_kinds(
            [(self.ekf.ids, self.ekf.kinds)]
            + [(h.map.ids, h.map.kinds) for r, h in self.exchange.held.items() if r != skip_robot]
        )

    # ------------------------------------------------------------------ exchange
    def receive(self, sender: int, reply: MapReply) -> None:
        """Take another robot's reply in (:meth:`MapExchange.receive`), its coverage
        merged at once in either sharing mode (one reply: nothing to wait for)."""
        self.exchange.receive(sender, reply)
        self.exchange.merge_pending_coverage()

    def handle_request(self, request: MapRequest) -> MapReply:
        """Answer another robot's map request (:meth:`MapExchange.answer`)."""
        return self.exchange.answer(request)

    # ------------------------------------------------------------------ control
    def end_of_run(self, previous_applied: bool = True, previous_bumped: bool = False):
        """The run is over: settle the last command as the testbed reports it."""
        self._settle_previous(previous_applied, previous_bumped)

    def _settle_previous(self, applied: bool, bumped: bool) -> None:
        """What became of our last command: carried out (the prediction stands), not
        carried out (undone) or stopped by contact (replaced)."""
        snap = self._before_predict
        if not applied:
            self._undo_prediction()
        elif bumped:
            self._replace_blocked_move()
        elif snap is not None and snap[3] == MOVE and snap[4] > 0.0:
            self._in_contact = None  # a move that was not stopped: free again
        self._before_predict = None

    def _restore_pose_rows(self, snap):
        """Put back the pose rows/cols of ``P`` and the pose from before the last
        prediction. Returns the sighting clones taken since (see below) for
        :meth:`_reclone` once the pose is predicted again, or None (nothing changed)
        when anything else was added.

        Between our turns the state only grows by clones of our position (a robot that
        sees us asks for one, :mod:`maslam_robot.exchange`). We have not moved since,
        so each clone is exactly where the pose is now, whatever the testbed made of
        the command: drop them (marginalising a copy loses nothing), restore, and
        clone them again from the corrected pose."""
        x3, rows = snap[0], snap[1]
        m_before = (rows.shape[1] - entries.POSE_DIM) // entries.POINT_DIM
        added = list(zip(self.ekf.ids[m_before:].tolist(), self.ekf.kinds[m_before:].tolist()))
        if not all(
            k == entries.SIGHTING and entries.sighting_robot(e) == self.id for e, k in added
        ):
            return None
        clones = self.ekf.drop_entries_from(m_before)
        self.ekf.forget_last_prediction()
        self.ekf.x[:3] = x3
        self.ekf.P[:3, :] = rows
        self.ekf.P[:, :3] = rows.T
        return clones

    def _reclone(self, clones) -> None:
        """Clone our position again under the ids :meth:`_restore_pose_rows` dropped."""
        for e, k, shape in zip(*clones):
            self.ekf.clone_position(int(e), int(k), shape)
        self.stats.clones_redone += len(clones[0])

    def _replace_blocked_move(self) -> None:
        """The bump sensor fired: the last MOVE f stopped at contact somewhere along it
        (the testbed never says where). Its prediction is redone from the prior
        (:meth:`_repredict_blocked`); sighting clones taken since are re-taken from the
        new pose. Any other entry added since makes that impossible exactly: counted
        as ``bumps_kept``."""
        snap = self._before_predict
        self.stats.bumps += 1
        if snap is None or snap[3] != MOVE:
            return
        clones = self._restore_pose_rows(snap)
        if clones is None:
            self.stats.bumps_kept += 1
            return
        self._repredict_blocked(snap)
        self._reclone(clones)
        self.path_in_own[-1] = self.ekf.x[:3].copy()
        self.invalidate_fused()

    def _repredict_blocked(self, snap) -> None:
        """Predict a blocked move again, from the restored prior, by what explains the
        bump, first that applies:

        1. pinned against what the last bump already left it touching (known, found
           again at distance 0 by :meth:`_contact_candidate`, or unknown and pushed
           again along the same heading), with no robot in view within reach: no
           travel, and nothing learned (the same contact again is no new evidence);
        2. the own map or a robot seen in that turn explains it: the posterior of the
           pose and the obstacles within reach given the bump, by the sampled model of
           :mod:`maslam_robot.contact` (:meth:`_sampled_contact`);
        3. nothing known explains it: the travel D ~ U[0, f], mean f / 2, second moment
           f^2 / 3, through the exact moments of a move (heading error included).
        """
        f = float(snap[4])
        reach = self._move_reach(f)
        robot_near = any(
            math.hypot(*z) - 2.0 * self.config.robot_radius <= reach
            for _, z in self.robots_in_view
        )
        if not robot_near:  # robots move: pinned only against what stays
            hit = self._contact_candidate(snap[0], snap[1][:2, :2], f)
            # Found again touching what the last bump left us against, or pushed again
            # along the same heading into what stopped the last move, not mapped and not
            # a robot in view: a static obstacle, still there.
            touching = hit is not None and hit[1][2] == 0.0 and self._in_contact == hit[0]
            if touching or (hit is None and self._in_contact == UNKNOWN_CONTACT):
                self.stats.bumps_stuck += 1
                return
        self._in_contact = None
        if self._sampled_contact(f, int(snap[5])):
            return
        self.stats.contacts_unexplained += 1
        self._in_contact = UNKNOWN_CONTACT
        self.ekf.predict_travel(0.5 * f, f * f / 3.0)

    def _sampled_contact(self, f: float, round_: int) -> bool:
        """Condition the restored prior on the bump by the sampled model of
        :mod:`maslam_robot.contact`, over the pose and the known obstacles within reach
        (at most ``CONTACT_CANDIDATES``, nearest first), the arena walls and the robots
        seen in the turn of the move (their sighting entries, or their measured
        offsets). False
        (nothing changed) when too few of its samples bump (``BlockedMove.kept``): the
        own map does not explain the bump."""
        e, cfg = self.ekf, self.config
        p = e.x[:2]
        P_xy = e.P[:2, :2]
        reach = self._move_reach(f) + 3.0 * float(position_sigma(P_xy))
        near = []
        for i in self._landmark_entries():
            sl = entries.entry_slice(i)
            r, hx, hy = (float(v) for v in e.shapes[i])
            half = np.array([hx, hy])
            gap = point_segment_distance(p, e.x[sl] - half, e.x[sl] + half) - r - cfg.robot_radius
            if gap <= reach + 3.0 * float(position_sigma(e.P[sl, sl])):
                near.append((gap, i))
        near = sorted(near)[:CONTACT_CANDIDATES]
        idx = [i for _, i in near]
        # A robot in view whose sighting we added in that turn is that entry: its
        # measurement is in the state already, and drawing its noise afresh would use
        # it twice. The others are discs at their measured offsets.
        robots_apart = []
        for other, z in self.robots_in_view:
            i = e.index(entries.sighting_id(other, round_, self.id))
            if i is None:
                robots_apart.append((z, self._robot_offset_cov(other)))
            else:
                idx.append(i)
        cols = np.concatenate(
            [np.arange(entries.POSE_DIM)] + [entries.entry_columns(i) for i in idx]
        ).astype(np.int64)
        rng = np.random.default_rng([self.id, round_, 0xB0])
        mean_s, cov_s = e.x[cols], e.P[np.ix_(cols, cols)]
        half_extents = np.array([e.shapes[i][1:] for i in idx], dtype=float).reshape(len(idx), 2)
        A = self.arena_frame
        if A.turned:  # the walls are a rectangle in A: sample there
            mean_s, cov_s = A.state_in(mean_s, cov_s, len(idx))
            half_extents = A.points_in(half_extents)
            robots_apart = [(A.points_in(z), A.covs_in(R)) for z, R in robots_apart]
        bm = blocked_move(
            mean_s,
            cov_s,
            [float(e.shapes[i][0]) for i in idx],
            half_extents,
            cfg.robot_radius,
            f,
            cfg.motion.forward,
            cfg.arena_in_own,
            rng,
            floor=CONTACT_SIGMA,
            robots=robots_apart,
        )
        if A.turned:
            bm = A.blocked_move_out(bm, len(idx))
        if not bm.explained:
            return False
        apply_blocked_move(e.x, e.P, cols, bm)
        e.x[2] = wrap_angle(float(e.x[2]))
        j = int(np.argmax(bm.first))  # what most samples ran into: what we now touch
        k = len(idx)
        if j >= k + 4 or (j < k and int(e.kinds[idx[j]]) == entries.SIGHTING):
            self.stats.bumps_robot += 1  # a robot: it moves, so nothing stays touched
        else:
            self._in_contact = ("entry", int(e.ids[idx[j]])) if j < k else ("wall", j - k)
        self.stats.contacts_used += 1
        return True

    def _move_reach(self, f: float) -> float:
        """The longest a commanded move of ``f`` travels, at 3 sigma of its noise."""
        return f * (1.0 + 3.0 * self.config.motion.forward)

    def _landmark_entries(self) -> list:
        """Indices of the own EKF's landmark entries, in state order: the obstacles the
        contact search numbers (``first_contact``'s obstacle index i is entry
        ``_landmark_entries()[i]``)."""
        return [i for i, k in enumerate(self.ekf.kinds.tolist()) if entries.is_landmark_kind(k)]

    def _contact_candidate(self, prior_pose, P_prior_xy, f: float):
        """What the own map says stopped a move of ``f`` from ``prior_pose``: the first
        known obstacle or arena wall along the heading, searched with the robot's disc
        grown by 3 sigma of its position and each obstacle by 3 sigma of its own (a
        robot pinned against a post its estimate puts a little aside is still explained
        by that post), within reach of the move. Returns ``(key, hit)`` with ``key`` =
        ("wall", w) or ("entry", id) and ``hit`` = :func:`safety.first_contact`'s answer,
        or None (another robot, an obstacle not yet mapped)."""
        e, cfg = self.ekf, self.config
        grown, ids = [], []
        for i in self._landmark_entries():
            r, hx, hy = e.shapes[i]
            sl = entries.entry_slice(i)
            sigma = float(position_sigma(e.P[sl, sl]))
            grown.append((e.x[sl].copy(), float(r) + 3.0 * sigma, np.array([hx, hy])))
            ids.append(int(e.ids[i]))
        grow = 3.0 * float(position_sigma(P_prior_xy))
        heading = float(prior_pose[2])
        A = self.arena_frame
        if A.turned:  # the walls are a rectangle in A; the distances do not turn
            hit = first_contact(
                A.points_in(prior_pose[:2]),
                heading - A.beta,
                cfg.robot_radius + grow,
                A.obstacles_in(grown),
                cfg.arena_in_own,
            )
        else:
            hit = first_contact(
                prior_pose[:2], heading, cfg.robot_radius + grow, grown, cfg.arena_in_own
            )
        u = np.array([np.cos(heading), np.sin(heading)])
        along = math.sqrt(max(float(u @ P_prior_xy @ u), 0.0))
        reach = self._move_reach(f) + 3.0 * along
        if hit is None or hit[2] > reach:
            return None
        key = ("wall", hit[1]) if hit[0] == "wall" else ("entry", ids[hit[1]])
        return key, hit

    def _undo_prediction(self):
        """The testbed did not carry out our last command: restore the pose block (and
        re-issue a scripted command); sighting clones taken since from the predicted pose
        are re-taken from the restored one. Any other entry added since makes that
        impossible exactly; then it is counted and kept."""
        snap = self._before_predict
        self._before_predict = None
        if snap is None:
            return
        clones = self._restore_pose_rows(snap)
        if clones is None:
            self.stats.unapplied_kept += 1
            return
        self._reclone(clones)
        self._command_index = snap[2]
        self.path_in_own.pop()
        self.stats.unapplied_undone += 1
        self.invalidate_fused()

    def _decide(self):
        self._command_index_before = self._command_index
        command = self.gather.command()  # None unless a task is known
        if command is not None:
            return command
        cmds = self.config.commands
        if cmds is not None:
            if not cmds:
                return NONE, 0.0
            if self._command_index >= len(cmds):
                if not self.config.repeat:
                    return NONE, 0.0
                self._command_index = 0
            kind, amount = cmds[self._command_index]
            self._command_index += 1
            return self._made_safe(int(kind), float(amount))
        if self.config.route is not None:
            # closed loop on our own estimate (not the fused one: the route is ours)
            kind, amount, self._command_index = route_command(
                self.ekf.x[:3].tolist(),
                self.config.route,
                self._command_index,
                self.config.repeat,
                RouteOptions(step=self.config.route_step),
            )
            return self._made_safe(int(kind), float(amount))
        return self._explore()

    def _safety_view(self, step: float):
        """The fused map, the obstacles we know with their covariances (robots seen this
        turn among them, uncertain by our position and the sensor) and the pose covariance
        grown by what the heading's uncertainty does over a move of ``step`` m."""
        M = self.fused_map()
        obstacles, covs = self._obstacles(M)
        pose_cov = M.pose_block()
        for other, z in self.robots_in_view:
            obstacles.append((M.x[:2] + z, self.config.robot_radius, np.zeros(2)))
            covs = np.concatenate([covs, (pose_cov[:2, :2] + self._robot_offset_cov(other))[None]])
        P_pose = pose_cov.copy()
        P_pose[:2, :2] += step**2 * max(P_pose[2, 2], 0.0) * np.eye(2)
        return M, obstacles, covs, P_pose

    def longest_safe_move(self, pose, obstacles, obstacle_sigmas, pose_sigma: float) -> float:
        """Longest MOVE along the pose's heading that exploration's safety test accepts,
        every std (obstacles', the pose's, the overshoot's) scaled by ``safety_sigmas``."""
        cfg = self.config
        k = cfg.safety_sigmas
        return max_safe_distance(
            pose, cfg.robot_radius, k * cfg.motion.forward, obstacles,
            k * np.asarray(obstacle_sigmas), cfg.arena_in_own, k * pose_sigma,
        )[0]  # fmt: skip

    def _made_safe(self, kind: int, amount: float) -> tuple:
        """``safe_scripts``: a scripted MOVE longer than exploration's safety check allows
        (the same margins: ``safety_sigmas`` stds of pose, overshoot and obstacles) is cut
        to the longest safe move, or to no move when that is under 1 cm; counted as
        ``moves_refused``. Off (the default), the command is returned as it is."""
        if not self.config.safe_scripts or kind != MOVE or amount <= 0.0:
            return kind, amount
        M, obstacles, covs, P_pose = self._safety_view(amount)
        sigmas = position_sigma(covs) if len(covs) else np.zeros(0)
        longest = self.longest_safe_move(
            M.x[:3], obstacles, sigmas, float(position_sigma(P_pose[:2, :2]))
        )
        if amount <= longest:
            return kind, amount
        self.stats.moves_refused += 1
        # (1 - 1e-9): stay clear of the boundary against round-off, as exploration does
        longest = float(longest) * (1.0 - 1e-9)
        return (MOVE, longest) if longest >= 0.01 else (NONE, 0.0)

    def _explore(self):
        """FindAll (paper 3.4): greedy, safe, prefers its heading, skips covered area.
        With ``meet_for_frames``, first the meeting for the frames (FrameMeeting)."""
        if self.meeting is not None and self.meeting_active:
            command = self.meeting.command()
            if command is not None:
                return command
        # Heading uncertainty becomes lateral position uncertainty over one step.
        M, obstacles, covs, P_pose = self._safety_view(self.config.explore_step)
        A = self.arena_frame
        if A.turned:  # the walls are a rectangle in A; a command is the same in any frame
            return choose_command(
                *A.safety_view_in(M.x[:3], P_pose, obstacles, covs),
                A.geometry_in(self.coverage.union()),
                self.explore_options,
            )
        return choose_command(
            M.x[:3], P_pose, obstacles, covs, self.coverage.planning_view(), self.explore_options
        )

    def _predict(self, kind, amount):
        self.invalidate_fused()  # the fused map holds our pose: it is stale once we move
        # Prediction changes only the pose rows/columns: keep them to undo it, O(n).
        self._before_predict = (
            self.ekf.x[:3].copy(),
            self.ekf.P[:3, :].copy(),
            self._command_index_before,
            kind,
            amount,
            self.round,  # seeds the sampled contact model (same samples wherever settled)
        )
        if kind == MOVE:
            self.ekf.predict_move(amount)
        elif kind == TURN:
            self.ekf.predict_turn(amount)
            if self._in_contact == UNKNOWN_CONTACT and amount != 0.0:
                self._in_contact = None  # an unknown obstacle's side: no longer known ahead
        self.path_in_own.append(self.ekf.x[:3].copy())

    # ------------------------------------------------------------------ report
    def report(self) -> dict:
        fused = self.fused_map()
        learned = self.origins_learned()
        origins = []
        for e, k in zip(fused.ids.tolist(), fused.kinds.tolist()):
            if k == entries.ORIGIN and e != entries.origin_id(self.id):
                origins.append({"of": -e, "how": learned.get(-e, "sight")})
        if not self.config.compass:
            origins = origin_report(self, origins)
        s = self.stats
        landmark_ids = {
            e
            for e, k in zip(fused.ids.tolist(), fused.kinds.tolist())
            if entries.is_landmark_kind(k)
        }
        return {
            "id": self.id,
            "fusion": self.config.fusion,
            "landmarks_own": len(self.landmarks_own),
            "landmarks_received": len(landmark_ids - self.landmarks_own),
            "origins": origins,
            "exchanges": {
                "hard": s.hard,
                "conditional": s.conditional,
                "answered": s.answered,
                "timeouts": s.timeouts,
                "dropped": s.dropped,
                "refused_out_of_range": s.out_of_range,
                "bytes_sent": s.bytes_sent,
                "unapplied_undone": s.unapplied_undone,
                "unapplied_kept": s.unapplied_kept,
                "bytes_received": s.bytes_received,
                **self._coverage_cells_report(),
            },
            "rejected": s.rejected,
            "rejected_reasons": list(s.rejected_reasons),
            "fusion_refused": self.fusion_check.count(),
            "fusion_refused_reasons": self.fusion_check.reasons(),
            "anchors_dropped": self.fusion_check.dropped_count(),
            "anchors_dropped_reasons": self.fusion_check.dropped_reasons(),
            "gated_out": s.gated_out,
            "bumps": s.bumps,
            "bumps_kept": s.bumps_kept,
            "bumps_stuck": s.bumps_stuck,
            "bumps_robot": s.bumps_robot,
            "contacts": {
                "used": s.contacts_used,
                "unexplained": s.contacts_unexplained,
            },
            "lost_peers": sorted(self.lost_peers),
            "coverage_sources": self.coverage.sources(),
            "coverage_area_m2": float(self.coverage.area()),
            # what it believes it has seen (own frame), for pictures
            "coverage_wkt": self.coverage.union().wkt if self.config.explores else "",
            **self._association_report(),
            **({"gather": self.gather.report()} if self.gather.active else {}),
            **({"meeting": self.meeting.report()} if self.meeting and self.meeting_active else {}),
            **({"moves_refused": s.moves_refused} if self.config.safe_scripts else {}),
        }

    def _coverage_cells_report(self) -> dict:
        """``sharing: lean`` (grid coverage): the coverage cells decoded from replies and
        of them the cells its merges added (what was new); nothing with polygons."""
        c = self.coverage
        if not isinstance(c, GridCoverage):
            return {}
        return {
            "coverage_cells_received": c.received_cells,
            "coverage_cells_added": c.received_cells_added,
        }

    def _association_report(self) -> dict:
        """Hidden ids: every decision and expiry, for the testbed's metrics (which alone
        knows the truth); nothing with the oracle's ids."""
        a = self.associator
        if a is None:
            return {}
        return {
            "association": {
                "log": self.association_log,
                "expired": [list(t) for t in a.expired],
                "tentative": a.tentative(),
                "jcbb_nodes": a.nodes,
                "jcbb_capped": a.capped,
                **({"between": self.map_matcher.report()} if self.map_matcher is not None else {}),
            }
        }
