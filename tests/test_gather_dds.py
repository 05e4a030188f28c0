"""The gathering task over real DDS (issue 16): the testbed posts a world file's task
through ``/robot1/post_task``, the state travels in GetMap requests and replies, and the
run's record equals the in-process run's (same world, seed and strategy)."""

import pytest

from conftest import TOP, assert_clean_run

from maslam_testbed.cli import run_in_process_cmd
from maslam_testbed.ros.launcher import run_dds
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario  # end-to-end runs of whole worlds


def test_gathering_over_dds_is_the_in_process_run(ros_domain, tmp_path):
    world = load_world(TOP / "config" / "gather" / "test_gather.yaml")
    overrides = {"fusion": "exact", "gather_strategy": "managed"}
    dds = run_dds(world, 0, 60, tmp_path / "dds", overrides, progress=False)
    local = run_in_process_cmd(world, 0, 60, tmp_path / "local", overrides, progress=False)
    assert_clean_run(dds)
    (task,) = dds["gather"]
    assert task["done"] is not None and task["posted"] == world.tasks[0].round
    assert task["learned"].keys() == {"1", "2"} and task["bytes"] > 0
    assert dds["gather"] == local["gather"]
    assert dds["rounds"] == local["rounds"] < 60  # stopped once done and known
    assert all(r["collisions"] == 0 for r in dds["robots"])
