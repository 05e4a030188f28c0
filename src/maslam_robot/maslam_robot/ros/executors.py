"""The executor a node spins in: parameter ``executor`` of the robots and the testbed.

- ``default``: rclpy's Python executors, the robot's ``MultiThreadedExecutor`` (4
  threads: it answers other robots' map requests while a callback of its own sleeps, e.g.
  ``turn_delay``) and the testbed's ``SingleThreadedExecutor``. Every wake rebuilds, in
  Python, the wait set of each of the node's entities (its services, their parameter
  services, the publishers' event handlers), and the robot's hands each callback to a
  worker thread.
- ``events``: ``rclpy.experimental.EventsExecutor`` (C++, rclpy 7.1 and later): the
  middleware's callbacks queue events that it dispatches in order on the spinning
  thread, with no wait set rebuilt per wake. One thread: a robot answers others'
  requests only between its own callbacks (a turn's own requests are waited for by the
  turn itself, :class:`maslam_robot.ros.node.RosPeers`, so an exchange never waits on
  the executor). Where rclpy has no EventsExecutor (an older Jazzy) ``default`` is used
  and a warning says so.

Neither changes what a run computes, only how long its messages take (README "The
executors").
"""

from __future__ import annotations

from typing import Callable

EXECUTORS = ("default", "events")


def events_executor_class():
    """rclpy's EventsExecutor, or None where this rclpy has none."""
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        return None
    return EventsExecutor


def make_executor(kind: str, default: Callable, context=None, warn: Callable = print):
    """The executor named ``kind`` (:data:`EXECUTORS`): ``default()`` or an
    EventsExecutor on ``context`` (``default()`` and a ``warn`` where rclpy lacks it)."""
    if kind not in EXECUTORS:
        raise ValueError(f"executor: expected one of {', '.join(EXECUTORS)}, got {kind!r}")
    if kind == "events":
        cls = events_executor_class()
        if cls is not None:
            return cls(context=context)
        warn("executor 'events': this rclpy has no rclpy.experimental.EventsExecutor; default")
    return default()
