"""maslam_robot.auth, the pure part of a run's authentication: canonical bytes as its
docstring tabulates them (checked against bytes built here by hand), one encoding per
content whatever the container, every field under the mac, HMAC-SHA256 against hashlib,
and the guard's refusals (another run, no or a wrong key, a replay) counted, with
replies bound to their request. Key files are written 0600 and refused when others can
read them."""

import array
import hashlib
import hmac
import math
import os
import stat
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from maslam_msgs_py.msg import Detection, MapState
from maslam_msgs_py.srv import GetMap, GetReport, TakeTurn

from maslam_robot import auth
from maslam_robot.auth import MessageGuard

KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))


# ------------------------------------------------------------------ canonical bytes
def u64(n):
    return n.to_bytes(8, "little")


def s_(text):
    b = text.encode()
    return b"s" + u64(len(b)) + b


def test_canonical_bytes_follow_the_documented_table():
    message = {
        "mac": b"\xff" * 32,  # left out
        "round": 3,
        "ok": True,
        "amount": -0.5,
        "name": "r\u00e9",
        "ids": [7, -2],
        "x": array.array("d", [1.5]),
        "none": None,
        "empty": [],
        "rows": [{"a": 1}],
    }
    fields = sorted(k for k in message if k != "mac")
    by_hand = {
        "round": b"i" + (3).to_bytes(16, "little", signed=True),
        "ok": b"b\x01",
        "amount": b"f" + struct.pack("<d", -0.5),
        "name": s_("r\u00e9"),
        "ids": b"I" + u64(2) + struct.pack("<qq", 7, -2),
        "x": b"F" + u64(1) + struct.pack("<d", 1.5),
        "none": b"n",
        "empty": b"L" + u64(0),
        "rows": b"L" + u64(1) + b"M" + u64(1) + s_("a") + b"i" + (1).to_bytes(16, "little"),
    }
    bound = bytes([1, 2])
    expected = (
        auth.MAGIC
        + s_("GetMap.Response")
        + b"I" + u64(2) + struct.pack("<qq", 1, 2)
        + b"M" + u64(len(fields))
        + b"".join(s_(k) + by_hand[k] for k in fields)
    )  # fmt: skip
    assert auth.canonical_bytes("GetMap.Response", message, bound) == expected
    assert auth.sign(KEY, "GetMap.Response", message, bound) == (
        hmac.new(KEY, expected, hashlib.sha256).digest()
    )


def test_one_encoding_per_content_whatever_the_container():
    ints = [3, 0, 255]
    for same in (
        array.array("q", ints),
        array.array("B", ints),
        np.array(ints, dtype=np.int64),
        np.array(ints, dtype=np.uint8),
        bytes(ints),
    ):
        assert auth.canonical_bytes("m", {"v": same}) == auth.canonical_bytes("m", {"v": ints})
    floats = [0.25, -1e300, 3.0]
    for same in (array.array("d", floats), np.array(floats), np.array(floats).reshape(3, 1)):
        assert auth.canonical_bytes("m", {"v": same}) == auth.canonical_bytes("m", {"v": floats})
    empty = auth.canonical_bytes("m", {"v": []})
    for same in (array.array("d"), np.zeros(0), b"", ()):
        assert auth.canonical_bytes("m", {"v": same}) == empty
    # ... and different contents differ, also where Python's == would not tell them apart
    differ = [[1, 2], [1.0, 2.0], [True, False], [1, 2.0], [[1], [2]], "12", 12, 12.0, True, 1]
    encodings = {auth.canonical_bytes("m", {"v": v}) for v in differ}
    assert len(encodings) == len(differ)
    assert auth.canonical_bytes("m", {"v": 0.0}) != auth.canonical_bytes("m", {"v": -0.0})
    assert auth.canonical_bytes("a", {"v": 1}) != auth.canonical_bytes("b", {"v": 1})


