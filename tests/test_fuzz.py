"""Property-based fuzzing (hypothesis) of everything a robot receives.

Pure code (``RobotCore.take_turn`` / ``handle_request`` / ``receive``,
``fusion.validate_map`` / ``fuse``), several thousand inputs per received type, and a
few hundred through a real ``slam_robot`` node on an rclpy executor. The properties:

- nothing crashes: the only exception is the documented ``validate.InputError`` of a
  whole turn refused (the node turns it into ``ok = false``);
- a refused input is counted in ``stats.rejected`` and leaves the state bit for bit
  unchanged (pickled: filter x, P, ids, held maps, coverage, every other counter);
- an input with some bad parts (detections, neighbour entries, maps, coverage) gives
  exactly the state of the same input without them, plus one rejection per bad part;
- afterwards the robot still serves: a valid request gets a valid answer.

The counts (inputs tried, refused) are printed and written to runs/fuzz/counts.json;
they repeat exactly from run to run and are checked (EXPECTED_COUNTS, scale 1).
"""

import copy
import json
import math
import os
import pickle
import re
import threading
import types
from collections import Counter

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from shapely.geometry import Polygon

from conftest import TOP, WORLDS

from maslam_robot import entries, validate
from maslam_robot.core import RobotCore
from maslam_robot.exchange import MapReply, MapRequest
from maslam_robot.coverage import PackedPieces, serialise_pieces
from maslam_robot.fusion import GaussianMap, MapError, fuse, validate_map
from maslam_robot.params import config_from_params
from maslam_testbed.runner import InProcessPeers, TurnLoop, make_cores

COUNTS = Counter()
# MASLAM_FUZZ_SCALE=k multiplies every example count (CI runs 1; the figures in the
# README's reliability section were also run at a larger scale).
SCALE = max(1, int(os.environ.get("MASLAM_FUZZ_SCALE", "1")))
FUZZ = dict(
    deadline=None,
    database=None,
    derandomize=True,
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.function_scoped_fixture,
        HealthCheck.data_too_large,
        HealthCheck.filter_too_much,
    ],
)


@pytest.fixture(scope="module", autouse=True)
def strategies_alone():
    """Fuzz from the strategies alone. Hypothesis also draws (about 1 draw in 20) from the
    literals of every local module imported so far (maslam_robot, maslam_testbed, ...):
    the examples, and so the counts, would depend on which test files the session
    collected (``pytest tests/`` imports more modules than ``pytest tests/test_fuzz.py``)
    and on any literal edited anywhere in src/. (Private API: if it is gone, the counts
    show it.)"""
    from hypothesis.internal.conjecture import providers

    patch = pytest.MonkeyPatch()
    if hasattr(providers, "_get_local_constants") and hasattr(providers, "CONSTANTS_CACHE"):
        patch.setattr(providers, "_get_local_constants", providers.Constants)  # empty
        providers.CONSTANTS_CACHE.cache.clear()  # what was computed with local literals
    yield
    patch.undo()
    if hasattr(providers, "CONSTANTS_CACHE"):
        providers.CONSTANTS_CACHE.cache.clear()


@pytest.fixture(scope="module", autouse=True)
def report_counts():
    yield
    out = TOP / "runs" / "fuzz"
    out.mkdir(parents=True, exist_ok=True)
    data = dict(sorted(COUNTS.items()))
    data["total/tried"] = sum(v for k, v in COUNTS.items() if k.endswith("/tried"))
    data["total/rejected"] = sum(v for k, v in COUNTS.items() if k.endswith("/rejected"))
    (out / "counts.json").write_text(json.dumps(data, indent=1))
    print("\nfuzz counts:", json.dumps(data, indent=1))


# What each fuzz test counts at MASLAM_FUZZ_SCALE=1. They repeat exactly from run to run
# (any PYTHONHASHSEED, any set of test files collected): derandomize=True seeds each test
# from its source, and nothing else may steer the draws (a set of strings iterates in
# hash-seed order, so draws from one are sorted; literals of src/ are kept out, see
# strategies_alone). A change of a strategy, a test or the code under test shows here
# (then re-measure: the failure prints the new counts). Their sums are the README's
# figures (test_fuzz_counts_are_the_readme_figures). Pinned to the installed hypothesis.
EXPECTED_COUNTS = {
    "test_fuzz_turn_detections_and_neighbours": {
        "detections/rejected": 2694,
        "detections/tried": 4151,
        "neighbours/rejected": 1353,
        "neighbours/tried": 1762,
    },
    "test_fuzz_whole_turn_refused": {"turns/rejected": 23, "turns/tried": 23},
    "test_fuzz_requests": {
        "requests/refused_out_of_range": 17,
        "requests/rejected": 1159,
        "requests/tried": 1500,
    },
    "test_fuzz_replies": {
        "coverage/rejected": 183,
        "coverage/tried": 428,
        "maps/rejected": 2126,
        "maps/tried": 2416,
    },
    "test_fuzz_reply_envelopes": {"replies/rejected": 22, "replies/tried": 22},
    "test_fuzz_coverage_geometry": {"coverage/rejected": 68, "coverage/tried": 400},
    "test_fuzz_validate_map": {"validate_map/rejected": 407, "validate_map/tried": 1000},
    "test_fuzz_fuse": {"fuse/rejected": 19, "fuse/tried": 600},
    "test_fuzz_node": {
        "node/replies/rejected": 66,
        "node/replies/tried": 120,
        "node/requests/rejected": 109,
        "node/requests/tried": 150,
        "node/turns/rejected": 74,
        "node/turns/tried": 150,
    },
}


def check_counts(test, before: Counter) -> None:
    """What ``test`` added to COUNTS since ``before`` is what it always adds (scale 1)."""
    got = {k: v - before[k] for k, v in sorted(COUNTS.items()) if v != before[k]}
    print(f"\n{test}: {got}")
    if SCALE == 1:
        assert got == EXPECTED_COUNTS[test], (test, got)


def totals(counts: dict) -> tuple:
    tried = sum(v for k, v in counts.items() if k.endswith("/tried"))
    return tried, sum(v for k, v in counts.items() if k.endswith("/rejected"))


def test_fuzz_counts_are_the_readme_figures():
    """The README quotes the totals of EXPECTED_COUNTS (pure code; through the node)."""
    pure, node = Counter(), Counter()
    for test, counts in EXPECTED_COUNTS.items():
        (node if test == "test_fuzz_node" else pure).update(counts)
    text = (TOP / "README.md").read_text()
    quoted = {
        where: re.search(rf"{where}[^|]*\| ([\d,]+) tried, ([\d,]+) refused", text)
        for where in ("fuzzed inputs, pure code", "fuzzed inputs through a live node")
    }
    assert all(quoted.values()), "README: the fuzz figures are not where they were"
    figures = {k: tuple(int(g.replace(",", "")) for g in v.groups()) for k, v in quoted.items()}
    assert figures == {
        "fuzzed inputs, pure code": totals(pure),
        "fuzzed inputs through a live node": totals(node),
    }


# ---------------------------------------------------------------- state
_CACHES = {"_fused", "_anchors", "on_reject", "stats"}


def state(core) -> bytes:
    """Everything a robot holds, but its caches and its rejected counter, as bytes."""
    # sets as sorted lists: equal sets can pickle in different orders (insertion history)
    d = {
        k: (sorted(v) if isinstance(v, set) else v)
        for k, v in vars(core).items()
        if k not in _CACHES and k not in ("exchange", "gather")
    }
    ex = core.exchange  # holds a reference back to the core: its own state only
    d["exchange"] = (ex.held, sorted(ex.lost_peers), ex._drop_rng.bit_generator.state)
    g = core.gather  # likewise
    d["gather"] = {k: v for k, v in vars(g).items() if k not in ("core", "_rng")}
    d["gather"]["_rng"] = g._rng.bit_generator.state
    stats = {
        k: v
        for k, v in vars(core.stats).items()
        if k not in ("rejected", "rejected_reasons", "out_of_range")
    }
    return pickle.dumps((d, stats))


