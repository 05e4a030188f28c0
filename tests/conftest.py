"""Shared fixtures. Every ROS graph a test starts stays on this machine
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, set before rclpy is imported anywhere) and in
its own ROS_DOMAIN_ID, reserved by domain_coordinator (port binding, ids 1-100)."""

import os
import pathlib

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest

TOP = pathlib.Path(__file__).resolve().parent.parent
WORLDS = TOP / "config" / "worlds"


def pytest_collection_modifyitems(config, items):
    """A test that takes a ROS domain needs DDS: mark it ``ros`` (``make test-fast``
    deselects ``ros`` and ``scenario``; the modules of whole-world runs mark themselves)."""
    for item in items:
        if "ros_domain" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.ros)


@pytest.fixture
def ros_domain(monkeypatch):
    """A free ROS_DOMAIN_ID for this test, exported to the processes it starts."""
    from domain_coordinator import domain_id

    with domain_id() as did:
        monkeypatch.setenv("ROS_DOMAIN_ID", str(did))
        monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        yield int(did)


@pytest.fixture
def top():
    return TOP