def test_values_that_cannot_be_signed_are_refused():
    with pytest.raises(ValueError):
        auth.canonical_bytes("m", {"v": 2**130})
    with pytest.raises(ValueError):
        auth.canonical_bytes("m", {"v": [2**63]})
    with pytest.raises(ValueError):
        auth.canonical_bytes("m", {"v": np.array([2**64 - 1], dtype=np.uint64)})
    with pytest.raises(TypeError):
        auth.canonical_bytes("m", {"v": object()})
    with pytest.raises(TypeError):
        auth.canonical_bytes("m", 5)  # not a message


def _strictly_equal(a, b) -> bool:
    """Equality that tells bool from int and -0.0 from 0.0 (what the bytes must tell)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, list):
        return len(a) == len(b) and all(_strictly_equal(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_strictly_equal(a[k], b[k]) for k in a)
    return a == b


values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=False)
    | st.text(max_size=4),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=2), inner, max_size=3)
    ),
    max_leaves=8,
)


def _fits(v) -> bool:
    """Lists of only ints must fit int64 to be signed (message fields are int64)."""
    if isinstance(v, list):
        if v and all(isinstance(x, int) and not isinstance(x, bool) for x in v):
            return all(-(2**63) <= x < 2**63 for x in v)
        return all(_fits(x) for x in v)
    if isinstance(v, dict):
        return all(_fits(x) for x in v.values())
    return True


@settings(max_examples=400, deadline=None)
@given(values, values)
def test_different_messages_never_share_their_bytes(a, b):
    if not (_fits(a) and _fits(b)):
        return
    same_bytes = auth.canonical_bytes("m", {"v": a}) == auth.canonical_bytes("m", {"v": b})
    # a list of only ints is signed as an int64 block, of only floats as a float64 one:
    # equal blocks mean equal numbers in the same order, so equal content
    assert same_bytes == _strictly_equal(a, b)


def take_turn_request():
    req = TakeTurn.Request()
    req.round = 4
    req.previous_missed = True
    d = Detection()
    d.kind, d.id, d.dx, d.dy, d.radius = Detection.KIND_LANDMARK, 3, 1.25, -0.5, 0.3
    req.detections.detections.append(d)
    req.detections.header.stamp.sec = 17
    req.detections.bumped = False
    req.neighbours.robot_ids = [2, 5]
    return req


def leaves(msg, prefix=()):
    """Paths to every scalar field of a ROS message (lists of messages walked too)."""
    for name in msg.get_fields_and_field_types():
        v = getattr(msg, name)
        if hasattr(v, "get_fields_and_field_types"):
            yield from leaves(v, prefix + (name,))
        elif isinstance(v, list):
            for i, item in enumerate(v):
                yield from leaves(item, prefix + (name, i))
        else:
            yield prefix + (name,)


def _get(msg, path):
    for p in path:
        msg = msg[p] if isinstance(p, int) else getattr(msg, p)
    return msg


def _set(msg, path, value):
    setattr(_get(msg, path[:-1]), path[-1], value)


def _changed(value):
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value + 0.5 if math.isfinite(value) else 0.0
    if isinstance(value, str):
        return value + "x"
    if isinstance(value, array.array):
        return list(value) + [1] if value.typecode != "d" else list(value) + [1.0]
    raise AssertionError(type(value))


def test_every_field_but_the_mac_is_under_it():
    req = take_turn_request()
    MessageGuard("run-a", KEY).sign_request("TakeTurn", req)
    mac = auth.sign(KEY, "TakeTurn.Request", req)
    assert bytes(req.mac) == mac
    paths = [p for p in leaves(req) if p != ("mac",)]
    assert ("detections", "detections", 0, "dx") in paths and ("seq",) in paths
    assert ("detections", "header", "stamp", "sec") in paths
    for path in paths:
        original = _get(req, path)
        _set(req, path, _changed(original))
        assert auth.sign(KEY, "TakeTurn.Request", req) != mac, path
        _set(req, path, original)
    req.mac = b"\x00" * 32
    assert auth.sign(KEY, "TakeTurn.Request", req) == mac


def test_a_signed_message_verifies_after_the_wire():
    """The receiver's copy (deserialised: arrays where the sender had lists or bytes)
    gives the sender's bytes."""
    from rclpy.serialization import deserialize_message, serialize_message

    reply = GetMap.Response()
    reply.answered = True
    state = MapState()
    state.ids = [4, -1]
    state.kinds = bytes([0, 2])
    state.x = np.arange(7, dtype=float)
    state.covariance = list(np.eye(7).reshape(-1))
    reply.maps = [state]
    reply.coverage.coords = [0.0, 1.0]
    request_mac = bytes(range(32))
    MessageGuard("run-a", KEY).sign_reply("GetMap", reply, request_mac)
    copy = deserialize_message(serialize_message(reply), GetMap.Response)
    assert auth.verify(KEY, "GetMap.Response", copy, copy.mac, request_mac)
    assert MessageGuard("run-a", KEY).check_reply("GetMap", "robot2", copy, request_mac) is None


