"""``maslam_robot.ros.executors``: the executor a node spins in (parameter ``executor``).

``default`` is what the caller builds; ``events`` is rclpy's EventsExecutor where rclpy
has one, else the default with a warning; anything else is refused by name. (That a run
over DDS with ``events`` equals the in-process run: ``tests/test_run_dds.py``.)
"""

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from maslam_robot.ros import executors
from maslam_robot.ros.executors import EXECUTORS, events_executor_class, make_executor


@pytest.fixture
def context(ros_domain):
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    yield ctx
    rclpy.try_shutdown(context=ctx)


def test_default_is_what_the_caller_builds(context):
    warned = []
    ex = make_executor(
        "default", lambda: SingleThreadedExecutor(context=context), context, warned.append
    )
    assert type(ex) is SingleThreadedExecutor and not warned


def test_events_is_rclpys_events_executor(context):
    cls = events_executor_class()
    if cls is None:
        pytest.skip("this rclpy has no EventsExecutor")
    warned = []
    ex = make_executor(
        "events", lambda: SingleThreadedExecutor(context=context), context, warned.append
    )
    assert type(ex).__name__ == "EventsExecutor" and not warned
    ex.shutdown()


def test_events_without_rclpys_falls_back_with_a_warning(context, monkeypatch):
    monkeypatch.setattr(executors, "events_executor_class", lambda: None)
    warned = []
    ex = make_executor(
        "events", lambda: SingleThreadedExecutor(context=context), context, warned.append
    )
    assert type(ex) is SingleThreadedExecutor
    assert len(warned) == 1 and "no rclpy.experimental.EventsExecutor" in warned[0]


def test_an_unknown_executor_is_refused_by_name(context):
    with pytest.raises(
        ValueError, match="executor: expected one of default, events, got 'threads'"
    ):
        make_executor("threads", lambda: SingleThreadedExecutor(context=context), context)
    assert EXECUTORS == ("default", "events")
