"""Mutation-testing kills for maslam_robot.validate (tools/mutation.py, docs/mutation.md).

Each rule of the module docstring at its boundaries: the last value accepted and the
first refused, every type refused, what is returned (python types, checked copies), and
that the refusal says which input and which rule (the reason is what the node logs and
the report counts).
"""

import math
import types

import numpy as np
import pytest

from maslam_robot import entries, validate
from maslam_robot.coverage import PackedPieces, serialise_pieces
from maslam_robot.exchange import MapReply, MapRequest
from maslam_robot.fusion import GaussianMap
from maslam_robot.models import Detection
from maslam_robot.validate import InputError, OutOfRange
from shapely.geometry import Polygon

LM, ULM = entries.LANDMARK, entries.UNIQUE_LANDMARK


def refused(fn, *args, match=None):
    with pytest.raises(InputError, match=match):
        fn(*args)


# ---------------------------------------------------------------- scalars
def test_integer():
    for v in (3, np.int64(3), np.int8(3), np.uint16(3)):
        got = validate.integer(v, "n", 1, 5)
        assert got == 3 and type(got) is int
    assert validate.integer(1, "n", 1, 5) == 1 and validate.integer(5, "n", 1, 5) == 5
    for v in (True, np.bool_(False), 3.0, "3", None, np.float64(3.0)):
        refused(
            validate.integer, v, "n", 1, 5, match=f"n must be an integer, got {type(v).__name__}"
        )
    refused(validate.integer, 0, "count", 1, 5, match=r"^count 0 not in \[1, 5\]$")
    refused(validate.integer, 6, "count", 1, 5, match=r"^count 6 not in \[1, 5\]$")


def test_real():
    for v in (2, 2.5, np.float32(2.5), np.int64(2)):
        got = validate.real(v, "x", 0.0, 3.0)
        assert got == float(v) and type(got) is float
    assert validate.real(0.0, "x", 0.0, 3.0) == 0.0 and validate.real(3.0, "x", 0.0, 3.0) == 3.0
    assert validate.real(-1e300, "x") == -1e300  # unbounded by default
    for v in (True, "1.0", None, 1j, np.bool_(True)):
        refused(validate.real, v, "x", match=f"^x must be a real number, got {type(v).__name__}")
    for v in (math.nan, math.inf, -math.inf):
        refused(validate.real, v, "x", match=r"^x is not finite")
    refused(validate.real, -0.5, "x", 0.0, 3.0, match=r"^x -0.5 not in \[0, 3\]$")
    refused(validate.real, 3.5, "x", 0.0, 3.0, match=r"^x 3.5 not in \[0, 3\]$")


def test_flag():
    assert validate.flag(True, "f") is True and validate.flag(np.bool_(False), "f") is False
    assert type(validate.flag(np.bool_(True), "f")) is bool
    for v in (1, 0, "True", None):
        refused(validate.flag, v, "f", match=f"^f must be a bool, got {type(v).__name__}")


def test_sequence():
    assert validate.sequence((1, 2), "s", 2) == [1, 2]
    assert validate.sequence(np.array([1, 2]), "s", 5) == [1, 2]
    assert validate.sequence([], "s", 0) == []
    for v in ("ab", b"ab", bytearray(b"ab"), {"a": 1}, None):
        refused(validate.sequence, v, "s", 5, match=f"^s must be a list, got {type(v).__name__}")
    refused(validate.sequence, (i for i in range(2)), "s", 5, match="^s must be a list, got gen")
    refused(validate.sequence, 5, "s", 5, match="^s must be a list, got int")
    refused(validate.sequence, np.zeros((2, 2)), "s", 5, match=r"one-dimensional.*\(2, 2\)")
    refused(validate.sequence, [1, 2, 3], "s", 2, match=r"^s has 3 items, at most 2 allowed$")


