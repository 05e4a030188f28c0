"""The map-exchange protocol between robots (paper 3.3.1), without ROS.

A robot asks a robot in radio range for maps with a :class:`MapRequest`:

- ``hard``: always answered (sent on first sight of the other robot);
- conditional: answered only if the responder holds a map that is *new for the asker*
  (:func:`is_new_for`): one the asker does not hold, holds with fewer entries, or holds
  at a version at least ``resend_interval`` rounds older. The asker says what it holds
  (``have``), so the rule survives lost replies, and a map never goes back to the robot
  that built it.

``sighting_round >= 0`` says "I see you in this round": the responder clones its own
position under :func:`maslam_robot.entries.sighting_id` so both maps share that point.

:class:`MapExchange` is one robot's side of the protocol: it asks its neighbours
(:meth:`MapExchange.talk`), takes replies in (:meth:`MapExchange.receive`, every input
checked by :mod:`maslam_robot.validate`) and answers requests
(:meth:`MapExchange.answer`). It holds the latest copy of every other robot's own map
(``held``, fusion policy ``exact``) and reaches the rest of the robot through its
:class:`~maslam_robot.core.RobotCore`. Peers are anything with a ``request`` method
(:class:`Peers`): ROS service clients in the node, direct calls in-process.

Sharing modes (robot parameter ``sharing``, world option ``sharing``; issue 14):

- ``full`` (default, the paper's): a conditional request is answered with every map new
  for the asker (:func:`is_new_for`), a hard or sighting request with every map; each
  reply's coverage is merged as it arrives, moved by the fused map of that moment.
- ``lean`` (for many robots; results differ): a map goes only to an asker that lacks it
  or holds it at least ``resend_interval`` rounds older (``relay_interval`` for a map the
  responder relays, not its own, when set: :func:`is_stale_for`; a
  sighting request also gets the responder's own map, which holds the new clone); a
  map that only grew waits for that, unless it holds the sighting that ties a map the
  reply carries to the asker's, and the asker's copy is from before that sighting
  (:func:`with_anchor_holders`). The coverage is grid cells
  (:class:`~maslam_robot.coverage_grid.GridCoverage`); the coverage of a turn's replies
  is kept until the last reply and merged in one step per source
  (:meth:`~maslam_robot.coverage_grid.GridCoverage.merge_received_together`), every
  piece moved by the one fused map of that point of the turn, so the fused map is built
  once per turn instead of after every reply that replaced a held map. Pieces whose
  source is out of radio range (relayed) are held back and merged every
  ``resend_interval`` rounds.

  With ``relay_hops`` H > 0 (lean only) a robot's map and coverage reach robots at most
  H replies away: each robot counts, for every other robot, the fewest hops its map or
  coverage took to reach it (one more than the responder says in ``MapReply.hops``; 1
  for the responder's own), and relays a map or a source's coverage only while that
  count is below H (:meth:`MapExchange.within_hops`). A robot then holds the maps of the
  robots within H hops of it in the graph of who has talked to whom so far, not the
  whole team's: its turn costs what its neighbourhood holds (issue 14).

The ROS adapter (``maslam_robot.ros``) turns these into ``maslam_msgs_py/srv/GetMap``.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Dict, List, Optional, Protocol, Set, Tuple

import numpy as np

from . import entries, validate
from .coverage_grid import GridCoverage, raise_views, views_by_source
from .coverage import PackedPieces
from .fusion import GaussianMap, fuse
from .fusion_nocompass import fuse_pair_se2

if TYPE_CHECKING:  # the core owns the exchange; imported for types only
    from .core import RobotCore


SHARING_MODES = ("full", "lean")


@dataclass
class MapRequest:
    requester_id: int
    hard: bool = False
    sighting_round: int = -1
    have: Dict[int, Tuple[int, int]] = field(default_factory=dict)  # robot -> (version, entries)
    coverage_since: int = -1  # responder's coverage version the requester holds
    gather: str = ""  # the requester's gathering state (gather_robot.py); "" without a task
    # sharing lean: {source: the newest of its coverage views the requester holds}
    coverage_views: Dict[int, int] = field(default_factory=dict)


@dataclass
class MapReply:
    answered: bool
    reason: str = ""
    maps: List[GaussianMap] = field(default_factory=list)  # responder's own first
    coverage: Optional[PackedPieces] = None  # wire format, responder's frame
    coverage_version: int = -1
    gather: str = ""  # the responder's gathering state (gather_robot.py); "" without a task
    # relay_hops > 0: {robot: the hops its map and coverage took to reach the responder}
    # for every robot of the reply (the responder's own: 0); else empty
    hops: Dict[int, int] = field(default_factory=dict)

    def payload_bytes(self) -> int:
        cov = 0
        if self.coverage is not None:
            c = self.coverage
            cov = (
                8
                * (
                    len(c.coords)
                    + len(c.ring_offsets)
                    + len(c.polygon_offsets)
                    + len(c.source_ids)
                    + len(c.source_views)
                )
                + 8
            )
        hops = 16 * len(self.hops)
        return 8 + cov + hops + sum(M.payload_bytes() for M in self.maps)


class Peers(Protocol):
    """The robots in radio range, as the exchange reaches them."""

    def request(self, target: int, request: MapRequest) -> Optional[MapReply]:
        """``target``'s reply, or None when it did not answer in time."""
        ...