def test_sign_is_hmac_sha256_and_verify_wants_the_exact_mac():
    msg = {"v": 1}
    data = auth.canonical_bytes("m", msg)
    mac = auth.sign(KEY, "m", msg)
    assert mac == hmac.new(KEY, data, hashlib.sha256).digest() and len(mac) == auth.MAC_BYTES
    assert auth.verify(KEY, "m", msg, mac)
    assert not auth.verify(OTHER_KEY, "m", msg, mac)
    assert not auth.verify(KEY, "m", msg, mac[:-1])
    assert not auth.verify(KEY, "m", msg, b"")
    assert not auth.verify(KEY, "m", msg, mac, bound_to=b"\x01")


# ------------------------------------------------------------------ the guard
def test_the_guard_accepts_its_run_and_refuses_the_rest_counting_why():
    testbed, robot = MessageGuard("run-a", KEY), MessageGuard("run-a", KEY)
    req = take_turn_request()
    testbed.sign_request("TakeTurn", req)
    assert req.run_id == "run-a" and req.seq == 1
    assert robot.check_request("TakeTurn", "testbed", req) is None
    # the same request again: a replay
    refusal = robot.check_request("TakeTurn", "testbed", req)
    assert refusal.reason == "replayed" and "seq 1 after 1" in refusal.detail
    # a newer one passes
    testbed.sign_request("TakeTurn", req)
    assert req.seq == 2 and robot.check_request("TakeTurn", "testbed", req) is None
    # altered after signing
    req.round += 1
    assert robot.check_request("TakeTurn", "testbed", req).reason == "unauthenticated"
    # signed with another key, or not at all
    MessageGuard("run-a", OTHER_KEY).sign_request("TakeTurn", req)
    assert robot.check_request("TakeTurn", "testbed", req).reason == "unauthenticated"
    unsigned = MessageGuard("run-a", None)
    unsigned.sign_request("TakeTurn", req)
    assert len(req.mac) == 0
    assert robot.check_request("TakeTurn", "testbed", req).reason == "unauthenticated"
    # another run, even signed with its own key (and with ours: the run id decides first)
    for key in (OTHER_KEY, KEY):
        MessageGuard("run-b", key).sign_request("TakeTurn", req)
        refusal = robot.check_request("TakeTurn", "testbed", req)
        assert refusal.reason == "foreign_run" and "'run-b'" in str(refusal)
    assert robot.refused_counts() == {"foreign_run": 2, "unauthenticated": 3, "replayed": 1}
    assert testbed.refused_counts() == {"foreign_run": 0, "unauthenticated": 0, "replayed": 0}


