"""The fused map is cached across the exchange (issue 14): a reply that replaces no held
map keeps it, and no rebuild is forced after the last reply. Every fused map a robot
uses must still be, bit for bit, the one a fresh fusion of its current own map and held
maps gives (an independent reference: a new IncrementalFusion starts with no cache)."""

import numpy as np
import yaml

from maslam_robot.core import RobotCore
from maslam_robot.fusion import IncrementalFusion
from maslam_testbed.runner import run_in_process
from maslam_testbed.world import world_from_dict
from maslam_testbed.worldgen import WorldSpec, generate_world, world_yaml


def assert_same_map(A, B):
    assert A.ids.tolist() == B.ids.tolist()
    assert A.kinds.tolist() == B.kinds.tolist()
    assert np.array_equal(A.x, B.x) and np.array_equal(A.P, B.P)
    assert np.array_equal(A.shapes, B.shapes)


def test_every_fused_map_used_is_a_fresh_fusion_of_the_current_maps(monkeypatch):
    world = world_from_dict(
        yaml.safe_load(world_yaml(generate_world(WorldSpec(4, 28.0, 16.0, seed=2))))
    )
    original = RobotCore.fused_map
    calls = {"used": 0, "rebuilt": 0}

    def checked_fused_map(self):
        stale = self._fused is None
        M = original(self)
        calls["used"] += 1
        calls["rebuilt"] += stale
        if self.config.fusion == "exact":
            fresh = IncrementalFusion().fused(self.own_map(), [h.map for h in self.held.values()])
            assert_same_map(M, fresh)
        return M

    monkeypatch.setattr(RobotCore, "fused_map", checked_fused_map)

    def after_round(r, loop, cores):
        for core in cores.values():  # as the node publishes it between turns
            core.fused_map()

    _, cores = run_in_process(world, 0, 25, on_round=after_round)
    assert sum(len(c.held) for c in cores.values()) >= len(cores)  # maps were exchanged
    # the cache was used: fewer rebuilds than uses, so the comparison above saw reuse
    assert calls["rebuilt"] < calls["used"]