def request_all(peers: Peers, asked: List[Tuple[int, MapRequest]]) -> List[Optional[MapReply]]:
    """The replies to ``asked`` ``[(target, request), ...]``, in that order: the peers'
    own ``request_all`` when they have one (sent at once, as the node's are), else one
    :meth:`Peers.request` after another (direct calls in-process: the responders' states
    do not depend on the order, nothing of the asker changes before all have replied)."""
    many = getattr(peers, "request_all", None)
    if many is not None:
        return list(many(asked))
    return [peers.request(target, request) for target, request in asked]


_ATOMIC = (int, float, bool, str, bytes, type(None), np.generic)


def wire_copy(message):
    """A copy of a request or reply (or any of their fields) that shares no mutable
    object with it, as a message off the wire shares none with what was sent: what
    ``copy.deepcopy`` gives (arrays keep their memory layout; a map leaves its kept
    index behind, as its pickle does), walked field by field instead of object by
    object, so the in-process peers copy a reply's maps in a few array copies."""
    if isinstance(message, _ATOMIC):
        return message
    if isinstance(message, np.ndarray):
        return message.copy(order="K")
    if type(message) is list:
        return [wire_copy(v) for v in message]
    if type(message) is tuple:
        return tuple(wire_copy(v) for v in message)
    if type(message) is dict and all(isinstance(k, _ATOMIC) for k in message):
        return {k: wire_copy(v) for k, v in message.items()}
    if dataclasses.is_dataclass(message) and not isinstance(message, type):
        out = copy.copy(message)  # its class, its __dict__ (a map's without the index)
        for name, value in vars(out).items():
            vars(out)[name] = wire_copy(value)
        return out
    return copy.deepcopy(message)


@dataclass
class HeldMap:
    map: GaussianMap
    via: int  # robot that sent it to us (== map.robot_id when direct)


def is_new_for(M: GaussianMap, have: dict, resend_interval: int) -> bool:
    """Conditional-request rule: does the asker need this map?"""
    held = have.get(int(M.robot_id))
    if held is None:
        return True
    version, count = held
    return M.m > count or M.version - version >= resend_interval


def is_stale_for(M: GaussianMap, have: dict, resend_interval: int) -> bool:
    """``sharing: lean``'s rule: the asker lacks this map, or holds it at least
    ``resend_interval`` rounds older (a map that only grew waits for that)."""
    held = have.get(int(M.robot_id))
    return held is None or M.version - held[0] >= resend_interval


def with_anchor_holders(maps: list, candidates: list, have: dict, requester: int) -> list:
    """``sharing: lean``: ``maps`` (a reply's, in ``candidates``' order) and, for every
    sighting in one of them, the map of the sighting's other robot when the asker holds
    that map from before the sighting's round (so without the point that ties the two):
    without it a relayed map waits up to ``resend_interval`` rounds for a fresh copy of
    the map that anchors it. Repeated for the maps added; in ``candidates``' order."""
    by_robot = {int(M.robot_id): M for M in candidates}
    chosen = {int(M.robot_id) for M in maps}
    todo = list(maps)
    while todo:
        M = todo.pop()
        for e in M.ids[M.kinds == entries.SIGHTING].tolist():
            r, round_, observer = entries.sighting_parts(e)
            other = observer if r == M.robot_id else r
            H = by_robot.get(other)
            held = have.get(other)
            if H is None or other in chosen or other == requester or held is None:
                continue  # (not held at all: is_stale_for sends it anyway)
            if held[0] < round_ and bool(np.any(H.ids == e)):
                chosen.add(other)
                todo.append(H)
    return [M for M in candidates if int(M.robot_id) in chosen]