def test_robot_id_and_turn_round():
    assert validate.robot_id(1, "r", 5) == 1
    assert validate.robot_id(validate.MAX_ROBOT_ID, "r", 5) == validate.MAX_ROBOT_ID
    refused(validate.robot_id, 0, "r", 5, match="r 0 not in")
    refused(validate.robot_id, validate.MAX_ROBOT_ID + 1, "r", 5, match="not in")
    refused(validate.robot_id, 5, "r", 5, match="^r 5 is this robot$")
    assert validate.turn_round(0, -1) == 0 and validate.turn_round(8, 7) == 8
    assert validate.turn_round(validate.MAX_ROUND, 3) == validate.MAX_ROUND
    refused(validate.turn_round, 7, 7, match="^round 7 is not after the last round 7$")
    refused(validate.turn_round, validate.MAX_ROUND + 1, 3)
    refused(validate.turn_round, -1, -2, match="round -1 not in")


def test_known_kinds_merges_all_maps():
    got = validate.known_kinds([(np.array([-1, 5]), np.array([2, 0])), ([7, 5], [1, 0])])
    assert got == {-1: 2, 5: 0, 7: 1}
    assert all(type(k) is int and type(v) is int for k, v in got.items())


# ---------------------------------------------------------------- detections
def det(**kw):
    fields = dict(
        kind=0,
        id=5,
        unique=False,
        dx=1.0,
        dy=1.0,
        radius=0.3,
        half_extent_x=0.0,
        half_extent_y=0.0,
    )
    fields.update(kw)
    return types.SimpleNamespace(**fields)


def check(d, kinds=None, reach=6.0, own=1):
    return validate.detection(d, own, reach, {} if kinds is None else kinds)


def test_detection_accepted_values_and_types():
    d = check(det(dx=np.float32(1.5), dy=2, id=np.int64(5)))
    assert d == Detection(0, 5, False, 1.5, 2.0, 0.3, 0.0, 0.0)
    assert type(d.dy) is float and type(d.id) is int
    assert check(det(id=validate.MAX_LANDMARK_ID)).id == validate.MAX_LANDMARK_ID
    seg = check(det(radius=0.0, half_extent_x=-validate.MAX_SIZE, half_extent_y=validate.MAX_SIZE))
    assert seg.half_extent_x == -validate.MAX_SIZE
    assert check(det(radius=validate.MAX_SIZE)).radius == validate.MAX_SIZE
    robot = check(det(kind=1, id=2, radius=0.2))
    assert robot.kind == 1 and robot.id == 2
    assert check(det(dx=3.0, dy=4.0), reach=5.0).dx == 3.0  # exactly at the reach
    assert check(det(unique=True), kinds={5: ULM}).unique is True
    assert check(det(unique=False), kinds={5: LM, 6: ULM}).unique is False


@pytest.mark.parametrize(
    "change, reason",
    [
        (dict(kind=2), "detection kind 2 not in"),
        (dict(kind=True), "detection kind must be an integer"),
        (dict(kind=1, id=1), "detected robot id 1 is this robot"),
        (dict(kind=1, id=validate.MAX_ROBOT_ID + 1), "detected robot id 1000 not in"),
        (dict(id=0), r"landmark id 0 not in \[1, "),
        (dict(id=validate.MAX_LANDMARK_ID + 1), "landmark id .* not in"),
        (dict(unique=1), "landmark 5: unique must be a bool"),
        (dict(dx=math.nan), "landmark 5: dx is not finite"),
        (dict(dy="1"), "landmark 5: dy must be a real number"),
        (dict(dx=3.0, dy=4.0 + 1e-9), "landmark 5: offset 5 m beyond the sensor's reach 5 m"),
        (dict(radius=-0.1), "landmark 5: radius -0.1 not in"),
        (dict(radius=validate.MAX_SIZE * 1.01), "landmark 5: radius"),
        (dict(radius=0.0, half_extent_x=validate.MAX_SIZE * 1.01), "half_extent_x"),
        (dict(radius=0.0, half_extent_y=-validate.MAX_SIZE * 1.01), "half_extent_y"),
        (dict(kind=1, id=2, unique=True), "robot 2: a robot is not a unique landmark"),
        (dict(kind=1, id=2, radius=0.2, half_extent_x=0.1), "robot 2: a robot has no half"),
        (dict(kind=1, id=2, radius=0.2, half_extent_y=0.1), "robot 2: a robot has no half"),
        (dict(radius=0.3, half_extent_x=0.5), r"a circle \(radius > 0\) has no half extents"),
        (dict(radius=0.3, half_extent_y=0.5), r"a circle \(radius > 0\) has no half extents"),
    ],
)
def test_detection_refusals(change, reason):
    refused(check, det(**change), None, 5.0, match=reason)


