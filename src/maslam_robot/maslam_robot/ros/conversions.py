"""Translate between MASLAM's pure data (numpy, dataclasses) and ROS 2 messages.

Large float64 arrays go through ``array.array.frombytes`` on the numpy buffer (one
memcpy, ~1 ms for 8 MB) instead of element-by-element assignment (~50 ms); reading
back uses ``np.frombuffer`` on the message's array (zero-copy, then copied once so the
result owns its memory).
"""

from __future__ import annotations

import array

import numpy as np

from .. import entries
from ..coverage import PackedPieces
from ..exchange import MapReply, MapRequest
from ..fusion import GaussianMap


def to_float64_array(values) -> array.array:
    a = array.array("d")
    a.frombytes(memoryview(np.ascontiguousarray(values, dtype=np.float64)).cast("B"))
    return a


def to_int64_array(values) -> array.array:
    a = array.array("q")
    a.frombytes(memoryview(np.ascontiguousarray(values, dtype=np.int64)).cast("B"))
    return a


def from_float64(values) -> np.ndarray:
    if isinstance(values, array.array) and values.typecode == "d":
        return np.frombuffer(values, dtype=np.float64).copy()
    return np.asarray(values, dtype=np.float64)


def from_int64(values) -> np.ndarray:
    if isinstance(values, array.array) and values.typecode == "q":
        return np.frombuffer(values, dtype=np.int64).copy()
    return np.asarray(values, dtype=np.int64)


def map_to_msg(M: GaussianMap, msg_cls, stamp=None, frame_id=""):
    msg = msg_cls()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.robot_id = int(M.robot_id)
    msg.version = int(M.version)
    msg.ids = to_int64_array(M.ids)
    msg.kinds = np.asarray(M.kinds, dtype=np.uint8).tobytes()
    msg.x = to_float64_array(M.x)
    msg.covariance = to_float64_array(M.P.reshape(-1))
    msg.shapes = to_float64_array(M.shapes.reshape(-1))
    return msg


def map_from_msg(msg) -> GaussianMap:
    """MapState -> GaussianMap. Raises ValueError on inconsistent sizes (never indexes blindly)."""
    ids = from_int64(msg.ids)
    kinds = (
        np.frombuffer(bytes(msg.kinds), dtype=np.uint8).copy()
        if not isinstance(msg.kinds, np.ndarray)
        else msg.kinds.astype(np.uint8)
    )
    x = from_float64(msg.x)
    P = from_float64(msg.covariance)
    shapes = from_float64(msg.shapes)
    m = ids.size
    n = entries.state_dim(m)
    if kinds.size != m:
        raise ValueError(f"{kinds.size} kinds for {m} ids")
    if x.size != n:
        raise ValueError(f"x has {x.size} values, {n} expected for {m} ids")
    if P.size != n * n:
        raise ValueError(f"covariance has {P.size} values, {n * n} expected")
    if shapes.size != 3 * m:
        raise ValueError(f"shapes has {shapes.size} values, {3 * m} expected")
    return GaussianMap(
        int(msg.robot_id), int(msg.version), x, P.reshape(n, n), ids, kinds, shapes.reshape(m, 3)
    )


def request_to_msg(req: MapRequest, srv_cls):
    msg = srv_cls.Request()
    msg.requester_id = int(req.requester_id)
    msg.hard = bool(req.hard)
    msg.sighting_round = int(req.sighting_round)
    rids = sorted(req.have)
    msg.have_robot_ids = to_int64_array([r for r in rids])
    msg.have_versions = to_int64_array([req.have[r][0] for r in rids])
    msg.have_entry_counts = to_int64_array([req.have[r][1] for r in rids])
    msg.coverage_since = int(req.coverage_since)
    sources = sorted(req.coverage_views)
    msg.coverage_view_sources = to_int64_array(sources)
    msg.coverage_views = to_int64_array([req.coverage_views[s] for s in sources])
    msg.gather = str(req.gather)
    return msg


def request_from_msg(msg) -> MapRequest:
    rids = from_int64(msg.have_robot_ids)
    versions = from_int64(msg.have_versions)
    counts = from_int64(msg.have_entry_counts)
    if not (rids.size == versions.size == counts.size):
        raise ValueError("have_robot_ids, have_versions and have_entry_counts lengths differ")
    if np.unique(rids).size != rids.size:
        raise ValueError("have_robot_ids lists a robot twice")
    have = {int(r): (int(v), int(c)) for r, v, c in zip(rids, versions, counts)}
    view_sources, views = from_int64(msg.coverage_view_sources), from_int64(msg.coverage_views)
    if view_sources.size != views.size:
        raise ValueError("coverage_view_sources and coverage_views lengths differ")
    if np.unique(view_sources).size != view_sources.size:
        raise ValueError("coverage_view_sources lists a robot twice")
    return MapRequest(
        int(msg.requester_id),
        bool(msg.hard),
        int(msg.sighting_round),
        have,
        int(msg.coverage_since),
        str(msg.gather),
        {int(s): int(v) for s, v in zip(view_sources, views)},
    )


def reply_to_msg(reply: MapReply, srv_cls, map_cls, stamp=None):
    msg = srv_cls.Response()
    msg.answered = bool(reply.answered)
    msg.reason = reply.reason
    msg.maps = [map_to_msg(M, map_cls, stamp, f"robot{M.robot_id}/map") for M in reply.maps]
    msg.coverage.version = int(reply.coverage_version)
    if reply.coverage is not None:
        c = reply.coverage
        msg.coverage.source_ids = to_int64_array(c.source_ids)
        msg.coverage.polygon_offsets = to_int64_array(c.polygon_offsets)
        msg.coverage.ring_offsets = to_int64_array(c.ring_offsets)
        msg.coverage.coords = to_float64_array(c.coords)
        msg.coverage.source_views = to_int64_array(c.source_views)
    msg.gather = str(reply.gather)
    hop_robots = sorted(reply.hops)
    msg.hop_robot_ids = to_int64_array(hop_robots)
    msg.hop_counts = to_int64_array([reply.hops[r] for r in hop_robots])
    return msg


def reply_from_msg(msg) -> MapReply:
    c = msg.coverage
    packed = PackedPieces(
        from_int64(c.source_ids),
        from_int64(c.polygon_offsets),
        from_int64(c.ring_offsets),
        from_float64(c.coords),
        from_int64(c.source_views),
    )
    if packed.source_ids.size == 0:
        packed = None
    hop_robots, hop_counts = from_int64(msg.hop_robot_ids), from_int64(msg.hop_counts)
    if hop_robots.size != hop_counts.size:
        raise ValueError("hop_robot_ids and hop_counts lengths differ")
    if np.unique(hop_robots).size != hop_robots.size:
        raise ValueError("hop_robot_ids lists a robot twice")
    return MapReply(
        bool(msg.answered),
        str(msg.reason),
        [map_from_msg(m) for m in msg.maps],
        packed,
        int(c.version),
        str(msg.gather),
        {int(r): int(h) for r, h in zip(hop_robots, hop_counts)},
    )