def assert_same_filter(a, b):
    """The explicit part of the comparison (state() already covers it bit for bit)."""
    np.testing.assert_array_equal(a.ekf.x, b.ekf.x)
    np.testing.assert_array_equal(a.ekf.P, b.ekf.P)
    np.testing.assert_array_equal(a.ekf.ids, b.ekf.ids)
    assert sorted(a.held) == sorted(b.held)
    for r in a.held:
        np.testing.assert_array_equal(a.held[r].map.P, b.held[r].map.P)


# ---------------------------------------------------------------- a base scene
@pytest.fixture(scope="module")
def scene():
    """tiny.yaml after 45 rounds: both robots met, hold each other's maps and origins."""
    from maslam_testbed.world import load_world

    world = load_world(WORLDS / "tiny.yaml")
    cores = make_cores(world)
    peers = InProcessPeers(cores)
    loop = TurnLoop(world, 5)

    def turn(rid, rr, d, n, bumped=False):  # the runner's TurnFunction
        return cores[rid].take_turn(rr, d, n, peers, previous_bumped=bumped)

    for r in range(45):
        loop.play_round(r, turn)
    a, b = cores[1], cores[2]
    assert 2 in a.held and entries.origin_id(2) in a.fused_map().index()
    a.neighbours, b.neighbours = (2,), (1,)
    square = Polygon([(0, 0), (3, 0), (3, 2), (0, 2)])
    cov = serialise_pieces([(2, square), (2, Polygon([(5, 5), (6, 5), (6, 7)]))])
    reply = MapReply(True, "", [b.own_map()], cov, 3)
    return types.SimpleNamespace(a=a, b=b, reply=reply, world=world)


_BLOBS = {}


def fresh(core):
    """An independent copy of ``core`` (pickled once: much faster than deepcopy)."""
    if id(core) not in _BLOBS:
        core.on_reject = None
        _BLOBS[id(core)] = (core, pickle.dumps(core))
    return pickle.loads(_BLOBS[id(core)][1])


# ---------------------------------------------------------------- detections
# Strategies are built once (hypothesis validates each new one: building them per draw
# costs more than the code under test).
def _cached(factory):
    cache = {}

    def get(*args, **kwargs):
        try:
            key = (args, tuple(sorted(kwargs.items())))
            hash(key)
        except TypeError:
            return factory(*args, **kwargs)
        if key not in cache:
            cache[key] = factory(*args, **kwargs)
        return cache[key]

    return get


ints, floats, one_of, sets = (_cached(f) for f in (st.integers, st.floats, st.one_of, st.sets))
_picks = {}


def pick(values):
    values = tuple(values)
    try:
        key = tuple((type(v), v) for v in values)  # typed: 1, 1.0 and True differ
        hash(key)
    except TypeError:
        return st.sampled_from(values)
    if key not in _picks:
        _picks[key] = st.sampled_from(values)
    return _picks[key]


BOOL = st.booleans()


BAD_INT = pick([None, "3", 3.5, True, 2.0, b"1", [], float("nan")])
BAD_REAL = pick([None, "1.0", float("nan"), float("inf"), -float("inf"), True, 1j, []])
FIELDS = ("kind", "id", "unique", "dx", "dy", "radius", "half_extent_x", "half_extent_y")


def landmark(lid, unique, dx, dy, shape):
    r, hx, hy = shape
    return dict(
        kind=0, id=lid, unique=unique, dx=dx, dy=dy, radius=r, half_extent_x=hx, half_extent_y=hy
    )


@st.composite
def good_detection(draw, kinds):
    dx = draw(floats(-4.0, 4.0))
    dy = draw(floats(-4.0, 4.0))
    if draw(ints(0, 4)) == 0:  # a robot
        return dict(
            kind=1,
            id=draw(pick([2, 3, 7, validate.MAX_ROBOT_ID])),
            unique=False,
            dx=dx,
            dy=dy,
            radius=0.2,
            half_extent_x=0.0,
            half_extent_y=0.0,
        )
    lid = draw(pick([1, 2, 3, 4, 5, 6, 7, 8, 40, 2**62]))
    unique = kinds[lid] == entries.UNIQUE_LANDMARK if lid in kinds else draw(BOOL)
    shape = draw(pick([(0.3, 0.0, 0.0), (0.0, 2.0, 0.0), (0.0, -1.0, 0.5), (0.0, 0.0, 0.0)]))
    return landmark(lid, unique, dx, dy, shape)


@st.composite
def bad_detection(draw, kinds, own_id, reach):
    d = draw(good_detection(kinds))
    how = draw(
        pick(
            [
                "kind",
                "id",
                "self",
                "unique",
                "flip",
                "dx",
                "dy",
                "far",
                "radius",
                "extent",
                "circle_extent",
                "robot_extent",
                "robot_unique",
                "missing",
                "not_object",
            ]
        )
    )
    robot = d["kind"] == 1
    if how == "kind":
        d["kind"] = draw(one_of(ints(2, 255), ints(-5, -1), BAD_INT))
    elif how == "id":
        d["id"] = draw(
            one_of(
                pick([0, -1, -(2**63), 2**63, validate.MAX_ROBOT_ID + 1 if robot else 2**62 + 1]),
                BAD_INT,
            )
        )
    elif how == "self" and robot:
        d["id"] = own_id
    elif how == "unique":
        d["unique"] = draw(pick([1, 0, "yes", None, 2.0]))
    elif how == "flip" and not robot and d["id"] in kinds:
        d["unique"] = not d["unique"]
    elif how in ("dx", "dy"):
        d[how] = draw(BAD_REAL)
    elif how == "far":
        d["dx"] = draw(floats(reach + 1e-6, 1e300)) * draw(pick([1, -1]))
    elif how == "radius":
        d["radius"] = draw(one_of(floats(-1e300, -1e-300), st.just(1e4 + 1), BAD_REAL))
    elif how == "extent":
        d[draw(pick(["half_extent_x", "half_extent_y"]))] = draw(
            one_of(pick([1e5, -1e5]), BAD_REAL)
        )
    elif how == "circle_extent" and not robot:
        d["radius"], d["half_extent_x"] = 0.3, 1.0
    elif how == "robot_extent" and robot:
        d["half_extent_y"] = 0.5
    elif how == "robot_unique" and robot:
        d["unique"] = True
    elif how == "missing":
        del d[draw(pick(FIELDS))]
    elif how == "not_object":
        return draw(pick([None, 5, "detection", (1, 2, 3)]))
    else:
        d["dx"] = float("nan")  # the chosen corruption does not apply to this kind
    return types.SimpleNamespace(**d)


def known(core):
    return validate.known_kinds(
        [(core.ekf.ids, core.ekf.kinds)] + [(h.map.ids, h.map.kinds) for h in core.held.values()]
    )


@st.composite
def turn_inputs(draw, core):
    kinds = known(core)
    reach = core.config.sensor_range + validate.RANGE_SIGMAS * core.config.sensor_sigma
    n = draw(ints(0, 10))
    items = []  # (object, good?)
    for _ in range(n):
        if draw(BOOL):
            items.append((types.SimpleNamespace(**draw(good_detection(kinds))), True))
        else:
            items.append((draw(bad_detection(kinds, core.id, reach)), False))
    nb_items = []
    for _ in range(draw(ints(0, 5))):
        v = draw(
            one_of(pick([2, 3, 5]), pick([1, 0, -2, validate.MAX_ROBOT_ID + 1, 2**63]), BAD_INT)
        )
        nb_items.append(v)
    return items, nb_items