def test_detection_unique_flag_against_known_kind():
    refused(check, det(unique=True), {5: LM}, match="flagged unique=True but known as a landmark$")
    refused(check, det(unique=False), {5: ULM}, match="known as a unique_landmark$")
    refused(check, det(unique=False), {5: 2}, match="known as a origin$")
    refused(check, det(unique=False), {5: 9}, match="known as a 9$")


def test_detection_without_fields():
    refused(check, types.SimpleNamespace(kind=0), match="^not a detection")


def test_detections_drops_bad_and_repeated_ones():
    raw = [
        det(id=5),
        det(id=6, dx=math.inf),
        det(id=7),
        det(id=7, dx=2.0),
        det(kind=1, id=7, radius=0.2),  # robot 7 is another object than landmark 7
        det(id=8),
        det(id=7, dy=0.5),
    ]
    good, reasons = validate.detections(raw, 1, 6.0, {})
    assert [(d.kind, d.id) for d in good] == [(0, 5), (1, 7), (0, 8)]
    assert len(reasons) == 4
    assert reasons[0].startswith("detection 1: landmark 6: dx")
    assert reasons[1:] == ["landmark 7 detected 3 times in one turn"] * 3
    good, reasons = validate.detections([det(kind=1, id=3, radius=0.2)] * 2, 1, 6.0, {})
    assert good == [] and reasons == ["robot 3 detected 2 times in one turn"] * 2
    refused(validate.detections, "x", 1, 6.0, {}, match="detections must be a list")


def test_neighbours():
    ids, reasons = validate.neighbours([3, 2, "x", 3, 1, 1000, np.int64(4)], 1)
    assert ids == (2, 3, 4)
    assert reasons == [
        "neighbour 2 must be an integer, got str",
        "neighbour 3 listed twice",
        "neighbour 4 1 is this robot",
        "neighbour 5 1000 not in [1, 999]",
    ]


# ---------------------------------------------------------------- requests
def req(**kw):
    fields = dict(requester_id=2, hard=False, sighting_round=-1, have={}, coverage_since=-1)
    fields.update(kw)
    return types.SimpleNamespace(**fields)


def check_req(r, round_=10):
    return validate.request(r, 1, (2, 3), round_)


def test_request_accepted_and_copied():
    have = {np.int64(3): (np.int64(4), 2)}
    r = check_req(req(hard=np.bool_(True), sighting_round=9, have=have, coverage_since=7))
    assert isinstance(r, MapRequest)
    assert (r.requester_id, r.hard, r.sighting_round, r.coverage_since) == (2, True, 9, 7)
    assert r.have == {3: (4, 2)} and all(type(k) is int for k in r.have)
    assert check_req(req(sighting_round=11)).sighting_round == 11
    assert check_req(req(sighting_round=10)).sighting_round == 10
    big = {r_: (0, validate.MAX_MAP_ENTRIES) for r_ in range(3, 13)}
    assert check_req(req(have=big)).have == big
    assert check_req(req(have={3: (validate.MAX_ROUND, 1)})).have == {3: (validate.MAX_ROUND, 1)}
    # the gathering state is passed on as it is (gather_robot checks its content)
    assert check_req(req(gather='{"from": 2}')).gather == '{"from": 2}'
    assert check_req(req()).gather == ""
    # the coverage views held (sharing lean): copied as ints; none when not given
    assert check_req(req()).coverage_views == {}
    views = check_req(req(coverage_views={np.int64(3): np.int64(7), 2: 0})).coverage_views
    assert views == {3: 7, 2: 0} and all(
        type(k) is int and type(v) is int for k, v in views.items()
    )
    many = {r_: 1 for r_ in range(3, 3 + validate.MAX_HAVE + 1)}
    refused(check_req, req(coverage_views=many), match="coverage_views lists")


