"""Validation of everything a robot receives, before any of it is used. Pure Python.

A robot receives four kinds of input: its turn (round, detections, radio neighbours),
map requests from other robots, their replies (maps and coverage), and (in the ROS
node) the messages that carry them. :class:`maslam_robot.core.RobotCore` checks each at
its entry point (``take_turn``, ``handle_request``, ``receive``) with the functions
below; a refused input is counted in ``stats.rejected``, its reason logged, and it
changes nothing else: not the filter, the held maps, the coverage, the round or any
other counter.

What is refused (and how much of the input goes with it):

- **a turn** (whole turn refused, :class:`InputError`; the node answers ``ok = false``):
  round not an integer, not in ``[0, MAX_ROUND]`` or not after the last round; the
  detections or the neighbours not a list; more than ``MAX_DETECTIONS`` detections.
- **a detection** (that detection dropped and counted, the rest of the turn goes on:
  nothing bad reaches the filter, and the turn equals the same turn without it):
  missing fields; ``kind`` not 0 (landmark) or 1 (robot); id not an integer, a landmark
  id not in ``[1, MAX_LANDMARK_ID]``, a robot id not in ``[1, MAX_ROBOT_ID]`` or this
  robot's own; ``unique`` not a bool, or set on a robot; ``dx``, ``dy``, ``radius``,
  ``half_extent_*`` not finite real numbers; the offset beyond the sensor's reach
  (``sensor_range + 10 sensor_sigma``); ``radius`` negative or any size above
  ``MAX_SIZE``; a circle (radius > 0) with half extents, a robot with half extents; a
  landmark whose ``unique`` flag contradicts the kind it already has in the own or a
  held map; two or more detections of the same object in one turn (all of them: which
  one is right is unknowable). Where the world hides landmark ids (``anonymous``), a
  landmark that is not ``unique`` must come with id 0 (no id; several per turn are
  normal) and a unique one with its code.
- **a neighbour** (that entry dropped and counted): not an integer, not in
  ``[1, MAX_ROBOT_ID]``, this robot itself, or a repeat of an earlier entry.
- **a map request** (refused whole, ``MapReply(False, "rejected: ...")``, before any
  side effect such as the sighting clone): requester not an integer robot id, this
  robot, or not in radio range (not among this turn's neighbours); ``hard`` not a bool;
  ``sighting_round`` not ``-1`` nor a round within one of the current one;
  ``have`` not a mapping of robot ids (not the requester's own) to
  ``(version >= 0, entry count >= 1)`` integer pairs, or too long; ``coverage_since``
  not an integer ``>= -1``; ``coverage_views`` not a mapping of robot ids to integers
  ``>= 0``, or too long; ``gather`` not a string, or too long (its content is checked
  by :meth:`maslam_robot.gather_robot.GatherAgent.incoming`).
- **a reply** (refused whole): sender not a robot in radio range; ``answered`` not a
  bool; an unanswered reply carrying maps; ``maps`` not a list of maps; more than
  ``MAX_MAPS`` maps.
- **a map in a reply** (that map dropped and counted, the other maps are used):
  anything :func:`maslam_robot.fusion.validate_map` refuses (sizes, non-finite, P not
  symmetric or not PSD, duplicate ids, ids of the wrong sign for their kind, no own
  origin), plus: arrays not numeric, robot id not in ``[1, MAX_ROBOT_ID]``, this
  robot's own map, version not in ``[0, round + 1]``, more than ``MAX_MAP_ENTRIES``
  entries, an origin or sighting id that does not decode to a robot and round, a point
  beyond ``MAX_COORD``, a heading outside ``[-pi, pi]``, a variance above
  ``MAX_VARIANCE``, a negative radius or a size above ``MAX_SIZE``; two maps of the same
  robot in one reply (both); a landmark whose kind (unique or not) contradicts the own
  map, a held map or an earlier map of the same reply.
- **coverage in a reply** (the coverage dropped and counted, the maps are used): arrays
  not integer/float 1-D, offsets not starting at 0, not increasing, not matching the
  sizes, a ring of fewer than 4 points or not closed, a coordinate not finite or beyond
  ``MAX_COORD``, a source id not a robot id, ``source_views`` neither empty nor one
  integer ``>= -1`` per polygon, version not an integer ``>= 0``, more than
  ``MAX_COVERAGE_POINTS`` points. Geometrically invalid polygons (a hole outside its
  shell, a bow tie) pass: ``explore.deserialise_pieces`` repairs them, and refuses
  (counted as rejected) what it cannot merge.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping

import numpy as np

from . import entries
from .models import Detection
from .fusion import GaussianMap, MapError, validate_map

MAX_ROBOT_ID = entries.MAX_ROBOT_ID
MAX_ROUND = entries.MAX_ROUND
MAX_LANDMARK_ID = 2**62
MAX_DETECTIONS = 10_000
MAX_MAPS = 1_000
MAX_MAP_ENTRIES = 10_000  # a 20003 x 20003 covariance is 3.2 GB already
MAX_HAVE = 10_000
MAX_COORD = 1e6  # m, any point of a map or of coverage
MAX_VARIANCE = 1e12  # m^2 (or rad^2), any element of a covariance
MAX_SIZE = 1e4  # m, radius and half extents
MAX_COVERAGE_POINTS = 10**6
MAX_GATHER_CHARS = 10**6  # a request's gathering state (JSON; gather_robot checks it)
RANGE_SIGMAS = 10.0  # a detection may lie this many sensor sigmas beyond the range


class InputError(MapError):
    """An input that must not be used; the message says why."""


class OutOfRange(InputError):
    """A well-formed request from a robot outside our radio range. The protocol refuses
    it, but it is no bad input: neighbour lists are one turn old, so robots at the edge
    of the range meet this in clean runs. Counted apart (``out_of_range``)."""


# ------------------------------------------------------------------ scalars
def integer(value, name: str, lo: int, hi: int) -> int:
    """``value`` as a python int in ``[lo, hi]`` (ints and numpy ints, never bools)."""
    if type(value) is int and lo <= value <= hi:  # the common case, checked at once
        return value
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise InputError(f"{name} must be an integer, got {type(value).__name__}")
    v = int(value)
    if not lo <= v <= hi:
        raise InputError(f"{name} {v} not in [{lo}, {hi}]")
    return v


def real(value, name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    """``value`` as a finite python float in ``[lo, hi]`` (no bools, no strings)."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise InputError(f"{name} must be a real number, got {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{name} is not finite ({v})")
    if not lo <= v <= hi:
        raise InputError(f"{name} {v:.6g} not in [{lo:.6g}, {hi:.6g}]")
    return v


def flag(value, name: str) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise InputError(f"{name} must be a bool, got {type(value).__name__}")
    return bool(value)


def sequence(value, name: str, limit: int) -> list:
    """A list of the items of a list-like input (list, tuple, array), at most ``limit``."""
    if isinstance(value, (str, bytes, bytearray, Mapping)) or value is None:
        raise InputError(f"{name} must be a list, got {type(value).__name__}")
    if isinstance(value, np.ndarray) and value.ndim != 1:
        raise InputError(f"{name} must be one-dimensional, got shape {value.shape}")
    try:
        n = len(value)
    except TypeError:
        raise InputError(f"{name} must be a list, got {type(value).__name__}") from None
    if n > limit:
        raise InputError(f"{name} has {n} items, at most {limit} allowed")
    return list(value)


def robot_id(value, name: str, own_id: int) -> int:
    rid = integer(value, name, 1, MAX_ROBOT_ID)
    if rid == own_id:
        raise InputError(f"{name} {rid} is this robot")
    return rid


# ------------------------------------------------------------------ a turn
def turn_round(value, last_round: int) -> int:
    r = integer(value, "round", 0, MAX_ROUND)
    if r <= last_round:
        raise InputError(f"round {r} is not after the last round {last_round}")
    return r


def known_kinds(maps) -> dict:
    """{entry id: kind} over ``maps``, an iterable of ``(ids, kinds)`` pairs."""
    out: dict[int, int] = {}
    for ids, kinds in maps:
        out.update(zip(np.asarray(ids).tolist(), np.asarray(kinds).tolist()))
    return out


def detection(d, own_id: int, reach: float, kinds: dict, anonymous: bool = False) -> Detection:
    """One detection checked (see the module docstring); :class:`InputError` if bad."""
    try:
        raw = [getattr(d, f) for f in Detection._fields]
    except AttributeError as exc:
        raise InputError(f"not a detection ({exc})") from None
    kind = integer(raw[0], "detection kind", entries.DETECTED_LANDMARK, entries.DETECTED_ROBOT)
    what = "robot" if kind == entries.DETECTED_ROBOT else "landmark"
    if kind == entries.DETECTED_ROBOT:
        oid = robot_id(raw[1], "detected robot id", own_id)
    elif anonymous and raw[2] is False:  # hidden ids: a non-unique landmark has none
        oid = integer(raw[1], "landmark id (hidden ids: 0)", 0, 0)
    else:
        oid = integer(raw[1], "landmark id", 1, MAX_LANDMARK_ID)
    name = f"{what} {oid}"
    unique = flag(raw[2], f"{name}: unique")
    dx = real(raw[3], f"{name}: dx")
    dy = real(raw[4], f"{name}: dy")
    if math.hypot(dx, dy) > reach:
        raise InputError(
            f"{name}: offset {math.hypot(dx, dy):.6g} m beyond the sensor's reach {reach:.6g} m"
        )
    radius = real(raw[5], f"{name}: radius", 0.0, MAX_SIZE)
    hx = real(raw[6], f"{name}: half_extent_x", -MAX_SIZE, MAX_SIZE)
    hy = real(raw[7], f"{name}: half_extent_y", -MAX_SIZE, MAX_SIZE)
    if kind == entries.DETECTED_ROBOT:
        if unique:
            raise InputError(f"{name}: a robot is not a unique landmark")
        if hx != 0.0 or hy != 0.0:
            raise InputError(f"{name}: a robot has no half extents")
    else:
        if radius > 0.0 and (hx != 0.0 or hy != 0.0):
            raise InputError(f"{name}: a circle (radius > 0) has no half extents")
        expected = entries.UNIQUE_LANDMARK if unique else entries.LANDMARK
        have = kinds.get(oid)
        if have is not None and have != expected:
            raise InputError(
                f"{name}: flagged unique={unique} but known as a "
                f"{entries.KIND_NAMES.get(have, have)}"
            )
    return Detection(kind, oid, unique, dx, dy, radius, hx, hy)


def detections(raw, own_id: int, reach: float, kinds: dict, anonymous: bool = False):
    """``(good, reasons)``: the good detections in order, a reason per dropped one.

    :class:`InputError` when ``raw`` itself is not a list of at most ``MAX_DETECTIONS``.
    """
    items = sequence(raw, "detections", MAX_DETECTIONS)
    checked, reasons = [], []
    for i, d in enumerate(items):
        try:
            checked.append(detection(d, own_id, reach, kinds, anonymous))
        except InputError as exc:
            reasons.append(f"detection {i}: {exc}")
    count: dict[tuple[int, int], int] = {}
    for d in checked:
        count[(d.kind, d.id)] = count.get((d.kind, d.id), 0) + 1
    good = []
    for d in checked:
        if count[(d.kind, d.id)] > 1 and not (d.kind == entries.DETECTED_LANDMARK and d.id == 0):
            reasons.append(
                f"{'robot' if d.kind else 'landmark'} {d.id} detected "
                f"{count[(d.kind, d.id)]} times in one turn"
            )
        else:
            good.append(d)
    return good, reasons


def neighbours(raw, own_id: int):
    """``(ids, reasons)``: valid neighbour ids (ascending, unique), a reason per dropped entry."""
    items = sequence(raw, "neighbours", MAX_HAVE)
    good, reasons = set(), []
    for i, r in enumerate(items):
        try:
            rid = robot_id(r, f"neighbour {i}", own_id)
        except InputError as exc:
            reasons.append(str(exc))
            continue
        if rid in good:
            reasons.append(f"neighbour {rid} listed twice")
        else:
            good.add(rid)
    return tuple(sorted(good)), reasons


# ------------------------------------------------------------------ requests
def _by_robot(raw, name: str, what: str) -> list:
    """``[(robot id, value)]`` of a mapping keyed by robot id (at most ``MAX_HAVE``)."""
    if not isinstance(raw, Mapping):
        raise InputError(f"{name} must be a mapping, got {type(raw).__name__}")
    if len(raw) > MAX_HAVE:
        raise InputError(f"{name} lists {len(raw)} {what}, at most {MAX_HAVE} allowed")
    return [(integer(key, f"{name}: robot id", 1, MAX_ROBOT_ID), v) for key, v in raw.items()]


def request(req, own_id: int, in_range, current_round: int):
    """Checked copy of a map request, or :class:`InputError`."""
    from .exchange import MapRequest

    try:
        fields = (req.requester_id, req.hard, req.sighting_round, req.have, req.coverage_since)
    except AttributeError as exc:
        raise InputError(f"not a map request ({exc})") from None
    rid = robot_id(fields[0], "requester", own_id)
    if rid not in in_range:
        raise OutOfRange(f"robot {rid} is not in radio range")
    hard = flag(fields[1], "hard")
    sr = integer(fields[2], "sighting_round", -1, MAX_ROUND)
    if sr >= 0 and abs(sr - current_round) > 1:
        raise InputError(f"sighting round {sr} is not now (round {current_round})")
    have = {}
    for r, value in _by_robot(fields[3], "have", "maps"):
        if r == rid:
            raise InputError(f"have lists the requester's own map ({r})")
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
            raise InputError(f"have[{r}] must be a (version, entry count) pair")
        version = integer(value[0], f"have[{r}] version", 0, MAX_ROUND)
        count = integer(value[1], f"have[{r}] entry count", 1, MAX_MAP_ENTRIES)
        have[r] = (version, count)
    since = integer(fields[4], "coverage_since", -1, 2**62)
    views = {
        s: integer(value, f"coverage_views[{s}]", 0, 2**62)
        for s, value in _by_robot(getattr(req, "coverage_views", {}), "coverage_views", "robots")
    }
    gather = getattr(req, "gather", "")
    if not isinstance(gather, str):
        raise InputError(f"gather must be a string, got {type(gather).__name__}")
    if len(gather) > MAX_GATHER_CHARS:
        raise InputError(f"gather has {len(gather)} characters, at most {MAX_GATHER_CHARS}")
    return MapRequest(rid, hard, sr, have, since, gather, views)


# ------------------------------------------------------------------ replies
def entry_id_of_kind(e: int, k: int) -> None:
    """Ids must decode as their kind says (entries: origins -r, sightings of (r, k))."""
    if k == entries.ORIGIN:
        if not -MAX_ROBOT_ID <= e <= -1:
            raise InputError(f"origin id {e} does not name a robot")
    elif k == entries.SIGHTING:
        try:
            entries.sighting_parts(e)
        except ValueError:
            raise InputError(f"sighting id {e} does not name a robot, round and observer")
    elif not 1 <= e <= MAX_LANDMARK_ID:
        raise InputError(f"landmark id {e} not in [1, {MAX_LANDMARK_ID}]")


def gaussian_map(M, own_id: int, current_round: int) -> GaussianMap:
    """One received map checked (see the module docstring); returns it, or InputError."""
    if not isinstance(M, GaussianMap):
        raise InputError(f"not a map ({type(M).__name__})")
    rid = integer(M.robot_id, "map robot id", 1, MAX_ROBOT_ID)
    if rid == own_id:
        raise InputError("our own map sent back to us")
    integer(M.version, f"map of robot {rid}: version", 0, max(current_round + 1, 0))
    for name, dtype in (
        ("x", np.float64),
        ("P", np.float64),
        ("shapes", np.float64),
        ("ids", np.int64),
        ("kinds", np.uint8),
    ):
        a = getattr(M, name)
        if not isinstance(a, np.ndarray) or a.dtype != dtype:
            raise InputError(f"map of robot {rid}: {name} is not a {np.dtype(dtype).name} array")
    if M.kinds.size and int(np.max(M.kinds)) > entries.SIGHTING:
        raise InputError(f"map of robot {rid}: unknown entry kind {int(np.max(M.kinds))}")
    if M.ids.ndim != 1 or M.ids.size > MAX_MAP_ENTRIES:
        raise InputError(
            f"map of robot {rid}: {M.ids.size} entries, at most {MAX_MAP_ENTRIES} allowed"
        )
    try:
        validate_map(M)
    except MapError as exc:
        raise InputError(f"map of robot {rid}: {exc}") from None
    for e, k in zip(M.ids.tolist(), M.kinds.tolist()):
        try:
            entry_id_of_kind(e, k)
        except InputError as exc:
            raise InputError(f"map of robot {rid}: {exc}") from None
    if np.max(np.abs(np.delete(M.x, 2))) > MAX_COORD:
        raise InputError(f"map of robot {rid}: a point beyond {MAX_COORD:g} m")
    if not -math.pi <= float(M.x[2]) <= math.pi:
        raise InputError(f"map of robot {rid}: heading {float(M.x[2]):.6g} not in [-pi, pi]")
    if np.max(np.abs(M.P)) > MAX_VARIANCE:
        raise InputError(f"map of robot {rid}: a covariance element above {MAX_VARIANCE:g}")
    assert M.shapes is not None  # checked to be an array above
    if M.m and (np.min(M.shapes[:, 0]) < 0.0 or np.max(np.abs(M.shapes)) > MAX_SIZE):
        raise InputError(f"map of robot {rid}: a negative radius or a size above {MAX_SIZE:g} m")
    return M


def kind_conflicts(M: GaussianMap, kinds: dict) -> list:
    """Ids of ``M`` whose kind differs from the one in ``kinds``."""
    return [e for e, k in zip(M.ids.tolist(), M.kinds.tolist()) if kinds.get(e, k) != k]


def reply_envelope(reply) -> list:
    """The maps of a reply whose envelope is sound; InputError otherwise."""
    try:
        fields = (reply.answered, reply.maps, reply.coverage, reply.coverage_version)
    except AttributeError as exc:
        raise InputError(f"not a map reply ({exc})") from None
    answered = flag(fields[0], "answered")
    maps = sequence(fields[1], "maps", MAX_MAPS)
    if not answered and (maps or fields[2] is not None):
        raise InputError("an unanswered reply carries maps or coverage")
    hops = getattr(reply, "hops", {})
    if not isinstance(hops, dict) or len(hops) > MAX_MAPS:
        raise InputError(f"hops is not a table of at most {MAX_MAPS} robots")
    for r, h in hops.items():
        integer(r, "hops robot id", 1, MAX_ROBOT_ID)
        integer(h, f"hops of robot {r}", 0, MAX_MAPS)
    return maps


def coverage(packed, version) -> None:
    """Structural check of received coverage (PackedPieces); InputError if unsound."""
    integer(version, "coverage version", 0, 2**62)
    try:
        arrays = (packed.source_ids, packed.polygon_offsets, packed.ring_offsets, packed.coords)
    except AttributeError as exc:
        raise InputError(f"coverage is not packed pieces ({exc})") from None
    for name, a, dtype in zip(
        ("source_ids", "polygon_offsets", "ring_offsets", "coords"),
        arrays,
        (np.integer, np.integer, np.integer, np.floating),
    ):
        if not isinstance(a, np.ndarray) or a.ndim != 1 or not np.issubdtype(a.dtype, dtype):
            raise InputError(f"coverage {name} is not a 1-D {dtype.__name__} array")
    sources, poly_off, ring_off, coords = arrays
    views = getattr(packed, "source_views", np.zeros(0, np.int64))
    if (
        not isinstance(views, np.ndarray)
        or views.ndim != 1
        or not (views.size == 0 or np.issubdtype(views.dtype, np.integer))
    ):
        raise InputError("coverage source_views is not a 1-D integer array")
    if views.size not in (0, sources.size):
        raise InputError("coverage source_views is neither empty nor one per polygon")
    if views.size and (np.any(views < -1) or np.any(views > 2**62)):
        raise InputError("coverage source view not in [-1, 2^62]")
    if coords.size > 2 * MAX_COVERAGE_POINTS or ring_off.size > MAX_COVERAGE_POINTS:
        raise InputError("coverage too large")
    if coords.size % 2:
        raise InputError("coverage coords has an odd number of values")
    n_pts = coords.size // 2
    if sources.size == 0:
        return
    if np.any(sources < 1) or np.any(sources > MAX_ROBOT_ID):
        raise InputError("coverage source id not a robot id")
    if poly_off.size != sources.size + 1 or poly_off[0] != 0 or np.any(np.diff(poly_off) < 1):
        raise InputError("coverage polygon_offsets inconsistent with source_ids")
    if ring_off.size < 2 or poly_off[-1] != ring_off.size - 1:
        raise InputError("coverage ring_offsets inconsistent with polygon_offsets")
    if ring_off[0] != 0 or np.any(np.diff(ring_off) < 4) or ring_off[-1] != n_pts:
        raise InputError(
            "coverage ring_offsets inconsistent (rings need 4 points, sizes must match)"
        )
    if not np.all(np.isfinite(coords)) or np.max(np.abs(coords)) > MAX_COORD:
        raise InputError(f"coverage coordinate not finite or beyond {MAX_COORD:g} m")
    xy = coords.reshape(-1, 2)
    if np.any(xy[ring_off[:-1]] != xy[ring_off[1:] - 1]):
        raise InputError("coverage ring not closed")