def expected_clean(items, nb_items, own_id):
    good = [d for d, ok in items if ok]
    count = Counter((d.kind, d.id) for d in good)
    dets = [d for d in good if count[(d.kind, d.id)] == 1]
    nbs, seen = [], set()
    for v in nb_items:
        if type(v) is int and 1 <= v <= validate.MAX_ROBOT_ID and v != own_id and v not in seen:
            seen.add(v)
            nbs.append(v)
    return dets, nbs, len(items) - len(dets) + len(nb_items) - len(nbs)


def test_fuzz_turn_detections_and_neighbours(scene):
    """A turn with bad detections / neighbour entries == the same turn without them."""
    base = scene.a

    counted = COUNTS.copy()

    @settings(max_examples=800 * SCALE, **FUZZ)
    @given(turn_inputs(base))
    def run(inputs):
        items, nb_items = inputs
        dets, nbs, n_bad = expected_clean(items, nb_items, base.id)
        mixed, clean = fresh(base), fresh(base)
        r = base.round + 1
        out_mixed = mixed.take_turn(r, [d for d, _ in items], nb_items)
        out_clean = clean.take_turn(r, dets, nbs)
        assert out_mixed == out_clean
        assert state(mixed) == state(clean)
        assert_same_filter(mixed, clean)
        assert mixed.stats.rejected - clean.stats.rejected == n_bad
        assert np.all(np.isfinite(mixed.ekf.x)) and np.all(np.isfinite(mixed.ekf.P))
        COUNTS["detections/tried"] += len(items)
        COUNTS["detections/rejected"] += (
            sum(1 for _, ok in items if not ok) + len([d for d, ok in items if ok]) - len(dets)
        )
        COUNTS["neighbours/tried"] += len(nb_items)
        COUNTS["neighbours/rejected"] += len(nb_items) - len(nbs)

    run()
    check_counts("test_fuzz_turn_detections_and_neighbours", counted)


BAD_TURNS = one_of(
    st.tuples(
        pick(
            [
                "old",
                -1,
                validate.MAX_ROUND + 1,
                "46",
                46.0,
                None,
                True,
                2**64,
                np.float64(46.0),
                -(2**63),
            ]
        ),
        st.just("ok"),
        st.just("ok"),
    ),
    st.tuples(
        st.just("next"),
        pick([None, "abc", {"a": 1}, 42, np.zeros((2, 2)), b"xx", [None] * 10_001]),
        st.just("ok"),
    ),
    st.tuples(
        st.just("next"), st.just("ok"), pick([None, "12", 5, {1: 2}, np.zeros((1, 1)), 2.5])
    ),
)


def test_fuzz_whole_turn_refused(scene):
    """A bad round or a non-list argument refuses the turn: InputError, nothing changed."""
    core = fresh(scene.a)
    before = state(core)

    counted = COUNTS.copy()

    @settings(max_examples=600 * SCALE, **FUZZ)
    @given(BAD_TURNS)
    def run(args):
        r, dets, nbs = args
        r = {"old": core.round, "next": core.round + 1}.get(r, r) if isinstance(r, str) else r
        dets = [] if isinstance(dets, str) and dets == "ok" else dets
        nbs = [2] if isinstance(nbs, str) and nbs == "ok" else nbs
        n = core.stats.rejected
        with pytest.raises(validate.InputError):
            core.take_turn(r, dets, nbs)
        assert core.stats.rejected == n + 1
        assert state(core) == before
        COUNTS["turns/tried"] += 1
        COUNTS["turns/rejected"] += 1

    run()
    check_counts("test_fuzz_whole_turn_refused", counted)
    # still serving: a valid turn goes through
    core.take_turn(core.round + 1, [], [2])


# ---------------------------------------------------------------- requests
GOOD_HAVE = pick([{}, {2: (3, 4)}, {5: (0, 1), 7: (40, 12)}])
BAD_HAVE = pick(
    [
        None,
        [(2, 3, 4)],
        "x",
        {1: (3, 4)},
        {0: (1, 1)},
        {"2": (3, 4)},
        {2: (-1, 3)},
        {2: (3, 0)},
        {2: (3,)},
        {2: "ab"},
        {2: (3.0, 4)},
        {2: (3, 4, 5)},
        {True: (1, 1)},
        {2: None},
        {10**9: (1, 1)},
    ]
)


@st.composite
def requests(draw, core):
    """(request, valid?) for ``core`` whose only neighbour is robot 1."""
    r = core.round
    fields = dict(
        requester_id=(draw(pick([1])), True),
        hard=(draw(BOOL), True),
        sighting_round=(draw(pick([-1, r, r - 1, r + 1])), True),
        have=(draw(GOOD_HAVE), True),
        coverage_since=(draw(pick([-1, 0, 7, 2**62])), True),
    )
    # sorted: a set of strings iterates in hash-seed order (PYTHONHASHSEED), and the order
    # decides which draws go to which field: the counts would change from run to run
    for name in sorted(draw(sets(pick(sorted(fields)), max_size=3))):
        bad = {
            "requester_id": one_of(pick([2, 0, -1, 3, validate.MAX_ROBOT_ID + 1, 2**63]), BAD_INT),
            "hard": pick([1, 0, None, "y", 1.0]),
            "sighting_round": one_of(pick([r + 2, r - 2, -2, 10**9, -(2**63)]), BAD_INT),
            "have": BAD_HAVE,
            "coverage_since": one_of(pick([-2, 2**63]), BAD_INT),
        }[name]
        fields[name] = (draw(bad), False)
    valid = all(ok for _, ok in fields.values())
    req = MapRequest(**{k: v for k, (v, _) in fields.items()})
    if draw(ints(0, 30)) == 0:
        req, valid = draw(pick([None, 5, "request", types.SimpleNamespace(hard=True)])), False
    return req, valid


def test_fuzz_requests(scene):
    core = fresh(scene.b)

    counted = COUNTS.copy()

    @settings(max_examples=1500 * SCALE, **FUZZ)
    @given(requests(core))
    def run(arg):
        req, valid = arg
        before, n, far = state(core), core.stats.rejected, core.stats.out_of_range
        reply = core.handle_request(req)
        assert isinstance(reply, MapReply) and isinstance(reply.answered, bool)
        COUNTS["requests/tried"] += 1
        if valid:
            assert core.stats.rejected == n and not reply.reason.startswith("rejected")
            for M in reply.maps:
                validate_map(M)
        elif "not in radio range" in reply.reason:
            # well formed but from out of range: refused, counted apart, nothing changed
            COUNTS["requests/refused_out_of_range"] += 1
            assert not reply.answered and core.stats.rejected == n
            assert core.stats.out_of_range == far + 1
            assert state(core) == before
        else:
            COUNTS["requests/rejected"] += 1
            assert not reply.answered and reply.reason.startswith("rejected: ")
            assert core.stats.rejected == n + 1
            assert state(core) == before

    run()
    check_counts("test_fuzz_requests", counted)
    reply = core.handle_request(MapRequest(1, hard=True))
    assert reply.answered and reply.maps[0].robot_id == 2