@pytest.mark.parametrize(
    "change, reason",
    [
        (dict(requester_id=1), "requester 1 is this robot"),
        (dict(hard=1), "hard must be a bool"),
        (dict(sighting_round=-2), "sighting_round -2 not in"),
        (dict(sighting_round=8), r"sighting round 8 is not now \(round 10\)"),
        (dict(sighting_round=12), r"sighting round 12 is not now \(round 10\)"),
        (dict(have=[(3, (1, 1))]), "have must be a mapping, got list"),
        (dict(have={2: (1, 1)}), r"have lists the requester's own map \(2\)"),
        (dict(have={0: (1, 1)}), "have: robot id 0 not in"),
        (dict(have={3: "ab"}), r"have\[3\] must be a \(version, entry count\) pair"),
        (dict(have={3: 5}), r"have\[3\] must be a \(version, entry count\) pair"),
        (dict(have={3: (1, 2, 3)}), r"have\[3\] must be a \(version, entry count\) pair"),
        (dict(have={3: (-1, 2)}), r"have\[3\] version -1 not in"),
        (dict(have={3: (1, 0)}), r"have\[3\] entry count 0 not in"),
        (dict(have={3: (1, validate.MAX_MAP_ENTRIES + 1)}), r"have\[3\] entry count"),
        (dict(coverage_since=-2), "coverage_since -2 not in"),
        (dict(coverage_since=1.0), "coverage_since must be an integer"),
        (dict(coverage_views=[(3, 1)]), "coverage_views must be a mapping, got list"),
        (dict(coverage_views={0: 1}), "coverage_views: robot id 0 not in"),
        (dict(coverage_views={3: -1}), r"coverage_views\[3\] -1 not in"),
        (dict(coverage_views={3: 1.5}), r"coverage_views\[3\] must be an integer"),
        (dict(coverage_views={3: 2**63}), r"coverage_views\[3\] .* not in"),
        (dict(gather=b"{}"), "gather must be a string, got bytes"),
        (dict(gather="x" * (validate.MAX_GATHER_CHARS + 1)), "gather has 1000001 characters"),
    ],
)
def test_request_refusals(change, reason):
    with pytest.raises(InputError, match=reason) as err:
        check_req(req(**change))
    assert not isinstance(err.value, OutOfRange)


def test_request_too_long_have_and_missing_fields_and_range():
    have = {r: (0, 1) for r in range(3, 3 + validate.MAX_HAVE + 1)}
    refused(check_req, req(have=have), match=f"have lists {validate.MAX_HAVE + 1} maps, at most")
    refused(check_req, types.SimpleNamespace(requester_id=2), match="^not a map request")
    with pytest.raises(OutOfRange, match="^robot 4 is not in radio range$"):
        check_req(req(requester_id=4))


# ---------------------------------------------------------------- maps
def test_entry_id_of_kind():
    ok = [
        (-1, entries.ORIGIN),
        (-validate.MAX_ROBOT_ID, entries.ORIGIN),
        (entries.sighting_id(2, 7, 3), entries.SIGHTING),
        (1, LM),
        (validate.MAX_LANDMARK_ID, ULM),
    ]
    for e, k in ok:
        validate.entry_id_of_kind(e, k)
    bad = [
        (0, entries.ORIGIN, "origin id 0 does not name a robot"),
        (-validate.MAX_ROBOT_ID - 1, entries.ORIGIN, "origin id -1000"),
        (-5, entries.SIGHTING, "sighting id -5 does not name a robot, round and observer"),
        (0, LM, r"landmark id 0 not in \[1, "),
        (validate.MAX_LANDMARK_ID + 1, ULM, "not in"),
    ]
    for e, k, reason in bad:
        refused(validate.entry_id_of_kind, e, k, match=reason)


