"""Run ids and message authentication: HMAC-SHA256 with a per-run key (no ROS here).

Model. Every run has a run id (16 random hex digits; not secret: it is in every message
and in summary.json) and a key (32 random bytes, secret: ``<out>/params/run.key``, mode
0600, read by every process of the run at start). Every TakeTurn, GetMap and GetReport
request carries ``run_id``, the sender's request counter ``seq`` and ``mac``; every
reply ``run_id`` and ``mac``::

    request mac = HMAC-SHA256(key, canonical_bytes("<Service>.Request", request))
    reply mac   = HMAC-SHA256(key, canonical_bytes("<Service>.Response", reply,
                                                   bound_to=request mac))

(``mac`` itself left out of both). A receiver refuses a message (:class:`Refusal`,
counted by reason; the node changes nothing else) for one of :data:`REASONS`:

- ``foreign_run``: its run id is not the receiver's (a message of another run, even one
  signed with that run's own key);
- ``unauthenticated``: its mac is missing or does not verify (made or altered by a
  process without the key);
- ``replayed``: a request whose ``seq`` is not above the last one accepted from that
  sender on that service (a recorded copy of a genuine request sent again).

Binding a reply to its request's mac makes it valid for that request only: a recorded
reply cannot answer a later request, and a process without the key cannot answer for a
robot. Macs are compared in constant time (:func:`hmac.compare_digest`).

Canonical bytes (:func:`canonical_bytes`): ``MAGIC``, the label, the request mac a reply
is bound to (empty for requests), then the message as one value, encoded by what it
holds (never by how it is stored, so the sender's and the receiver's copies agree):

=============================  ====================================================
value                          bytes
=============================  ====================================================
None                           ``n``
bool                           ``b`` + 1 byte (0 or 1)
int                            ``i`` + 16 bytes, two's complement, little-endian
float                          ``f`` + 8 bytes, IEEE 754 binary64, little-endian (bits)
str                            ``s`` + u64 length + UTF-8
empty sequence                 ``L`` + u64 0
numbers (array.array, numpy,   ``I`` int64 / ``F`` float64 / ``B`` bool + u64 count +
bytes, or a list of only ints,  elements little-endian (ints of any width as int64,
only floats or only bools)      floats as float64)
other sequence                 ``L`` + u64 count + each element
message (fields declared by    ``M`` + u64 count + per field, by name in sorted order:
``get_fields_and_field_types``  name as a str value, then the value
or a mapping)
=============================  ====================================================

u64 is 8 bytes little-endian. Every value is self-delimiting (tag, then a fixed size or
a count), so two different messages never give the same bytes. All fields are covered
but ``mac``: header stamps and frame ids too, so the rule needs no list to keep up to
date when a field is added.

A :class:`MessageGuard` without a key (a node started by hand without ``key_file``)
signs nothing and checks only the run id (when it has one): the nodes say so at start.
"""

from __future__ import annotations

import array
import hashlib
import hmac
import os
import pathlib
import secrets
import stat
import struct
import threading
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np

MAGIC = b"MASLAM-AUTH-1\x00"
KEY_BYTES = 32
MAC_BYTES = hashlib.sha256().digest_size
RUN_ID_HEX_DIGITS = 16
REASONS = ("foreign_run", "unauthenticated", "replayed")
EXCLUDED_FIELDS = ("mac",)
_INT64_MAX = np.iinfo(np.int64).max
_BLOCK_TAGS = {"f": (b"F", "<f8"), "b": (b"B", "u1"), "i": (b"I", "<i8"), "u": (b"I", "<i8")}


class KeyFileError(ValueError):
    """A run key file that is missing, malformed, or readable by others."""