# ---------------------------------------------------------------- replies
def corrupt_map(draw, M: GaussianMap, a: RobotCore):
    """A copy of M with one defect (attributes set past GaussianMap's constructor)."""
    M = M.copy()
    n, m = M.n, M.m
    how = draw(
        pick(
            [
                "x_nan",
                "x_len",
                "heading",
                "x_huge",
                "x_type",
                "P_nan",
                "P_asym",
                "P_neg",
                "P_shape",
                "P_huge",
                "dup_id",
                "origin_pos",
                "landmark_neg",
                "no_origin",
                "bad_sighting",
                "kind",
                "kind_flip",
                "shape_neg",
                "shape_nan",
                "shape_len",
                "robot_self",
                "robot_bad",
                "version",
                "not_map",
                "kinds_len",
                "ids_type",
            ]
        )
    )
    i = draw(ints(0, n - 1))
    j = draw(ints(3, n - 1))
    e = draw(ints(0, m - 1))
    if how == "x_nan":
        M.x[i] = draw(pick([np.nan, np.inf, -np.inf]))
    elif how == "x_len":
        M.x = M.x[:-1] if draw(BOOL) else np.append(M.x, 1.0)
    elif how == "heading":
        M.x[2] = draw(pick([4.0, -3.5, 100.0]))
    elif how == "x_huge":
        M.x[j] = draw(pick([1e7, -1e300]))
    elif how == "x_type":
        M.x = draw(pick([M.x.tolist(), M.x.astype(np.float32), M.x.astype(object), None]))
    elif how == "P_nan":
        M.P[i, j] = M.P[j, i] = np.nan
    elif how == "P_asym":
        M.P[i, j if j != i else 0] += draw(pick([1e-3, 1.0, 1e6]))
    elif how == "P_neg":
        M.P[j, j] = -draw(floats(1e-3, 1e3))
    elif how == "P_shape":
        M.P = draw(pick([M.P[:-1], M.P[:, :-1], M.P.reshape(-1), np.zeros((0, 0))]))
    elif how == "P_huge":
        M.P = M.P + 1e13 * np.eye(n)
    elif how == "dup_id":
        k = draw(ints(1, m - 1))
        M.ids[k] = M.ids[k - 1]
    elif how == "origin_pos":
        M.kinds[e] = entries.ORIGIN
        M.ids[e] = draw(pick([5, 0, -(10**9), -(2**62)]))
    elif how == "landmark_neg":
        lm = [k for k in range(m) if entries.is_landmark_kind(int(M.kinds[k]))]
        k = lm[0] if lm else e
        M.kinds[k] = entries.LANDMARK
        M.ids[k] = draw(pick([0, -3]))
    elif how == "no_origin":
        k = M.index()[entries.origin_id(M.robot_id)]
        M.ids[k] = -77
    elif how == "bad_sighting":
        M.kinds[e] = entries.SIGHTING
        M.ids[e] = draw(pick([-5, -(10**9), -(2**63)]))
    elif how == "kind":
        M.kinds[e] = draw(pick([4, 9, 255]))
    elif how == "kind_flip":  # against the receiver's own map (held copies get replaced)
        ka = validate.known_kinds([(a.ekf.ids, a.ekf.kinds)])
        lm = [
            k
            for k in range(m)
            if int(M.ids[k]) in ka and entries.is_landmark_kind(int(M.kinds[k]))
        ]
        if lm:
            k = lm[0]
            M.kinds[k] = (
                entries.LANDMARK
                if M.kinds[k] == entries.UNIQUE_LANDMARK
                else entries.UNIQUE_LANDMARK
            )
        else:
            M.kinds[e] = 200
    elif how == "shape_neg":
        M.shapes[e, 0] = -0.5
    elif how == "shape_nan":
        M.shapes[e, draw(ints(0, 2))] = draw(pick([np.nan, 1e9]))
    elif how == "shape_len":
        M.shapes = M.shapes[:-1]
    elif how == "robot_self":
        M.robot_id = a.id
    elif how == "robot_bad":
        M.robot_id = draw(one_of(pick([0, -2, validate.MAX_ROBOT_ID + 1, 2**63]), BAD_INT))
    elif how == "version":
        M.version = draw(one_of(pick([-1, a.round + 2, 10**12]), BAD_INT))
    elif how == "not_map":
        return draw(pick([None, {"x": 1}, "map", 3, M.x]))
    elif how == "kinds_len":
        M.kinds = M.kinds[:-1]
    elif how == "ids_type":
        M.ids = M.ids.astype(draw(pick([np.float64, np.int32, np.uint64])))
    return M


def corrupt_coverage(draw, c: PackedPieces):
    c = PackedPieces(
        c.source_ids.copy(), c.polygon_offsets.copy(), c.ring_offsets.copy(), c.coords.copy()
    )
    how = draw(
        pick(
            [
                "coord_nan",
                "coord_odd",
                "coord_huge",
                "open_ring",
                "short_ring",
                "ring_off",
                "poly_off",
                "source",
                "dtype",
                "not_array",
                "version",
                "not_packed",
                "empty_offsets",
            ]
        )
    )
    version = 3
    if how == "coord_nan":
        c.coords[draw(ints(0, c.coords.size - 1))] = draw(pick([np.nan, np.inf]))
    elif how == "coord_odd":
        c.coords = c.coords[:-1]
    elif how == "coord_huge":
        c.coords[4] = 1e9
    elif how == "open_ring":
        c.coords[0] += 0.5
    elif how == "short_ring":
        c.ring_offsets[1] = 3
    elif how == "ring_off":
        c.ring_offsets[-1] += draw(pick([1, -1, 100]))
    elif how == "poly_off":
        c.polygon_offsets = draw(
            pick([c.polygon_offsets[:-1], c.polygon_offsets + 1, c.polygon_offsets[::-1].copy()])
        )
    elif how == "source":
        c.source_ids[0] = draw(pick([0, -1, validate.MAX_ROBOT_ID + 1]))
    elif how == "dtype":
        c.ring_offsets = c.ring_offsets.astype(np.float64)
    elif how == "not_array":
        c.coords = c.coords.tolist()
    elif how == "version":
        version = draw(one_of(pick([-1]), BAD_INT))
    elif how == "not_packed":
        c = draw(pick(["coverage", 5, [1, 2]]))
    elif how == "empty_offsets":
        c.ring_offsets = np.zeros(0, np.int64)
    return c, version


@st.composite
def replies(draw, a, good: MapReply):
    """(reply, clean reply, bad parts): the clean reply is ``good`` minus what is bad."""
    M = good.maps[0]
    maps, clean_maps, n_bad = [], [], 0
    with_good = draw(BOOL)
    n_corrupt = draw(ints(0, 3))
    corrupted = [corrupt_map(draw, M, a) for _ in range(n_corrupt)]
    if with_good:
        maps.append(M.copy())
        clean_maps.append(M.copy())
        if draw(ints(0, 8)) == 0:  # the same robot's map twice: both refused
            maps.append(M.copy())
            clean_maps, n_bad = [], 2
    at = draw(ints(0, len(maps)))
    maps[at:at] = corrupted
    n_bad += n_corrupt
    cov, version, clean_cov = None, -1, None
    if draw(BOOL):
        if draw(BOOL):
            cov, version = good.coverage, good.coverage_version
            clean_cov = cov
        else:
            cov, version = corrupt_coverage(draw, good.coverage)
            n_bad += 1
    reply = MapReply(True, "", maps, cov, version)
    clean = MapReply(True, "", clean_maps, clean_cov, good.coverage_version if clean_cov else -1)
    return reply, clean, n_bad