def a_map(rid=2, version=3, landmarks=((1.0, 2.0),), **changes):
    ids = [entries.origin_id(rid)] + list(range(10, 10 + len(landmarks)))
    n = entries.state_dim(len(ids))
    x = np.zeros(n)
    x[2] = 0.5
    for i, p in enumerate(landmarks, start=1):
        x[3 + 2 * i : 5 + 2 * i] = p
    P = 0.01 * np.eye(n)
    P[3:5, 3:5] = 0.0
    kinds = np.array([entries.ORIGIN] + [LM] * len(landmarks), np.uint8)
    shapes = np.zeros((len(ids), 3))
    shapes[1:, 0] = 0.3
    M = GaussianMap(rid, version, x, P, np.array(ids, np.int64), kinds, shapes)
    for k, v in changes.items():
        object.__setattr__(M, k, v)
    return M


def test_gaussian_map_accepts_the_limits():
    assert validate.gaussian_map(a_map(version=11), 1, 10).version == 11
    validate.gaussian_map(a_map(version=0), 1, -1)
    M = a_map(landmarks=((validate.MAX_COORD, -validate.MAX_COORD),))
    validate.gaussian_map(M, 1, 10)
    x = M.x.copy()
    x[2] = math.pi
    validate.gaussian_map(a_map(x=x), 1, 10)
    x[2] = -math.pi
    validate.gaussian_map(a_map(x=x), 1, 10)
    P = a_map().P * 0
    P[0, 0] = validate.MAX_VARIANCE
    validate.gaussian_map(a_map(P=P), 1, 10)
    shapes = a_map().shapes.copy()
    shapes[1] = [0.0, validate.MAX_SIZE, -validate.MAX_SIZE]
    validate.gaussian_map(a_map(shapes=shapes), 1, 10)


def test_gaussian_map_refusals():
    M = a_map()
    n = M.n
    big_x = M.x.copy()
    big_x[5] = validate.MAX_COORD * 1.001
    spin = M.x.copy()
    spin[2] = math.pi + 1e-9
    huge_p = M.P.copy()
    huge_p[0, 0] = validate.MAX_VARIANCE * 1.001
    neg = M.shapes.copy()
    neg[1, 0] = -0.1
    wide = M.shapes.copy()
    wide[1, 1] = -validate.MAX_SIZE * 1.001
    bad_kind = M.kinds.copy()
    bad_kind[1] = 4
    cases = [
        (dict(), 2, "our own map sent back to us"),
        (dict(robot_id=0), 1, "map robot id 0 not in"),
        (dict(version=12), 1, r"map of robot 2: version 12 not in \[0, 11\]"),
        (dict(version=-1), 1, "version -1 not in"),
        (dict(x=M.x.astype(np.float32)), 1, "map of robot 2: x is not a float64 array"),
        (dict(P=M.P.tolist()), 1, "P is not a float64 array"),
        (dict(shapes=M.shapes.astype(np.float32)), 1, "shapes is not a float64 array"),
        (dict(ids=M.ids.astype(np.int32)), 1, "ids is not a int64 array"),
        (dict(kinds=M.kinds.astype(np.int64)), 1, "kinds is not a uint8 array"),
        (dict(kinds=bad_kind), 1, "map of robot 2: unknown entry kind 4"),
        (dict(ids=M.ids.reshape(1, -1)), 1, "map of robot 2: 2 entries, at most"),
        (dict(P=np.eye(n + 2)), 1, "map of robot 2: covariance is"),
        (dict(ids=np.array([-2, 0], np.int64)), 1, "map of robot 2: landmark id 0 must be > 0"),
        (dict(x=big_x), 1, "map of robot 2: a point beyond 1e\\+06 m"),
        (dict(x=spin), 1, r"map of robot 2: heading 3.14159 not in \[-pi, pi\]"),
        (dict(P=huge_p), 1, "a covariance element above 1e\\+12"),
        (dict(shapes=neg), 1, "a negative radius or a size above 10000 m"),
        (dict(shapes=wide), 1, "a negative radius or a size above 10000 m"),
    ]
    for change, own, reason in cases:
        with pytest.raises(InputError, match=reason):
            validate.gaussian_map(a_map(**change), own, 10)
    refused(validate.gaussian_map, "map", 1, 10, match=r"^not a map \(str\)$")


