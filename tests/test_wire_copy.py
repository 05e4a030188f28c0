"""``exchange.wire_copy``, the in-process peers' copy of every request and reply, is
what ``copy.deepcopy`` gives: the same classes, fields, values, dtypes and memory layouts,
and no array or container shared with the sender (a robot that changes what it sent
changes nothing the receiver holds). Checked on every message of short runs with both
sharing modes (full: polygon coverage; lean: grid coverage, views) and hidden ids, and on
a map whose kept index must not travel."""

import copy

import numpy as np
import pytest

from conftest import WORLDS, close_start_world
from maslam_robot.exchange import MapReply, MapRequest, wire_copy
from maslam_robot.fusion import GaussianMap
from maslam_testbed import runner
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario


def assert_same_unshared(a, b, path="message"):
    """``b`` equals ``a`` field for field (arrays byte for byte, with dtype and strides)
    and shares no array, list, dict or object with it."""
    assert type(a) is type(b), path
    if isinstance(a, np.ndarray):
        assert (a.dtype, a.shape, a.strides) == (b.dtype, b.shape, b.strides), path
        assert a.tobytes() == b.tobytes(), path
        assert a.size == 0 or not np.shares_memory(a, b), path
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b) and (isinstance(a, tuple) or a is not b), path
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same_unshared(x, y, f"{path}[{i}]")
    elif isinstance(a, dict):
        assert list(a) == list(b) and a is not b, path
        for k in a:
            assert_same_unshared(a[k], b[k], f"{path}[{k!r}]")
    elif hasattr(a, "__dict__"):
        # (a map's kept index is a cache that neither copy carries: built when asked)
        fields = [k for k in vars(a) if k != "_index"]
        assert a is not b and fields == [k for k in vars(b) if k != "_index"], path
        for k in fields:
            assert_same_unshared(vars(a)[k], vars(b)[k], f"{path}.{k}")
    else:
        assert a == b, path


@pytest.mark.parametrize("world_name", ["courtyard.yaml", "courtyard_hidden.yaml", "scale5.yaml"])
@pytest.mark.parametrize("sharing", ["full", "lean"])
def test_every_message_of_a_run_is_copied_as_deepcopy_copies_it(
    world_name, sharing, monkeypatch, tmp_path
):
    path = WORLDS / world_name
    if world_name == "courtyard_hidden.yaml":  # robot 2 starts 3 m from robot 1: they meet
        path = close_start_world(world_name, tmp_path)
    world = load_world(path)
    seen = {"requests": 0, "replies": 0, "maps": 0, "coverage": 0}

    def request(self, target, message):
        core = self.cores.get(target)
        if core is None:
            return None
        sent = wire_copy(message)
        assert_same_unshared(copy.deepcopy(message), sent)
        assert_same_unshared(message, sent)
        seen["requests"] += 1
        reply = core.handle_request(sent)
        received = wire_copy(reply)
        assert_same_unshared(copy.deepcopy(reply), received)
        assert_same_unshared(reply, received)
        seen["replies"] += 1
        seen["maps"] += len(reply.maps)
        seen["coverage"] += int(reply.coverage is not None)
        return received

    monkeypatch.setattr(runner.InProcessPeers, "request", request)
    runner.run_in_process(world, 0, 12, overrides={"sharing": sharing})
    # the runs exchanged maps and coverage (otherwise the test checked nothing)
    assert seen["replies"] >= 10 and seen["maps"] >= 2 and seen["coverage"] >= 3, seen


def test_a_maps_kept_index_and_plain_fields():
    M = GaussianMap(2, 7, np.arange(7.0), np.eye(7), [-2, 11], [0, 1])
    M.index()  # kept in its __dict__
    reply = MapReply(True, "", [M], None, 3, "task")
    out = wire_copy(reply)
    assert "_index" not in vars(out.maps[0]) and "_index" not in vars(copy.deepcopy(M))
    assert dict(out.maps[0].index()) == {-2: 0, 11: 1}
    out.maps[0].P[0, 0] = 5.0  # the receiver's copy: the sender's map is untouched
    assert M.P[0, 0] == 1.0
    request = MapRequest(1, True, 4, {2: (7, 2)}, 5, "", {3: 9})
    assert wire_copy(request) == request and wire_copy(request).have is not request.have
    fortran = np.asfortranarray(np.arange(6.0).reshape(2, 3))
    assert wire_copy(fortran).flags.f_contiguous  # the layout deepcopy keeps