def test_fuzz_replies(scene):
    """Bad maps / coverage in a reply are refused one by one; the rest is as if alone."""
    base = scene.a
    cache = {}

    def clean_state(clean):
        key = (len(clean.maps), clean.coverage is not None)
        if key not in cache:
            c = fresh(base)
            c.receive(2, copy.deepcopy(clean))
            c.fused_map()
            cache[key] = (state(c), c.stats.rejected)
        return cache[key]

    counted = COUNTS.copy()

    @settings(max_examples=1000 * SCALE, **FUZZ)
    @given(replies(base, scene.reply))
    def run(arg):
        reply, clean, n_bad = arg
        core = fresh(base)
        core.receive(2, reply)
        F = core.fused_map()
        assert np.all(np.isfinite(F.x)) and np.all(np.isfinite(F.P))
        want, rejected = clean_state(clean)
        assert state(core) == want
        assert core.stats.rejected - rejected == n_bad
        COUNTS["maps/tried"] += len(reply.maps)
        COUNTS["maps/rejected"] += len(reply.maps) - len(clean.maps)
        COUNTS["coverage/tried"] += reply.coverage is not None
        COUNTS["coverage/rejected"] += reply.coverage is not None and clean.coverage is None

    run()
    check_counts("test_fuzz_replies", counted)


BAD_ENVELOPES = one_of(
    st.tuples(pick([1, 0, 99, -2, "2", None, 2.0, True, 10**9]), st.just("good")),
    st.tuples(
        st.just(2),
        pick(
            [
                None,
                5,
                "reply",
                types.SimpleNamespace(answered=True),
                MapReply(1, "", []),
                MapReply(None, "", []),
                MapReply("yes", "", []),
                MapReply(True, "", None),
                MapReply(True, "", "maps"),
                MapReply(True, "", 5),
                MapReply(True, "", {"a": 1}),
                MapReply(False, "", ["unanswered with maps"]),
                MapReply(True, "", [None] * (validate.MAX_MAPS + 1)),
            ]
        ),
    ),
)


def test_fuzz_reply_envelopes(scene):
    """A bad sender or envelope refuses the whole reply and changes nothing."""
    core = fresh(scene.a)
    before = state(core)

    counted = COUNTS.copy()

    @settings(max_examples=500 * SCALE, **FUZZ)
    @given(BAD_ENVELOPES)
    def run(arg):
        sender, reply = arg
        if isinstance(reply, str) and reply == "good":
            reply = copy.deepcopy(scene.reply)
        n = core.stats.rejected
        core.receive(sender, reply)
        assert core.stats.rejected == n + 1
        assert state(core) == before
        COUNTS["replies/tried"] += 1
        COUNTS["replies/rejected"] += 1

    run()
    check_counts("test_fuzz_reply_envelopes", counted)
    n = core.stats.rejected
    core.receive(2, copy.deepcopy(scene.reply))  # still takes a good one
    assert core.stats.rejected == n


@st.composite
def polygons(draw):
    """Sound arrays of random, often invalid polygons: bow ties, spikes, holes outside
    their shell, repeated or collinear points, coordinates up to 1e5 m."""
    rng = np.random.default_rng(draw(ints(0, 2**32 - 1)))
    sources, poly_off, ring_off, coords = [], [0], [0], []
    for _ in range(draw(ints(1, 3))):
        n_rings = draw(ints(1, 3))
        for _ in range(n_rings):
            k = draw(ints(3, 8))
            mode = draw(pick(["random", "same", "line", "far", "square"]))
            if mode == "random":
                pts = rng.normal(scale=5.0, size=(k, 2))
            elif mode == "same":
                pts = np.repeat(rng.normal(size=(1, 2)), k, axis=0)
            elif mode == "line":
                pts = np.c_[np.linspace(0, 1, k), np.linspace(0, 2, k)]
            elif mode == "far":
                pts = rng.normal(scale=1e5, size=(k, 2))
            else:
                pts = rng.uniform(-3, 3, size=(1, 2)) + np.array([[0, 0], [1, 0], [1, 1], [0, 1]])
            pts = np.vstack([pts, pts[:1]])
            coords.extend(pts.ravel().tolist())
            ring_off.append(ring_off[-1] + len(pts))
        poly_off.append(poly_off[-1] + n_rings)
        sources.append(draw(pick([2, 1, 3])))
    return PackedPieces(
        np.array(sources, np.int64),
        np.array(poly_off, np.int64),
        np.array(ring_off, np.int64),
        np.array(coords),
    )


def test_fuzz_coverage_geometry(scene):
    """Well-formed arrays of ill-formed polygons: refused unchanged, or taken in and
    relayed on in a form that passes the same checks."""

    counted = COUNTS.copy()

    @settings(max_examples=400 * SCALE, **FUZZ)
    @given(polygons(), ints(0, 100))
    def run(packed, version):
        core = fresh(scene.a)
        before, n = state(core), core.stats.rejected
        core.receive(2, MapReply(True, "", [], packed, version))
        COUNTS["coverage/tried"] += 1
        if core.stats.rejected > n:
            COUNTS["coverage/rejected"] += 1
            assert state(core) == before
        core.neighbours = (2, 3)
        reply = core.handle_request(MapRequest(3, hard=True))
        if reply.coverage is not None:
            validate.coverage(reply.coverage, reply.coverage_version)

    run()
    check_counts("test_fuzz_coverage_geometry", counted)