def test_replays_are_told_apart_per_sender_and_service():
    responder = MessageGuard("r", KEY)
    senders = {name: MessageGuard("r", KEY) for name in ("robot2", "robot3")}
    for _ in range(3):  # robot2 is three requests ahead of robot3
        senders["robot2"].sign_request("GetMap", GetMap.Request())
    for name, guard in senders.items():
        req = GetMap.Request()
        guard.sign_request("GetMap", req)
        assert responder.check_request("GetMap", name, req) is None, name
    report = GetReport.Request()
    senders["robot3"].sign_request("GetReport", report)  # seq 2, another service
    assert responder.check_request("GetReport", "robot3", report) is None
    assert responder.refused_counts()["replayed"] == 0


def test_a_reply_answers_its_own_request_only():
    asker, responder = MessageGuard("r", KEY), MessageGuard("r", KEY)
    first, second = GetMap.Request(), GetMap.Request()
    asker.sign_request("GetMap", first)
    asker.sign_request("GetMap", second)
    reply = GetMap.Response()
    reply.answered = True
    responder.sign_reply("GetMap", reply, first.mac)
    assert asker.check_reply("GetMap", "robot2", reply, first.mac) is None
    assert asker.check_reply("GetMap", "robot2", reply, second.mac).reason == "unauthenticated"
    forged = GetMap.Response()
    forged.answered = True
    MessageGuard("r", OTHER_KEY).sign_reply("GetMap", forged, first.mac)  # answers for robot2
    assert asker.check_reply("GetMap", "robot2", forged, first.mac).reason == "unauthenticated"
    MessageGuard("s", KEY).sign_reply("GetMap", forged, first.mac)
    assert asker.check_reply("GetMap", "robot2", forged, first.mac).reason == "foreign_run"
    assert asker.refused_counts() == {"foreign_run": 1, "unauthenticated": 2, "replayed": 0}


def test_without_a_key_only_the_run_id_is_checked():
    open_guard = MessageGuard("r", None)
    assert not open_guard.authenticated
    req = take_turn_request()
    req.run_id = "r"
    for _ in range(2):  # unsigned, seq unchecked: a node started by hand, a test probe
        assert open_guard.check_request("TakeTurn", "testbed", req) is None
    req.run_id = "other"
    assert open_guard.check_request("TakeTurn", "testbed", req).reason == "foreign_run"
    assert MessageGuard("", None).check_request("TakeTurn", "testbed", req) is None
    with pytest.raises(ValueError):
        MessageGuard("r", b"short")


def test_run_ids_and_keys_are_fresh():
    ids = {auth.new_run_id() for _ in range(50)}
    assert len(ids) == 50 and all(len(i) == auth.RUN_ID_HEX_DIGITS for i in ids)
    int(next(iter(ids)), 16)
    keys = {auth.new_key() for _ in range(50)}
    assert len(keys) == 50 and all(len(k) == auth.KEY_BYTES for k in keys)


# ------------------------------------------------------------------ key files
def test_key_files_are_private_and_checked(tmp_path):
    path = tmp_path / "run.key"
    path.write_text("old\n")
    path.chmod(0o644)
    auth.write_key_file(path, KEY)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600  # also when it existed
    assert auth.read_key_file(path) == KEY
    path.chmod(0o640)
    with pytest.raises(auth.KeyFileError, match="mode 640"):
        auth.read_key_file(path)
    path.chmod(0o600)
    for text, message in (("zz\n", "not hexadecimal"), ("abcd\n", "2 bytes, 32 expected")):
        auth.write_private(path, text)
        with pytest.raises(auth.KeyFileError, match=message):
            auth.read_key_file(path)
    with pytest.raises(auth.KeyFileError, match="nope.key"):
        auth.read_key_file(tmp_path / "nope.key")
    link = tmp_path / "link.key"
    os.symlink(path, link)
    with pytest.raises(OSError):  # never written through a planted link
        auth.write_key_file(link, KEY)