class MapExchange:
    """One robot's side of the exchange protocol (see the module docstring)."""

    def __init__(self, robot: "RobotCore"):
        self.robot = robot
        self.held: Dict[int, HeldMap] = {}  # robot_id -> latest own map of that robot
        self.lost_peers: Set[int] = set()
        config = robot.config
        self._drop_rng = np.random.default_rng([int(config.drop_seed), robot.id])
        self.lean = config.sharing == "lean"
        # sharing lean: this turn's replies with coverage, merged after the last one
        self._coverage_pending: List[Tuple[int, MapReply]] = []
        # sharing lean: the views of this turn's replies with coverage, not merged yet,
        # told in the turn's later requests as held (coverage_grid.py, "Views")
        self._views_this_turn: Dict[int, int] = {}
        self._coverage_kept: Set[int] = set()  # senders whose last coverage was kept
        # relay_hops > 0: {robot: the fewest hops its map or coverage took to reach us}
        self.hops: Dict[int, int] = {}
        self.forgotten = 0  # relay_memory: held maps dropped for their age

    def have(self) -> dict:
        """What we hold, as a request says it: ``{robot: (version, entries)}``."""
        if self.robot.config.fusion == "exact":
            return {rid: (h.map.version, h.map.m) for rid, h in self.held.items()}
        return {}

    # ------------------------------------------------------------ asking
    def talk(self, peers: Peers, sightings: dict) -> None:
        """Ask every neighbour (hard on first sight, else conditional); take replies in.

        ``sightings``: ``{robot: (round, first sight)}`` of this turn's sightings.

        One after another (the default, the paper's): each request says what we hold
        after the replies before it. With ``concurrent_exchange`` every request is made
        from what we held at the start of the exchange and all are sent at once
        (:func:`request_all`: the node's peers send them concurrently); the replies are
        then taken in in the neighbours' order, so the result does not depend on which
        reply arrived first, and the in-process and DDS modes still agree."""
        robot = self.robot
        self.forget_old_maps()
        others = [other for other in robot.neighbours if other != robot.id]
        self._views_this_turn = {}
        if robot.config.concurrent_exchange:
            asked = [(other, self._request(other, sightings)) for other in others]
            for (other, _), reply in zip(asked, request_all(peers, asked)):
                self._take(other, reply, sightings)
        else:
            for other in others:
                reply = peers.request(other, self._request(other, sightings))
                self._take(other, reply, sightings)
        self.merge_pending_coverage()

    def merge_pending_coverage(self) -> None:
        """``sharing: lean``: merge the coverage of the replies taken in since the last
        call, all moved by the fused map as it is now (built once, after every held map
        of the turn was replaced); a sender whose origin is not in it yet is left for a
        later exchange (its received version too), as in :meth:`_receive_coverage`.
        Only the pieces of sources in radio range are merged at once; the others wait
        for a round that is a multiple of ``resend_interval``."""
        pending, self._coverage_pending = self._coverage_pending, []
        robot = self.robot
        received = []
        for sender, reply in pending:
            moved = self._moved_pieces(sender, reply)
            if moved is None:
                self._coverage_kept.discard(sender)
            else:
                self._coverage_kept.add(sender)
                assert reply.coverage is not None  # (only replies with coverage wait here)
                if isinstance(robot.coverage, GridCoverage):  # kept: merged now or held back
                    robot.coverage.note_views(reply.coverage)
                received.append((sender, reply.coverage_version, moved))
        # The pieces of robots out of radio range (relayed: seen elsewhere, or earlier)
        # are merged every resend_interval rounds, those of the neighbours every turn.
        every = max(1, int(robot.config.resend_interval))
        now = None if robot.round % every == 0 else set(robot.neighbours)
        robot.coverage.merge_received_together(received, now)

    def _request(self, other: int, sightings: dict) -> MapRequest:
        robot, stats = self.robot, self.robot.stats
        sight = sightings.get(other)
        hard = bool(sight and sight[1])
        if hard:
            stats.hard += 1
        else:
            stats.conditional += 1
        return MapRequest(
            robot.id,
            hard=hard,
            sighting_round=sight[0] if sight else -1,
            have=self.have(),
            coverage_since=robot.coverage.received_version(other),
            gather=robot.gather.outgoing(),
            coverage_views=self._views_told(),
        )

    def _views_told(self) -> Dict[int, int]:
        """The coverage views a request tells as held: those merged or held back, and
        those of this turn's replies still to merge from senders whose last coverage was
        kept (merged or held back). (Should such a reply's pieces be left for later
        after all, its sender's origin not in the fused map, it is asked again from its
        version: what a later reply of the turn left out because of it comes again.)"""
        coverage = self.robot.coverage
        if not isinstance(coverage, GridCoverage):
            return {}
        told = coverage.views_held()
        raise_views(told, self._views_this_turn)
        return told

    def _note_pending_views(self, packed: PackedPieces) -> None:
        raise_views(self._views_this_turn, views_by_source(packed), skip=self.robot.id)

    def _take(self, other: int, reply: Optional[MapReply], sightings: dict) -> None:
        robot, stats = self.robot, self.robot.stats
        if sightings.get(other) and not robot.config.compass:  # cloned only if answered
            if reply is not None and reply.answered:  # (core._sense)
                robot.unanswered_sightings.discard(other)
            else:
                robot.unanswered_sightings.add(other)
        if reply is None:
            stats.timeouts += 1
            self.lost_peers.add(other)
            return
        p_drop = robot.config.drop_reply_probability
        if p_drop > 0.0 and self._drop_rng.random() < p_drop:
            stats.dropped += 1  # lost on the way: as a timeout, counted apart
            self.lost_peers.add(other)
            return
        self.lost_peers.discard(other)
        stats.bytes_received += reply.payload_bytes()
        if reply.answered:
            stats.answered += 1
            self.receive(other, reply)
        if reply.gather:  # after the maps: the origins that place a task are fresh
            robot.gather.incoming(other, reply.gather)

    def receive(self, sender: int, reply: MapReply) -> None:
        """Take a reply in, checked first (:mod:`maslam_robot.validate`): a bad sender or
        envelope refuses the whole reply, a bad map or bad coverage only itself (the rest
        is used); whatever is refused is counted and changes nothing."""
        robot = self.robot
        try:
            sender = validate.robot_id(sender, "sender", robot.id)
            if sender not in robot.neighbours:
                raise validate.InputError(f"robot {sender} is not in radio range")
            maps = validate.reply_envelope(reply)
        except validate.InputError as exc:
            robot.reject(f"reply from robot {sender!r}: {exc}")
            return
        checked = []
        for i, M in enumerate(maps):
            try:
                validate.gaussian_map(M, robot.id, robot.round)
                robot.check_kinds(M)
                checked.append(M)
            except validate.InputError as exc:
                robot.reject(f"reply from robot {sender}, map {i}: {exc}")
        per_robot = [int(M.robot_id) for M in checked]
        changed = False  # a held map replaced or the EKF set: the fused map is stale
        for M in checked:
            if per_robot.count(int(M.robot_id)) > 1:
                robot.reject(
                    f"reply from robot {sender}: {per_robot.count(int(M.robot_id))} "
                    f"maps of robot {M.robot_id}"
                )
                continue
            try:  # again: an earlier map of this reply may have been taken in
                robot.check_kinds(M)
            except validate.InputError as exc:
                robot.reject(f"reply from robot {sender}: {exc}")
                continue
            if robot.config.relay_hops > 0:  # (a map refused above counts no hops)
                self._note_hops(sender, reply, [int(M.robot_id)])
            if robot.config.fusion == "exact":
                held = self.held.get(M.robot_id)
                if (
                    held is None
                    or M.version > held.map.version
                    or (M.version == held.map.version and M.m > held.map.m)
                ):
                    # Once heard first hand, a robot's map stays "direct" (for `how`).
                    direct = sender == M.robot_id or (held is not None and held.via == M.robot_id)
                    self.held[M.robot_id] = HeldMap(M.copy(), M.robot_id if direct else sender)
                    changed = True
            elif robot.config.fusion == "naive":
                own = robot.own_map()
                result = fuse(own, M) if robot.config.compass else fuse_pair_se2(own, M)
                if result is not None:
                    F = result[0]
                    if not robot.config.compass:  # its heading: the EKF holds points only
                        getattr(robot.fusion, "frames")[int(M.robot_id)] = result[1]
                    robot.ekf.set_state(F.x, F.P, F.ids.tolist(), F.kinds.tolist(), F.shapes)
                    changed = True
        if changed:
            # Only then: a reply of maps we hold already (or none) leaves the fused map
            # as it was, and the coverage below reuses it instead of fusing it again.
            robot.invalidate_fused()
        if reply.coverage is not None:
            self._take_coverage(sender, reply)

    def _take_coverage(self, sender: int, reply: MapReply) -> None:
        """A reply's coverage, checked: merged now (full) or after the turn's last reply
        (lean); refused (counted) when unsound."""
        robot = self.robot
        assert reply.coverage is not None
        try:
            validate.coverage(reply.coverage, reply.coverage_version)
        except validate.InputError as exc:
            robot.reject(f"reply from robot {sender}: {exc}")
            return
        if robot.config.relay_hops > 0:
            self._note_hops(sender, reply, reply.coverage.source_ids.tolist())
        if self.lean:
            self._coverage_pending.append((sender, reply))
            if sender in self._coverage_kept:
                self._note_pending_views(reply.coverage)
        else:
            self._receive_coverage(sender, reply)

    def _note_hops(self, sender: int, reply: MapReply, robots: List[int]) -> None:
        """``relay_hops``: the hops of the robots whose maps or coverage (checked) the reply
        carries, one more than the responder's (said in ``reply.hops``, checked by
        :func:`validate.reply_envelope`; not said: 0 for the responder's own, 1 for the
        rest, the fewest a relay can have taken), kept at the fewest seen."""
        for r in set(int(r) for r in robots) - {self.robot.id}:
            hops = int(reply.hops.get(r, 0 if r == sender else 1)) + 1
            self.hops[r] = min(self.hops.get(r, hops), hops)

    def _memory(self) -> int:
        """``relay_memory`` where it applies (lean, ``relay_hops`` > 0), else 0."""
        config = self.robot.config
        return int(config.relay_memory) if self.lean and config.relay_hops > 0 else 0

    def _too_old(self, M: GaussianMap) -> bool:
        """Is ``M`` another robot's map at least ``relay_memory`` rounds older than this
        round (where the memory applies)?"""
        memory = self._memory()
        age = self.robot.round - M.version
        return memory > 0 and M.robot_id != self.robot.id and age >= memory

    def forget_old_maps(self) -> None:
        """``relay_memory`` M > 0: drop every held map at least M rounds older than this
        round (:meth:`_too_old`), with its hop count (counted in ``forgotten``): no newer
        copy of it came from within the horizon, so its robot is no longer near. The
        fused map is then the exact fusion of the maps left."""
        old = [r for r, h in self.held.items() if self._too_old(h.map)]
        for r in old:
            del self.held[r]
            self.hops.pop(r, None)
        if old:
            self.forgotten += len(old)
            self.robot.invalidate_fused()

    def relays(self, M: GaussianMap) -> bool:
        """May a reply carry held map ``M``? Within the horizon (:meth:`within_hops`), and
        not a map we would forget (:meth:`forget_old_maps`); always, without either."""
        return not self._too_old(M) and self.within_hops(int(M.robot_id))

    def within_hops(self, robot_id: int) -> bool:
        """``relay_hops``: may this robot's map or coverage be relayed on (one more hop
        stays within the limit)? Always, without a limit; our own, always."""
        limit = self.robot.config.relay_hops
        if limit <= 0 or robot_id == self.robot.id:
            return True
        return self.hops.get(int(robot_id), limit) < limit

    def _receive_coverage(self, sender: int, reply: MapReply) -> None:
        """Move the sender's pieces into our frame by its estimated origin; without one
        yet, leave them (and our received version) for a later exchange."""
        moved = self._moved_pieces(sender, reply)
        for source, g in moved or ():
            self.robot.coverage.merge_received(source, g, reply.coverage_version, sender_id=sender)

    def _moved_pieces(self, sender: int, reply: MapReply) -> Optional[list]:
        """The reply's coverage pieces ``[(source, geometry)]`` moved into our frame by
        the fused map's estimate of the sender's origin (and frame, without a compass);
        None while it has none, or when the pieces are refused (counted)."""
        robot = self.robot
        M = robot.fused_map()
        i = M.index().get(entries.origin_id(sender))
        if i is None:
            return None
        assert reply.coverage is not None  # the callers checked it
        origin_in_own = M.x[entries.entry_slice(i)]
        frame = None
        if not robot.config.compass:  # frames differ by a rotation too (issue 11)
            frame = getattr(robot.fusion, "frames", {}).get(sender)
        try:
            if frame is None and not robot.config.compass:
                robot.coverage.decode(reply.coverage)  # checked (refused: counted), unused
                return None
            # translated by the origin, or moved by the SE(2) frame (no compass)
            return robot.coverage.decode(
                reply.coverage, origin_in_own if frame is None else None,
                None if frame is None else frame[0],
            )  # fmt: skip
        except ValueError as exc:
            robot.reject(f"coverage from robot {sender}: {exc}")
            return None

    # ------------------------------------------------------------ answering
    def answer(self, request: MapRequest) -> MapReply:
        """Answer another robot's request (hard or conditional). A bad request (see
        :mod:`maslam_robot.validate`) is refused, counted, and changes nothing."""
        robot = self.robot
        try:
            request = validate.request(request, robot.id, robot.neighbours, robot.round)
        except validate.OutOfRange as exc:
            robot.stats.out_of_range += 1
            return MapReply(False, str(exc))
        except validate.InputError as exc:
            robot.reject(f"map request: {exc}")
            return MapReply(False, f"rejected: {exc}")
        rid = request.requester_id
        if robot.config.fusion == "none":
            return MapReply(False, "sharing disabled")
        robot.gather.incoming(rid, request.gather)
        reply = self._answer_maps(request)
        reply.gather = robot.gather.outgoing()
        return reply

    def _answer_maps(self, request: MapRequest) -> MapReply:
        robot = self.robot
        rid = request.requester_id
        if request.sighting_round >= 0:
            sid = entries.sighting_id(robot.id, int(request.sighting_round), rid)
            if robot.ekf.index(sid) is None:
                robot.ekf.clone_position(sid, entries.SIGHTING)
                robot.invalidate_fused()
        candidates = [robot.own_map()]
        if robot.config.fusion == "exact":
            candidates += [h.map for r, h in sorted(self.held.items()) if r != rid]
        if self.lean:
            # our own map every resend_interval rounds, the maps we relay every
            # relay_interval (0: the same): with many robots most held maps are relayed
            relay = robot.config.relay_interval or robot.config.resend_interval
            maps = [
                M
                for M in candidates
                if M.robot_id != rid
                and (
                    is_stale_for(
                        M,
                        request.have,
                        robot.config.resend_interval if M.robot_id == robot.id else relay,
                    )
                    or (M.robot_id == robot.id and request.sighting_round >= 0)
                )
            ]
            maps = with_anchor_holders(maps, candidates, request.have, rid)
            maps = [M for M in maps if self.relays(M)]
        elif request.hard or request.sighting_round >= 0:
            maps = [M for M in candidates if M.robot_id != rid]
        else:
            maps = [
                M
                for M in candidates
                if M.robot_id != rid and is_new_for(M, request.have, robot.config.resend_interval)
            ]
        if isinstance(robot.coverage, GridCoverage):  # without views the requester holds
            version, pieces = robot.coverage.pieces_for(
                rid, int(request.coverage_since), request.coverage_views
            )
        else:
            version, pieces = robot.coverage.pieces_for(rid, int(request.coverage_since))
        hops: Dict[int, int] = {}
        if self.lean and robot.config.relay_hops > 0:
            pieces = [(s, g) for s, g in pieces if self.within_hops(int(s))]
            said = {int(M.robot_id) for M in maps} | {int(s) for s, _ in pieces}
            hops = {r: 0 if r == robot.id else self.hops[r] for r in sorted(said)}
        if not maps and not pieces:
            return MapReply(False, "nothing new")
        packed = robot.coverage.serialise(pieces) if pieces else None
        reply = MapReply(True, "", maps, packed, version, hops=hops)
        robot.stats.bytes_sent += reply.payload_bytes()
        return reply