# ---------------------------------------------------------------- validate_map / fuse
@st.composite
def random_map(draw, robot_id=None):
    """A valid map of random size and values (random PSD covariance)."""
    rid = robot_id or draw(ints(1, 6))
    unique_mod = draw(pick([3, 4]))  # two maps may disagree on what is unique
    seed = draw(ints(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    lids = draw(st.lists(ints(1, 12), max_size=6, unique=True))
    others = draw(st.lists(ints(1, 6).filter(lambda r: r != rid), max_size=2, unique=True))
    ids = (
        [entries.origin_id(rid)]
        + lids
        + [entries.sighting_id(o, 3, 1 + (o + rid) % 6) for o in others]
    )
    kinds = (
        [entries.ORIGIN]
        + [entries.UNIQUE_LANDMARK if lid % unique_mod == 0 else entries.LANDMARK for lid in lids]
        + [entries.SIGHTING] * len(others)
    )
    m = len(ids)
    n = 3 + 2 * m
    A = rng.normal(size=(n, draw(ints(1, n)))) * draw(pick([1e-3, 0.1, 1.0]))
    P = A @ A.T
    P[3:5, :] = 0.0
    P[:, 3:5] = 0.0
    x = rng.normal(scale=5.0, size=n)
    x[2] = rng.uniform(-math.pi, math.pi)
    x[3:5] = 0.0
    return GaussianMap(rid, draw(ints(0, 40)), x, P, ids, kinds, np.abs(rng.normal(size=(m, 3))))


# Each corruption of mangled_map: (array, mode) -> the rule it breaks, and whose rule it is:
# "map" = fusion.validate_map's own (sizes, non-finite, duplicate ids, unknown kind, id sign
# for its kind, P symmetric and PSD, own origin), "input" = only validate.gaussian_map's
# (id decoding, heading, coordinate, variance and size limits), None = harmless: the map
# stays valid. Every rule holds whatever the other corruption of the same map did (each
# touches other entries or breaks a rule the other cannot undo).
CORRUPTIONS = {
    "ids": {
        "random": "map",  # random ids, random count: no own origin (and sizes differ)
        "dup": "map",  # an id repeated
        "sign": "map",  # an id of the wrong sign for its kind
        "bad_sighting": "input",  # a sighting id that names no robot
        "renumber": None,  # landmarks renumbered to unused ids
    },
    "kinds": {
        "size": "map",
        "unknown": "map",  # a kind above SIGHTING
        "origin_landmark": "map",  # the own origin (id < 0) as a landmark
        "origin_sighting": "input",  # the own origin's id is no sighting id
        "sighting_origin": "input",  # a sighting's id is no origin id
        "flip": None,  # landmark <-> unique landmark
    },
    "shapes": {
        "size": "map",
        "nonfinite": "map",
        "negative": "input",  # a negative radius
        "huge": "input",  # a size above MAX_SIZE
        "values": None,
    },
    "x": {
        "size": "map",
        "nonfinite": "map",
        "heading": "input",  # outside [-pi, pi]
        "far": "input",  # a coordinate beyond MAX_COORD
        "values": None,
    },
    "P": {
        "shape": "map",
        "nonfinite": "map",
        "asym": "map",
        "negative": "map",  # a negative diagonal element: not PSD
        "huge": "input",  # an element above MAX_VARIANCE (symmetric, PSD)
        "values": None,  # another PSD covariance
    },
}
CORRUPTION_MODES = {name: sorted(modes) for name, modes in CORRUPTIONS.items()}


def _corrupt_ids(draw, M, rng, mode):
    m = M.m
    sightings = [k for k in range(m) if M.kinds[k] == entries.SIGHTING]
    if mode == "dup" and m < 2 or mode == "bad_sighting" and not sightings:
        mode = "sign"  # not applicable to this map: another defect of the same rule set
    ids = M.ids.copy()
    if mode == "random":  # |id| >= 7 > every robot id drawn: never the own origin -rid
        size = draw(ints(0, 12))
        M.ids = rng.integers(7, 2**62, size=size) * rng.choice([-1, 1], size=size)
        return mode
    if mode == "dup":
        k = draw(ints(1, m - 1))
        ids[k] = ids[k - 1]
    elif mode == "sign":
        k = draw(ints(0, m - 1))
        ids[k] = -ids[k]
    elif mode == "bad_sighting":  # decodes to robot 0 (and is no origin id either)
        ids[sightings[0]] = -(10**18) - draw(ints(0, 10**6))
    else:  # renumber: landmarks to ids no map uses (1..12 are the drawn ones)
        for k in range(m):
            if entries.is_landmark_kind(int(M.kinds[k])):
                ids[k] += draw(pick([100, 10**6, 2**61]))
    M.ids = ids
    return mode


def _corrupt_kinds(draw, M, rng, mode):
    m = M.kinds.size  # == M.m unless ids changed size (then the map is broken already)
    sightings = [k for k in range(m) if M.kinds[k] == entries.SIGHTING]
    landmarks = [k for k in range(m) if entries.is_landmark_kind(int(M.kinds[k]))]
    if mode == "sighting_origin" and not sightings:
        mode = "origin_sighting"
    kinds = M.kinds.copy()
    origin = M.index().get(entries.origin_id(M.robot_id), 0)
    if mode == "size":
        size = draw(ints(0, m + 3).filter(lambda s: s != m))
        kinds = rng.integers(0, 4, size=size).astype(np.uint8)
    elif mode == "unknown":
        kinds[draw(ints(0, m - 1))] = draw(ints(entries.SIGHTING + 1, 255))
    elif mode == "origin_landmark":
        kinds[origin] = draw(pick([entries.LANDMARK, entries.UNIQUE_LANDMARK]))
    elif mode == "origin_sighting":
        kinds[origin] = entries.SIGHTING
    elif mode == "sighting_origin":
        kinds[sightings[0]] = entries.ORIGIN
    else:  # flip
        for k in landmarks:
            if draw(BOOL):
                kinds[k] = entries.LANDMARK + entries.UNIQUE_LANDMARK - kinds[k]
    M.kinds = kinds
    return mode


def _corrupt_shapes(draw, M, rng, mode):
    m = len(M.shapes)  # as in _corrupt_kinds
    shapes = M.shapes.copy()
    if mode == "size":
        shapes = rng.normal(size=(draw(ints(0, m + 3).filter(lambda s: s != m)), 3))
    elif mode == "nonfinite":
        shapes[draw(ints(0, m - 1)), draw(ints(0, 2))] = draw(pick([np.nan, np.inf, -np.inf]))
    elif mode == "negative":
        shapes[draw(ints(0, m - 1)), 0] = -draw(floats(1e-9, 1e3))
    elif mode == "huge":
        shapes[draw(ints(0, m - 1)), draw(ints(0, 2))] = draw(pick([1, -1])) * draw(
            floats(validate.MAX_SIZE * (1 + 1e-9), 1e300)
        )
    else:  # values: radius >= 0, half extents of either sign, all within MAX_SIZE
        scale = draw(pick([1e-3, 1.0, 1e3]))
        shapes = np.clip(rng.normal(size=(m, 3)) * scale, -9e3, 9e3)
        shapes[:, 0] = np.abs(shapes[:, 0])
    M.shapes = shapes
    return mode


def _corrupt_x(draw, M, rng, mode):
    n = M.n  # after any change of ids: the size the ids call for
    x = M.x.copy() if M.x.shape == (n,) else np.zeros(n)
    if mode == "size":
        x = rng.normal(size=draw(ints(0, n + 4).filter(lambda s: s != n)))
    elif mode == "nonfinite":
        x[draw(ints(0, n - 1))] = draw(pick([np.nan, np.inf, -np.inf]))
    elif mode == "heading":
        x[2] = draw(pick([1, -1])) * (math.pi + draw(floats(1e-6, 1e6)))
    elif mode == "far":
        x[draw(ints(0, n - 1).filter(lambda i: i != 2))] = draw(pick([1, -1])) * draw(
            floats(validate.MAX_COORD * (1 + 1e-9), 1e300)
        )
    else:  # values
        x = np.clip(rng.normal(size=n) * draw(pick([1.0, 1e3, 1e5])), -9e5, 9e5)
        x[2] = rng.uniform(-math.pi, math.pi)
    M.x = x
    return mode


def _corrupt_P(draw, M, rng, mode):
    n = M.n
    P = M.P.copy() if M.P.shape == (n, n) else np.eye(n)
    scale = max(1.0, float(np.max(np.abs(P))))
    i, j = draw(ints(0, n - 1)), draw(ints(0, n - 1))
    if mode == "shape":
        shape = draw(pick(["rows", "cols", "flat", "random"]))
        P = {
            "rows": lambda: P[:-1],
            "cols": lambda: P[:, :-1],
            "flat": lambda: P.reshape(-1),
            "random": lambda: rng.normal(size=(n + draw(ints(1, 3)), draw(ints(0, 12)))),
        }[shape]()
    elif mode == "nonfinite":
        P[i, j] = P[j, i] = draw(pick([np.nan, np.inf, -np.inf]))
    elif mode == "asym":  # well above validate_map's tolerance of 1e-9 * scale
        j = (i + draw(ints(1, n - 1))) % n
        P[i, j] += draw(pick([1, -1])) * scale * draw(floats(1e-6, 1e3))
    elif mode == "negative":  # e_i^T P e_i < 0: an eigenvalue below -1e-9 * scale
        P[i, i] = -scale * draw(floats(1e-6, 1e3))
    elif mode == "huge":
        P = P + draw(floats(2 * validate.MAX_VARIANCE, 1e100)) * np.eye(n)
    else:  # values
        A = rng.normal(size=(n, draw(ints(1, n)))) * draw(pick([1e-3, 1.0, 1e3]))
        P = A @ A.T
        P = 0.5 * (P + P.T)
    M.P = P
    return mode


@st.composite
def mangled_map(draw):
    """``(map, breaks)``: a valid random map, with up to two of its arrays changed;
    ``breaks`` maps each change that makes it invalid to whose rule it breaks ("map":
    validate_map's, "input": validate.gaussian_map's alone). No entry: a valid map."""
    M = draw(random_map())
    breaks = {}
    # sorted: a set of strings iterates in hash-seed order (PYTHONHASHSEED); ids first, as
    # the other arrays' sizes follow from them
    names = draw(sets(pick(sorted(CORRUPTIONS)), max_size=2))
    for name in [a for a in ("ids", "kinds", "shapes", "x", "P") if a in names]:
        rng = np.random.default_rng(draw(ints(0, 2**32 - 1)))
        corrupt = {
            "ids": _corrupt_ids,
            "kinds": _corrupt_kinds,
            "shapes": _corrupt_shapes,
            "x": _corrupt_x,
            "P": _corrupt_P,
        }[name]
        mode = corrupt(draw, M, rng, draw(pick(CORRUPTION_MODES[name])))
        level = CORRUPTIONS[name][mode]
        if level is not None:
            breaks[f"{name}/{mode}"] = level
    return M, breaks


def test_fuzz_validate_map(scene):
    """validate_map raises MapError or passes, never anything else. A map the strategy
    broke by one of validate_map's rules is refused by validate_map; one broken only by
    validate.gaussian_map's passes validate_map and is refused (InputError) by that; every
    map left valid passes both."""
    kinds = Counter()

    counted = COUNTS.copy()

    @settings(max_examples=1000 * SCALE, **FUZZ)
    @given(mangled_map())
    def run(arg):
        M, breaks = arg
        COUNTS["validate_map/tried"] += 1
        kinds["map" if "map" in breaks.values() else "input" if breaks else "valid"] += 1
        try:
            validate_map(M)
        except MapError as exc:
            assert "map" in breaks.values(), f"valid by validate_map's rules, refused: {exc}"
            COUNTS["validate_map/rejected"] += 1
            return
        assert "map" not in breaks.values(), f"{breaks} passed validate_map"
        try:
            validate.gaussian_map(M, 99, 50)
        except validate.InputError as exc:
            assert breaks, f"a valid map refused: {exc}"
            COUNTS["validate_map/rejected"] += 1
            return
        assert not breaks, f"{breaks} passed validate_map and validate.gaussian_map"

    run()
    check_counts("test_fuzz_validate_map", counted)
    # each class came up often enough that the assertions above mean something
    assert min(kinds["map"], kinds["input"], kinds["valid"]) >= 50 * SCALE, kinds


def test_fuzz_fuse(scene):
    """fuse of two valid maps: None, a finite symmetric PSD map, or MapError (kind clash)."""

    counted = COUNTS.copy()

    @settings(max_examples=600 * SCALE, **FUZZ)
    @given(random_map(robot_id=1), random_map(robot_id=2))
    def run(F, M):
        COUNTS["fuse/tried"] += 1
        try:
            result = fuse(F, M)
        except MapError:
            COUNTS["fuse/rejected"] += 1
            assert validate.kind_conflicts(M, validate.known_kinds([(F.ids, F.kinds)]))
            return
        if result is None:
            return
        G = result[0]
        assert np.all(np.isfinite(G.x)) and np.all(np.isfinite(G.P))
        np.testing.assert_array_equal(G.P, G.P.T)
        scale = max(1.0, float(np.max(np.abs(G.P))))
        assert np.linalg.eigvalsh(G.P)[0] > -1e-9 * scale

    run()
    check_counts("test_fuzz_fuse", counted)


# ---------------------------------------------------------------- through a real node
I64 = st.integers(-(2**63), 2**63 - 1)
F64 = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), pick([0.0, 1.0, -2.5, 0.3, 1e308, -1e-308])
)
U8 = st.integers(0, 255)