def test_gaussian_map_entry_ids_must_decode():
    ids = a_map().ids.copy()
    kinds = a_map().kinds.copy()
    kinds[1] = entries.SIGHTING
    ids[1] = -5
    refused(
        validate.gaussian_map, a_map(ids=ids, kinds=kinds), 1, 10, match="map of robot 2: sigh"
    )


def test_gaussian_map_size_limit():
    m = validate.MAX_MAP_ENTRIES + 1
    M = a_map(ids=np.arange(-1, m - 1, dtype=np.int64), kinds=np.zeros(m, np.uint8))
    refused(validate.gaussian_map, M, 1, 10, match=f"{m} entries, at most")


def test_kind_conflicts():
    M = a_map(landmarks=((1, 1), (2, 2), (3, 3)))
    assert validate.kind_conflicts(M, {10: ULM, 11: LM, 12: 2, 99: ULM}) == [10, 12]
    assert validate.kind_conflicts(M, {}) == []


# ---------------------------------------------------------------- replies
def test_reply_envelope():
    M = a_map()
    assert validate.reply_envelope(MapReply(True, "", (M,))) == [M]
    assert validate.reply_envelope(MapReply(False, "nothing new")) == []
    assert validate.reply_envelope(MapReply(True, "", [])) == []
    for reply, reason in [
        (MapReply(False, "", [M]), "an unanswered reply carries maps or coverage"),
        (MapReply(False, "", [], serialise_pieces([])), "carries maps or coverage"),
        (MapReply(1, "", [M]), "answered must be a bool"),
        (MapReply(True, "", M), "maps must be a list"),
        (MapReply(True, "", [M] * (validate.MAX_MAPS + 1)), "maps has 1001 items"),
        (types.SimpleNamespace(answered=True), "^not a map reply"),
    ]:
        refused(validate.reply_envelope, reply, match=reason)


def packed(*polys, sources=None):
    return serialise_pieces([(s, p) for s, p in zip(sources or [2] * len(polys), polys)])


SQUARE = Polygon([(0, 0), (3, 0), (3, 2), (0, 2)])
HOLED = Polygon([(0, 0), (9, 0), (9, 9), (0, 9)], [[(1, 1), (2, 1), (2, 2), (1, 2)]])


def with_(p, **arrays):
    fields = dict(
        source_ids=p.source_ids,
        polygon_offsets=p.polygon_offsets,
        ring_offsets=p.ring_offsets,
        coords=p.coords,
    )
    fields.update(arrays)
    return PackedPieces(**fields)


def test_coverage_accepts_sound_pieces():
    validate.coverage(packed(SQUARE, HOLED, sources=[2, 3]), 0)
    validate.coverage(serialise_pieces([]), 2**62)
    p = packed(SQUARE)
    validate.coverage(with_(p, source_ids=np.array([validate.MAX_ROBOT_ID])), 1)
    c = p.coords.copy()
    c[c == 3.0] = validate.MAX_COORD
    validate.coverage(with_(p, coords=c), 1)
    validate.coverage(with_(p, coords=p.coords.astype(np.float32)), 1)
    validate.coverage(with_(p, source_views=np.array([-1], dtype=np.int64)), 1)
    validate.coverage(with_(p, source_views=np.array([5], dtype=np.int32)), 1)


