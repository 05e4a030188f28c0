"""The live ROS graph of a run, listed from a separate process with rclpy's graph API
(what `ros2 node list`, `ros2 topic list -t`, `ros2 service list -t` print), against the
README's table."""

import pytest
import re
import subprocess
import time


from conftest import TOP, WORLDS

from maslam_testbed.ros.launcher import executable, robot_command, write_params
from maslam_testbed.world import load_world

pytestmark = pytest.mark.scenario  # end-to-end runs of whole worlds

# Names every rclpy node has; not ours to document.
STANDARD = re.compile(
    r"/(rosout|parameter_events)$|/(describe|get|list|set)_parameters(_atomically)?$|"
    r"/get_parameter_types$|/get_type_description$"
)


def readme_table():
    text = (TOP / "README.md").read_text()
    body = text.split("<!-- graph-table-begin -->")[1].split("<!-- graph-table-end -->")[0]
    rows = []
    for line in body.strip().splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        rows.append(cells[:3])
    return rows


def expand(rows, robot_ids):
    """README rows name robot 1; every robot has the same under /robot<id>."""
    out = set()
    for kind, name, typ in rows:
        if "/robot1/" in name:
            for rid in robot_ids:
                out.add((kind, name.replace("/robot1/", f"/robot{rid}/"), typ))
        else:
            out.add((kind, name, typ))
    return out


def test_live_graph_matches_readme(ros_domain, tmp_path):
    import rclpy

    world = load_world(WORLDS / "tiny.yaml")
    pdir = write_params(tmp_path, world, {}, seed=0, rounds=100000, progress=False)
    procs = []
    try:
        for spec in world.robots:
            procs.append(
                subprocess.Popen(
                    robot_command(spec, pdir), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
                )
            )
        procs.append(
            subprocess.Popen(
                [
                    executable("maslam_testbed", "testbed"),
                    "--ros-args",
                    "--params-file",
                    str(pdir / "testbed.yaml"),
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        expected = expand(readme_table(), [s.id for s in world.robots])
        context = rclpy.Context()
        rclpy.init(context=context, domain_id=ros_domain)
        try:
            node = rclpy.create_node("graph_probe", context=context)
            seen = set()
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline:
                time.sleep(0.3)  # discovery is asynchronous; poll the graph
                seen = set()
                for name, ns in node.get_node_names_and_namespaces():
                    full = ns.rstrip("/") + "/" + name
                    if full != "/graph_probe":
                        seen.add(("node", full, "-"))
                for name, types in node.get_topic_names_and_types():
                    if not STANDARD.search(name):
                        seen.update(("topic", name, t) for t in types)
                for name, types in node.get_service_names_and_types():
                    if not STANDARD.search(name):
                        seen.update(("service", name, t) for t in types)
                if expected <= seen:
                    break
            node.destroy_node()
        finally:
            rclpy.shutdown(context=context)
        assert not (expected - seen), f"in the README but not live: {sorted(expected - seen)}"
        assert not (seen - expected), f"live but not in the README: {sorted(seen - expected)}"
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