@st.composite
def det_msg(draw):
    from maslam_msgs_py.msg import Detection

    d = Detection()
    if draw(BOOL):  # plausible
        d.kind = draw(pick([0, 0, 0, 1]))
        d.id = draw(pick([2, 3, 7, 9]))
        d.dx, d.dy = draw(floats(-4.0, 4.0)), draw(floats(-4.0, 4.0))
        d.radius = draw(pick([0.0, 0.3, 0.2]))
        d.unique = d.id == 3 and d.kind == 0
    else:  # anything the message can carry
        d.kind, d.id, d.unique = draw(U8), draw(I64), draw(BOOL)
        d.dx, d.dy, d.radius = draw(F64), draw(F64), draw(F64)
        d.half_extent_x, d.half_extent_y = draw(F64), draw(F64)
    return d


NB_IDS = st.lists(one_of(pick([2, 2, 1, 0, -1, validate.MAX_ROBOT_ID + 1]), I64), max_size=4)


@st.composite
def map_msg(draw, good_msg):
    """A MapState: the good one, one with a field replaced, or random arrays."""
    from maslam_msgs_py.msg import MapState

    m = copy.deepcopy(good_msg)
    how = draw(
        pick(
            ["good", "x", "covariance", "ids", "kinds", "shapes", "robot_id", "version", "random"]
        )
    )
    if how in ("x", "covariance", "shapes"):
        a = np.array(getattr(m, how), dtype=float)
        if a.size and draw(BOOL):
            a[draw(ints(0, a.size - 1))] = draw(F64)
        else:
            a = np.resize(a, draw(ints(0, a.size + 3)))
        setattr(m, how, a.tolist())
    elif how == "ids":
        ids = np.array(m.ids, dtype=np.int64)
        ids[draw(ints(0, ids.size - 1))] = draw(I64)
        m.ids = ids.tolist()
    elif how == "kinds":
        k = bytearray(m.kinds)
        k[draw(ints(0, len(k) - 1))] = draw(U8)
        m.kinds = bytes(k)
    elif how == "robot_id":
        m.robot_id = draw(I64)
    elif how == "version":
        m.version = draw(I64)
    elif how == "random":
        m = MapState()
        m.robot_id, m.version = draw(pick([2, 3])), draw(ints(0, 3))
        n_ids = draw(ints(0, 3))
        m.ids = draw(st.lists(I64, min_size=n_ids, max_size=n_ids))
        m.kinds = bytes(draw(st.lists(U8, min_size=n_ids, max_size=n_ids)))
        n = 3 + 2 * n_ids
        m.x = draw(st.lists(F64, min_size=n, max_size=n))
        m.covariance = np.random.default_rng(draw(ints(0, 1000))).normal(size=n * n).tolist()
        m.shapes = [0.0] * (3 * n_ids)
    return m