def test_coverage_refusals():
    p = packed(SQUARE, HOLED, sources=[2, 3])
    far = p.coords.copy()
    far[far == 9.0] = validate.MAX_COORD * 1.001
    nan = p.coords.copy()
    nan[3] = math.nan
    open_ring = p.coords.copy()
    open_ring[8] += 0.5  # the first ring's last point (x)
    cases = [
        (dict(source_ids=p.source_ids.astype(float)), "coverage source_ids is not a 1-D int"),
        (dict(polygon_offsets=p.polygon_offsets.reshape(1, -1)), "polygon_offsets is not a 1-D"),
        (dict(ring_offsets=list(p.ring_offsets)), "ring_offsets is not a 1-D int"),
        (dict(coords=p.coords.astype(np.int64)), "coverage coords is not a 1-D floating array"),
        (dict(coords=p.coords[:-1]), "odd number of values"),
        (dict(source_ids=np.array([0, 3])), "coverage source id not a robot id"),
        (dict(source_ids=np.array([2, 1000])), "coverage source id not a robot id"),
        (dict(polygon_offsets=np.array([0, 1])), "polygon_offsets inconsistent with source_ids"),
        (dict(polygon_offsets=np.array([1, 2, 3])), "polygon_offsets inconsistent"),
        (dict(polygon_offsets=np.array([0, 0, 3])), "polygon_offsets inconsistent"),
        (dict(polygon_offsets=np.array([0, 1, 2])), "ring_offsets inconsistent with polygon"),
        (dict(ring_offsets=np.array([1, 5, 10, 15])), r"rings need 4 points"),
        (dict(ring_offsets=np.array([0, 3, 10, 15])), r"rings need 4 points"),
        (dict(ring_offsets=np.array([0, 5, 10, 14])), r"sizes must match"),
        (dict(coords=far), "coverage coordinate not finite or beyond 1e\\+06 m"),
        (dict(coords=nan), "coverage coordinate not finite"),
        (dict(coords=open_ring), "coverage ring not closed"),
        (dict(source_views=np.array([1])), "source_views is neither empty nor one per polygon"),
        (dict(source_views=np.array([1.0, 2.0])), "source_views is not a 1-D integer array"),
        (dict(source_views=np.array([[1, 2]])), "source_views is not a 1-D integer array"),
        (dict(source_views=np.array([3, -2])), r"coverage source view not in \[-1, 2\^62\]"),
    ]
    for change, reason in cases:
        refused(validate.coverage, with_(p, **change), 1, match=reason)
    refused(validate.coverage, p, -1, match="coverage version -1 not in")
    refused(validate.coverage, p, True, match="coverage version must be an integer")
    refused(validate.coverage, "x", 1, match="^coverage is not packed pieces")
    one = with_(p, ring_offsets=np.array([0]), polygon_offsets=np.array([0, 1, 1]))
    refused(validate.coverage, one, 1, match="inconsistent")


def test_coverage_size_limits():
    n = validate.MAX_COVERAGE_POINTS
    p = packed(SQUARE)
    refused(validate.coverage, with_(p, coords=np.zeros(2 * n + 2)), 1, match="too large")
    refused(validate.coverage, with_(p, ring_offsets=np.zeros(n + 1, np.int64)), 1, match="too l")


def test_limits_exactly_at_the_maximum_are_accepted():
    n = validate.MAX_COVERAGE_POINTS
    empty = serialise_pieces([])
    validate.coverage(with_(empty, coords=np.zeros(2 * n)), 1)  # n points: allowed
    validate.coverage(with_(empty, ring_offsets=np.zeros(n, np.int64)), 1)
    # MAX_MAP_ENTRIES entries pass the size rule (this map then fails on its x, cheaply)
    m = validate.MAX_MAP_ENTRIES
    M = a_map(ids=np.arange(-1, m - 1, dtype=np.int64), kinds=np.zeros(m, np.uint8))
    refused(validate.gaussian_map, M, 1, 10, match="x has 7 values, 20003 expected")
    # MAX_HAVE entries pass the length rule (and fail on a robot id beyond 999)
    have = {r: (0, 1) for r in range(3, 3 + validate.MAX_HAVE)}
    refused(check_req, req(have=have), match="have: robot id 1000 not in")


def test_coverage_version_must_fit_the_int64_wire_field():
    p = packed(SQUARE)
    validate.coverage(p, 2**62)
    refused(validate.coverage, p, int(np.iinfo(np.int64).max) + 1, match="coverage version")


def test_versions_and_sighting_rounds_before_the_first_turn():
    refused(validate.gaussian_map, a_map(version=1), 1, -1, match=r"version 1 not in \[0, 0\]")
    refused(check_req, req(sighting_round=0), 5, match=r"sighting round 0 is not now")
    assert check_req(req(sighting_round=0), 1).sighting_round == 0


def test_neighbours_that_are_not_a_list():
    refused(validate.neighbours, "2, 3", 1, match="^neighbours must be a list, got str$")