# ---------------------------------------------- the encoder against a plain reading
def _reference_feed(out: list, value) -> None:
    """The table of the module docstring read one value at a time, written plainly (the
    encoder before it buffered small pieces and cached each class's sorted fields)."""
    if value is None:
        out.append(b"n")
    elif isinstance(value, (bool, np.bool_)):
        out.append(b"b\x01" if value else b"b\x00")
    elif isinstance(value, (int, np.integer)):
        out.append(b"i" + int(value).to_bytes(16, "little", signed=True))
    elif isinstance(value, (float, np.floating)):
        out.append(b"f" + struct.pack("<d", float(value)))
    elif isinstance(value, str):
        out.append(s_(value))
    elif hasattr(value, "get_fields_and_field_types") or isinstance(value, dict):
        if isinstance(value, dict):
            fields = {str(k): v for k, v in value.items()}
        else:
            fields = {n: getattr(value, n) for n in value.get_fields_and_field_types()}
        out.append(b"M" + u64(len(fields)))
        for name in sorted(fields):
            out.append(s_(name))
            _reference_feed(out, fields[name])
    else:
        if isinstance(value, (array.array, bytes, np.ndarray)):
            a = np.asarray(memoryview(value) if not isinstance(value, np.ndarray) else value)
            a = a.reshape(-1)
        elif isinstance(value, list) and value and all(type(v) is bool for v in value):
            a = np.array(value, dtype=bool)
        elif isinstance(value, list) and value and all(type(v) is int for v in value):
            a = np.array(value, dtype=np.int64)
        elif isinstance(value, list) and value and all(type(v) is float for v in value):
            a = np.array(value, dtype=np.float64)
        else:
            out.append(b"L" + u64(len(value)))
            for v in value:
                _reference_feed(out, v)
            return
        if a.size == 0:
            out.append(b"L" + u64(0))
            return
        tag, dtype = {"f": (b"F", "<f8"), "b": (b"B", "u1")}.get(a.dtype.kind, (b"I", "<i8"))
        out.append(tag + u64(a.size) + np.ascontiguousarray(a, dtype=dtype).tobytes())


def _reference_bytes(label, message, bound_to=b""):
    out = [auth.MAGIC]
    _reference_feed(out, label)
    _reference_feed(out, bytes(bound_to))
    if isinstance(message, dict):
        fields = {str(k): v for k, v in message.items() if str(k) != "mac"}
    else:
        fields = {n: getattr(message, n) for n in message.get_fields_and_field_types()}
        fields.pop("mac")
    _reference_feed(out, fields)
    return b"".join(out)


@settings(max_examples=300, deadline=None)
@given(values)
def test_the_encoder_gives_the_plain_readings_bytes(v):
    if not _fits(v):
        return
    for message in ({"v": v, "mac": b"x"}, {"a": [v, {"b": v}], 3: v}):
        assert auth.canonical_bytes("m", message) == _reference_bytes("m", message)


def test_real_messages_big_and_small_give_the_plain_readings_bytes():
    """A TakeTurn request, and a GetMap reply holding two maps, one of them with a
    covariance larger than the encoder's buffer (handed to the hash in place): the same
    bytes as the plain reading, and the mac HMAC-SHA256 over them."""
    req = take_turn_request()
    assert auth.canonical_bytes("TakeTurn.Request", req) == _reference_bytes(
        "TakeTurn.Request", req
    )
    reply = GetMap.Response()
    rng = np.random.default_rng(3)
    for n in (5, 203):  # 203 x 203 float64: 330 kB
        m = MapState()
        m.robot_id, m.version = 2, n
        m.x = array.array("d", rng.standard_normal(n))
        m.covariance = array.array("d", rng.standard_normal(n * n))
        m.ids = array.array("q", range(1, (n - 3) // 2 + 1))
        reply.maps.append(m)
    bound = bytes(range(32))
    data = auth.canonical_bytes("GetMap.Response", reply, bound)
    assert data == _reference_bytes("GetMap.Response", reply, bound)
    assert len(data) > 330_000
    expected = hmac.new(KEY, data, hashlib.sha256).digest()
    assert auth.sign(KEY, "GetMap.Response", reply, bound) == expected