def test_fuzz_node(ros_domain):
    """A few hundred malformed turns, requests and peer replies through slam_robot."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter
    from maslam_msgs_py.msg import Detection, MapState
    from maslam_msgs_py.srv import GetMap, GetReport, TakeTurn
    from maslam_robot.ros.conversions import (
        map_from_msg,
        map_to_msg,
        reply_from_msg,
        request_from_msg,
    )
    from maslam_robot.ros.node import SlamRobotNode

    counted = COUNTS.copy()
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    node = SlamRobotNode(
        context=context,
        namespace="/robot1",
        parameter_overrides=[
            # generous: under load a call to the fake peer must not time out (the twin never does)
            Parameter("robot_id", value=1),
            Parameter("exchange_timeout", value=2.0),
            Parameter("command_kinds", value=["move", "turn"]),
            Parameter("command_amounts", value=[0.5, 0.3]),
            Parameter("repeat", value=True),
        ],
    )
    # robot 2: a fake peer whose get_map answers whatever the test sets
    peer = rclpy.create_node("slam_robot", namespace="/robot2", context=context)
    peer_core = RobotCore(config_from_params({"robot_id": 2}))
    peer_core.take_turn(
        0,
        [
            types.SimpleNamespace(
                kind=0,
                id=3,
                unique=True,
                dx=1.0,
                dy=0.5,
                radius=0.0,
                half_extent_x=0.0,
                half_extent_y=1.0,
            )
        ],
        [],
    )
    good_map = map_to_msg(peer_core.own_map(), MapState)
    served = {"response": None}

    def serve(request, response):
        r = served["response"]
        return r if r is not None else response

    peer.create_service(GetMap, "get_map", serve)
    probe = rclpy.create_node("probe", context=context)
    for n in (node, peer, probe):
        executor.add_node(n)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    turn = probe.create_client(TakeTurn, "/robot1/take_turn")
    get_map = probe.create_client(GetMap, "/robot1/get_map")
    report = probe.create_client(GetReport, "/robot1/get_report")

    def call(client, req):
        assert client.wait_for_service(timeout_sec=10.0)
        future = client.call_async(req)
        done = threading.Event()
        future.add_done_callback(lambda _f: done.set())
        assert done.wait(10.0), "no answer"
        return future.result()

    class Mirror:
        """What RosPeers does with the fake's response, for the twin core."""

        def request(self, rid, _req):
            if rid != 2:
                return None
            try:
                return reply_from_msg(served["response"] or GetMap.Response())
            except ValueError as exc:
                twin_box[0].reject(f"malformed reply from robot {rid}: {exc}")
                return MapReply(False, str(exc))

    twin_box = [None]

    def twin():
        with node.lock:
            t = copy.deepcopy(node.core)
        t.on_reject = None
        twin_box[0] = t
        return t

    def check_same(t):
        with node.lock:
            node.core.fused_map()  # origin_how is derived with the fused map: on both
            t.fused_map()
            if state(node.core) != state(t):
                a, b = node.core, t
                diff = [
                    k
                    for k in vars(a)
                    if k not in _CACHES
                    and pickle.dumps(getattr(a, k)) != pickle.dumps(getattr(b, k))
                ]
                diff += [k for k in vars(a.stats) if getattr(a.stats, k) != getattr(b.stats, k)]
                raise AssertionError(
                    f"node and twin differ in {diff}: "
                    f"{a.stats.rejected_reasons[-3:]} / {b.stats.rejected_reasons[-3:]}"
                )
            assert node.core.stats.rejected == t.stats.rejected
            assert np.all(np.isfinite(node.core.ekf.x)) and np.all(np.isfinite(node.core.ekf.P))

    try:
        # a few valid turns with an exchange, so there is state to protect
        for r in range(3):
            req = TakeTurn.Request()
            req.round = r
            d = Detection()
            d.kind, d.id, d.dx, d.dy, d.radius = 0, 7, 1.0, 2.0, 0.3
            req.detections.detections = [d]
            req.neighbours.robot_ids = [2]
            served["response"] = None
            assert call(turn, req).ok
        next_round = [3]

        @settings(max_examples=150 * SCALE, **FUZZ)
        @given(
            st.lists(det_msg(), max_size=6),
            NB_IDS,
            one_of(pick(["next", "next", "next", "old"]), I64),
        )
        def fuzz_turns(dets, nbs, rnd):
            req = TakeTurn.Request()
            req.round = (
                {"next": next_round[0], "old": next_round[0] - 1}.get(rnd, rnd)
                if isinstance(rnd, str)
                else rnd
            )
            req.detections.detections = dets
            req.neighbours.robot_ids = nbs
            served["response"] = GetMap.Response()  # unanswered: "nothing new"
            t = twin()
            try:
                t.take_turn(req.round, dets, nbs, Mirror())
                twin_ok = True
            except validate.InputError:
                twin_ok = False
            resp = call(turn, req)
            COUNTS["node/turns/tried"] += 1
            if not resp.ok:
                COUNTS["node/turns/rejected"] += 1
                assert resp.message.startswith("rejected: ")
            assert resp.ok == twin_ok
            if resp.ok:
                next_round[0] = req.round + 1
            check_same(t)

        fuzz_turns()

        # requests: robot 2 is a neighbour from here on
        req = TakeTurn.Request()
        req.round = next_round[0]
        req.neighbours.robot_ids = [2]
        served["response"] = GetMap.Response()
        assert call(turn, req).ok
        current = next_round[0]
        next_round[0] += 1

        def mostly(valid, other):  # 3 in 4 draws plausible, so the accept path runs too
            return st.tuples(ints(0, 3), valid, other).map(lambda t: t[2] if t[0] == 3 else t[1])

        @settings(max_examples=150 * SCALE, **FUZZ)
        @given(
            mostly(pick([2, 2, 2, 2, 1, 3, 0]), I64),
            BOOL,
            mostly(pick([-1, -1, current, current - 1, current + 5]), I64),
            ints(0, 3),
            st.lists(mostly(pick([3, 5, 7]), I64), max_size=3),
            st.lists(mostly(pick([0, 1, 40]), I64), max_size=3),
            st.lists(mostly(pick([1, 3]), I64), max_size=3),
            mostly(pick([-1, 0]), I64),
            pick([False, False, False, True]),
        )
        def fuzz_requests(rid, hard, sighting, k, have_ids, versions, counts, since, ragged):
            if not ragged:  # consistent lengths, unique ids: the values get checked too
                have_ids = list(dict.fromkeys(have_ids + [3, 5, 7]))[:k]
                versions, counts = ((v * 3)[:k] for v in (versions or [0], counts or [1]))
            req = GetMap.Request()
            req.requester_id, req.hard, req.sighting_round = rid, hard, sighting
            req.have_robot_ids, req.have_versions, req.have_entry_counts = (
                have_ids,
                versions,
                counts,
            )
            req.coverage_since = since
            t = twin()
            try:
                t.handle_request(request_from_msg(req))
            except ValueError as exc:
                t.reject(f"malformed request: {exc}")
            resp = call(get_map, req)
            COUNTS["node/requests/tried"] += 1
            if resp.reason.startswith(("rejected", "malformed")):
                COUNTS["node/requests/rejected"] += 1
                assert not resp.answered
            for m in resp.maps:
                validate_map(map_from_msg(m))
            check_same(t)

        fuzz_requests()

        # peer replies: robot 1 asks robot 2 in its turn and gets the fake's answer
        @settings(max_examples=120 * SCALE, **FUZZ)
        @given(
            st.lists(map_msg(good_map), max_size=3),
            BOOL,
            st.lists(I64, max_size=3),
            st.lists(F64, max_size=8),
        )
        def fuzz_replies(maps, answered, offsets, coords):
            resp = GetMap.Response()
            resp.answered, resp.maps = answered, maps
            resp.coverage.source_ids = [2] if offsets else []
            resp.coverage.polygon_offsets = offsets[:2]
            resp.coverage.ring_offsets = offsets
            resp.coverage.coords = coords
            served["response"] = resp
            req = TakeTurn.Request()
            req.round = next_round[0]
            req.neighbours.robot_ids = [2]
            t = twin()
            t.take_turn(req.round, [], [2], Mirror())
            out = call(turn, req)
            assert out.ok, out.message
            next_round[0] += 1
            COUNTS["node/replies/tried"] += 1
            check_same(t)

        before = node.core.stats.rejected
        fuzz_replies()
        COUNTS["node/replies/rejected"] = node.core.stats.rejected - before

        # still serving: a valid turn, a valid request, the report
        req = TakeTurn.Request()
        req.round = next_round[0]
        d = Detection()
        d.kind, d.id, d.dx, d.dy, d.radius = 0, 7, 1.0, 2.0, 0.3
        req.detections.detections = [d]
        req.neighbours.robot_ids = [2]
        served["response"] = None
        out = call(turn, req)
        assert out.ok and out.command.kind in (1, 2)
        ask = GetMap.Request()
        ask.requester_id, ask.hard, ask.sighting_round, ask.coverage_since = 2, True, -1, -1
        reply = call(get_map, ask)
        assert reply.answered and map_from_msg(reply.maps[0]).robot_id == 1
        validate_map(map_from_msg(reply.maps[0]))
        rep = call(report, GetReport.Request())
        stats = json.loads(rep.stats_json)
        assert stats["rejected"] == node.core.stats.rejected > 0
    finally:
        executor.shutdown()
        for n in (node, peer, probe):
            n.destroy_node()
        rclpy.shutdown(context=context)
    check_counts("test_fuzz_node", counted)