def new_run_id() -> str:
    return secrets.token_hex(RUN_ID_HEX_DIGITS // 2)


def new_key() -> bytes:
    return secrets.token_bytes(KEY_BYTES)


# ------------------------------------------------------------------ canonical bytes
class _Collect:
    def __init__(self):
        self.parts: list = []

    def update(self, b) -> None:
        self.parts.append(bytes(b))


def _u64(n: int) -> bytes:
    return int(n).to_bytes(8, "little")


def _number_block(value) -> Optional[np.ndarray]:
    """``value`` as a flat numpy array of int64, float64 or bool when it is a block of
    numbers (see the module docstring), else None."""
    if isinstance(value, array.array):
        a = np.frombuffer(value, dtype=np.dtype(value.typecode))
    elif isinstance(value, (bytes, bytearray, memoryview)):
        a = np.frombuffer(value, dtype=np.uint8)
    elif isinstance(value, np.ndarray):
        a = value.reshape(-1)
    elif isinstance(value, (list, tuple)) and value:
        if all(isinstance(v, bool) for v in value):
            a = np.array(value, dtype=bool)
        elif all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            if any(v > _INT64_MAX or v < -_INT64_MAX - 1 for v in value):
                raise ValueError("an integer in a sequence does not fit in int64")
            a = np.array(value, dtype=np.int64)
        elif all(isinstance(v, float) for v in value):
            a = np.array(value, dtype=np.float64)
        else:
            return None
    else:
        return None
    if a.dtype.kind == "u" and a.size and a.dtype.itemsize == 8 and a.max() > _INT64_MAX:
        raise ValueError("an unsigned integer in a sequence does not fit in int64")
    if a.dtype.kind not in "iufb":
        raise TypeError(f"cannot sign an array of {a.dtype}")
    return a


_FLUSH_BYTES = 1 << 16  # a block this large goes to the hash in place, not copied
_TAG_NONE, _TAG_TRUE, _TAG_FALSE = b"n", b"b\x01", b"b\x00"
_PACK_FLOAT = struct.Struct("<d").pack
_MESSAGE_FIELDS: Dict[type, Optional[Tuple[Tuple[str, bytes], ...]]] = {}


def _str_bytes(value: str) -> bytes:
    data = value.encode("utf-8")
    return b"s" + _u64(len(data)) + data


def _message_fields(cls) -> Optional[Tuple[Tuple[str, bytes], ...]]:
    """A ROS message class's fields in sorted order, each with its name's bytes (cached
    per class: the fields are declared by the class), or None for any other type."""
    try:
        return _MESSAGE_FIELDS[cls]
    except KeyError:
        pass
    get = getattr(cls, "get_fields_and_field_types", None)
    names = None if get is None else tuple(sorted(get()))
    out = None if names is None else tuple((n, _str_bytes(n)) for n in names)
    _MESSAGE_FIELDS[cls] = out
    return out


def _dict_items(value: dict) -> list:
    """A mapping's fields as (name, name bytes, value), names as str, in sorted order."""
    fields = {str(k): v for k, v in value.items()}
    return [(k, _str_bytes(k), fields[k]) for k in sorted(fields)]


class _Encoder:
    """Writes the canonical bytes (module docstring) to ``sink.update``: small pieces
    gathered in a buffer, large number blocks handed over in place. The same bytes as
    the table's plain reading, a value at a time (``tests/test_auth.py``)."""

    def __init__(self, sink):
        self.sink = sink
        self.buf = bytearray()

    def flush(self) -> None:
        if self.buf:
            self.sink.update(bytes(self.buf))
            self.buf.clear()  # the same buffer: an alias of it stays the live one

    def fields(self, items) -> None:
        """``items``: (name, name bytes, value) in sorted order of the names."""
        self.buf += b"M" + _u64(len(items))
        for _, name_bytes, v in items:
            self.buf += name_bytes
            self.value(v)

    def value(self, value) -> None:
        t = type(value)
        buf = self.buf
        if t is float:
            buf += b"f" + _PACK_FLOAT(value)
        elif t is int:
            self._int(value)
        elif t is bool:
            buf += _TAG_TRUE if value else _TAG_FALSE
        elif t is str:
            buf += _str_bytes(value)
        elif value is None:
            buf += _TAG_NONE
        else:
            fields = _message_fields(t)
            if fields is not None:
                self.fields([(n, b, getattr(value, n)) for n, b in fields])
            else:
                self._other(value)

    def _int(self, value) -> None:
        try:
            self.buf += b"i" + int(value).to_bytes(16, "little", signed=True)
        except OverflowError:
            raise ValueError(f"integer {value} does not fit in 128 bits")

    def _other(self, value) -> None:
        if isinstance(value, (bool, np.bool_)):
            self.buf += _TAG_TRUE if value else _TAG_FALSE
        elif isinstance(value, (int, np.integer)):
            self._int(value)
        elif isinstance(value, (float, np.floating)):
            self.buf += b"f" + _PACK_FLOAT(float(value))
        elif isinstance(value, str):
            self.buf += _str_bytes(value)
        elif isinstance(value, dict):
            self.fields(_dict_items(value))
        else:
            block = _number_block(value)
            if block is not None:
                if block.size == 0:
                    self.buf += b"L" + _u64(0)
                    return
                tag, dtype = _BLOCK_TAGS[block.dtype.kind]
                flat = np.ascontiguousarray(block, dtype=dtype)
                self.buf += tag + _u64(block.size)
                if flat.nbytes >= _FLUSH_BYTES:
                    self.flush()
                    self.sink.update(flat.data)
                else:
                    self.buf += flat.data
                return
            if isinstance(value, (list, tuple)):
                self.buf += b"L" + _u64(len(value))
                for v in value:
                    self.value(v)
                return
            raise TypeError(f"cannot sign a value of type {type(value).__name__}")


def _feed_message(sink, label: str, message, bound_to: bytes) -> None:
    cls_fields = _message_fields(type(message))
    if cls_fields is not None:
        items = [(n, b, getattr(message, n)) for n, b in cls_fields if n not in EXCLUDED_FIELDS]
    elif isinstance(message, dict):
        items = [i for i in _dict_items(message) if i[0] not in EXCLUDED_FIELDS]
    else:
        raise TypeError(f"{label}: not a message: {type(message).__name__}")
    enc = _Encoder(sink)
    enc.buf += MAGIC
    enc.value(label)
    enc.value(bytes(bound_to))
    enc.fields(items)
    enc.flush()


def canonical_bytes(label: str, message, bound_to: bytes = b"") -> bytes:
    """The bytes a mac is computed over: ``message`` (its fields but ``mac``) under
    ``label`` (e.g. ``"TakeTurn.Request"``), bound to a request's mac for replies."""
    sink = _Collect()
    _feed_message(sink, label, message, bound_to)
    return b"".join(sink.parts)


def sign(key: bytes, label: str, message, bound_to: bytes = b"") -> bytes:
    """HMAC-SHA256 of :func:`canonical_bytes`, computed without joining them (large maps
    go to the hash in place)."""
    h = hmac.new(key, digestmod=hashlib.sha256)
    _feed_message(h, label, message, bound_to)
    return h.digest()


def verify(key: bytes, label: str, message, mac, bound_to: bytes = b"") -> bool:
    """True when ``mac`` is the mac of ``message`` (compared in constant time)."""
    return hmac.compare_digest(sign(key, label, message, bound_to), bytes(mac))


# ------------------------------------------------------------------ the guard
@dataclass(frozen=True)
class Refusal:
    """Why a message was refused: ``reason`` in :data:`REASONS`, ``detail`` for the log."""

    reason: str
    detail: str

    def __str__(self) -> str:
        return f"refused ({self.reason}): {self.detail}"


class MessageGuard:
    """One process's side of the run's authentication (see the module docstring): signs
    the requests and replies it sends, checks those it receives, counts what it refuses.

    Thread-safe: a robot signs its own requests in its turn while it answers others'."""

    def __init__(self, run_id: str = "", key: Optional[bytes] = None, first_seq: int = 1):
        if key is not None and len(key) != KEY_BYTES:
            raise ValueError(f"a run key has {KEY_BYTES} bytes, got {len(key)}")
        self.run_id = str(run_id)
        self.key = key
        self.refused = {reason: 0 for reason in REASONS}
        # one process's requests count up from first_seq (a short-lived sender that may
        # run again, as ./maslam post-task, starts from the clock to stay above its last)
        self._seq = int(first_seq) - 1
        self._last_seq: Dict[Tuple[str, str], int] = {}  # (service, sender) -> last accepted
        self._lock = threading.Lock()

    @property
    def authenticated(self) -> bool:
        return self.key is not None

    def refused_counts(self) -> dict:
        with self._lock:
            return dict(self.refused)

    def _refuse(self, reason: str, detail: str) -> Refusal:
        with self._lock:
            self.refused[reason] += 1
        return Refusal(reason, detail)

    def _run_refusal(self, what: str, message) -> Optional[Refusal]:
        if self.run_id and str(message.run_id) != self.run_id:
            return self._refuse(
                "foreign_run", f"{what} of run {str(message.run_id)!r}, not {self.run_id!r}"
            )
        return None

    def sign_request(self, service: str, request) -> None:
        """Set ``run_id``, the next ``seq`` and ``mac`` of a request we send."""
        request.run_id = self.run_id
        with self._lock:
            self._seq += 1
            request.seq = self._seq
        request.mac = b"" if self.key is None else sign(self.key, f"{service}.Request", request)

    def check_request(self, service: str, sender: str, request) -> Optional[Refusal]:
        """None when the request may be served, else the (counted) refusal. ``sender``
        names who it claims to be from (``testbed``, ``robot<id>``) for the replay rule."""
        what = f"{service} request from {sender}"
        refusal = self._run_refusal(what, request)
        if refusal is not None or self.key is None:
            return refusal
        if not verify(self.key, f"{service}.Request", request, request.mac):
            return self._refuse("unauthenticated", f"{what}: mac does not verify")
        with self._lock:
            last = self._last_seq.get((service, sender), 0)
            if int(request.seq) <= last:
                self.refused["replayed"] += 1
                return Refusal("replayed", f"{what}: seq {request.seq} after {last}")
            self._last_seq[(service, sender)] = int(request.seq)
        return None

    def sign_reply(self, service: str, reply, request_mac) -> None:
        """Set ``run_id`` and ``mac`` of our reply to a request whose mac was ``request_mac``."""
        reply.run_id = self.run_id
        reply.mac = (
            b"" if self.key is None else sign(self.key, f"{service}.Response", reply, request_mac)
        )

    def check_reply(self, service: str, sender: str, reply, request_mac) -> Optional[Refusal]:
        """None when ``reply`` answers our request (mac ``request_mac``), else the refusal."""
        what = f"{service} reply from {sender}"
        refusal = self._run_refusal(what, reply)
        if refusal is not None or self.key is None:
            return refusal
        if not verify(self.key, f"{service}.Response", reply, reply.mac, bytes(request_mac)):
            return self._refuse("unauthenticated", f"{what}: mac does not verify")
        return None


# ------------------------------------------------------------------ key files
def write_private(path, text: str) -> None:
    """Write ``text`` to ``path`` readable and writable by the owner only (0600), also
    when the file existed with another mode."""
    fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
    try:
        os.fchmod(fd, 0o600)
        os.write(fd, text.encode("utf-8"))
    finally:
        os.close(fd)


def write_key_file(path, key: bytes) -> None:
    if len(key) != KEY_BYTES:
        raise ValueError(f"a run key has {KEY_BYTES} bytes, got {len(key)}")
    write_private(path, key.hex() + "\n")


def read_key_file(path) -> bytes:
    """The run key in ``path`` (hex); KeyFileError when it is missing, malformed, or
    readable or writable by group or others (as ssh refuses such a key)."""
    p = pathlib.Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text()
    except OSError as exc:
        raise KeyFileError(f"run key file {p}: {exc.strerror or exc}")
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise KeyFileError(
            f"run key file {p} is accessible by others (mode {stat.S_IMODE(mode):o}); "
            "it must be 600"
        )
    try:
        key = bytes.fromhex(text.strip())
    except ValueError:
        raise KeyFileError(f"run key file {p}: not hexadecimal")
    if len(key) != KEY_BYTES:
        raise KeyFileError(f"run key file {p}: {len(key)} bytes, {KEY_BYTES} expected")
    return key
