"""Shared fixtures. Every ROS graph a test starts stays on this machine
(ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, set before rclpy is imported anywhere) and in
its own ROS_DOMAIN_ID, reserved by domain_coordinator (port binding, ids 1-100)."""

import os
import pathlib
import threading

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
def graph(ros_domain):
    """A ROS context on this test's domain with a 4-thread executor: yields ``(context,
    add, thread)``; ``add(node, spin=True)`` keeps the node for clean-up (and spins it),
    ``thread.start()`` starts spinning. Every node added is destroyed at the end: a node
    left alive hands its latched messages to the next test on that domain."""
    import rclpy
    from rclpy.executors import MultiThreadedExecutor

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=ros_domain)
    executor = MultiThreadedExecutor(num_threads=4, context=context)
    nodes = []

    def add(node, spin=True):
        nodes.append(node)
        if spin:
            executor.add_node(node)
        return node

    thread = threading.Thread(target=executor.spin, daemon=True)
    try:
        yield context, add, thread
    finally:
        stop_executor(executor, thread)
        for n in nodes:
            n.destroy_node()
        rclpy.shutdown(context=context)


def stop_executor(executor, *threads, timeout=20.0):
    """Shut ``executor`` down, join its spinning ``threads`` (every thread that spins it),
    then wait for the callbacks
    still running in its worker pool (a MultiThreadedExecutor's): rclpy Jazzy's
    ``Executor.shutdown`` does not wait for them (its wait is skipped by the flag it has
    just set), and a callback still running when the nodes are destroyed next raises
    "cannot use Destroyable because destruction was requested" in its thread."""
    executor.shutdown()
    for thread in threads:
        if thread.is_alive():
            thread.join(timeout=timeout)
    if any(thread.is_alive() for thread in threads):
        return  # (still spinning: it could hand the pool a callback after the pool's end)
    pool = getattr(executor, "_executor", None)  # (MultiThreadedExecutor's ThreadPoolExecutor)
    if pool is not None:
        pool.shutdown(wait=True)


@pytest.fixture
def top():
    return TOP


def close_start_world(name, tmp_path):
    """World file ``name`` with robot 2 starting at (9, 6), 3 m from robot 1 and in its
    sensor range (courtyard's worlds: it starts at (34, 6)), written under ``tmp_path``."""
    text = (WORLDS / name).read_text()
    assert "start: [34, 6]" in text
    path = tmp_path / "close.yaml"
    path.write_text(text.replace("start: [34, 6]", "start: [9, 6]"))
    return path


def clean_in_process_summary(world, seed, rounds, loop, cores, mode="in-process"):
    """The summary.json of an in-process run (runner.build_summary), checked clean."""
    from maslam_testbed.runner import build_summary, core_result

    results = {rid: core_result(c) for rid, c in cores.items()}
    summary = build_summary(world, seed, rounds, mode, 0.0, loop, results)
    assert_clean_run(summary)
    return summary


def assert_clean_montecarlo(result, collisions=True):
    """Clean-run invariants summed over a Monte Carlo's runs (montecarlo "final");
    ``collisions=False`` for worlds built to hit walls (contacts are their point)."""
    for rid, f in result["final"].items():
        assert f["rejected"] == f["timeouts"] == f["turn_failures"] == 0, (rid, f)
        if collisions:
            assert f["collisions"] == 0, (rid, f)


def assert_clean_run(summary):
    """Invariants of a run without faults: nothing refused, no collision, no exchange
    timed out, no map sent back to its builder (a requester refuses its own map as
    "rejected"), no message refused (another run's, unauthenticated, replayed), and
    (DDS) no request left pending in the testbed or any robot."""
    for r in summary["robots"]:
        assert not r["lost"] and r["turn_failures"] == 0, r
        assert r["rejected"] == 0 and r["collisions"] == 0, r
        assert r["exchanges"]["timeouts"] == 0, r["exchanges"]
    if "health" in summary:  # what ./maslam writes: no message refused either
        assert summary["health"]["status"] == "clean", summary["health"]
        assert not any(summary["health"]["refused"].values()), summary["health"]
    if summary["mode"] == "dds":
        pending = summary["pending_requests"]
        assert pending["testbed"] == 0, pending
        assert pending["robots"] == {str(r["id"]): 0 for r in summary["robots"]}, pending
