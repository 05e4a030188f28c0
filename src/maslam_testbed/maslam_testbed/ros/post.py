"""``./maslam post-task``: post a gathering task to a robot of a running DDS run.

A run's services accept only requests signed with its key (:mod:`maslam_robot.auth`),
so a plain ``ros2 service call /robot1/post_task ...`` is refused. This command reads
the run's id and key from its parameter files (``<out>/params/testbed.yaml`` and the
key file it names, readable by the owner only), signs the request as ``poster: user``
with a sequence number from the clock (so a second post is never taken for a replay),
calls ``/robot<id>/post_task`` in the run's ROS domain and checks the signed reply.

Exit status: 0 accepted, 1 refused by the robot (its reason printed), 2 anything else
(no such run or robot, no answer).
"""

from __future__ import annotations

import pathlib
import time

import yaml

from maslam_robot import auth

from .launcher import LaunchError

EXIT_ACCEPTED, EXIT_REFUSED = 0, 1


def run_identity(out: pathlib.Path) -> tuple[str, bytes]:
    """The run id and key of the run whose ``--out`` is ``out``."""
    path = out / "params" / "testbed.yaml"
    try:
        params = yaml.safe_load(path.read_text())["/testbed"]["ros__parameters"]
        run_id, key_file = str(params["run_id"]), str(params["key_file"])
    except (OSError, KeyError, TypeError, yaml.YAMLError) as exc:
        raise LaunchError(f"{path}: not the parameters of a run ({exc})")
    key_path = pathlib.Path(key_file)
    if not key_path.is_absolute():  # multi-host parameter files: relative to <out>
        key_path = out / key_path
    try:
        return run_id, auth.read_key_file(str(key_path))
    except auth.KeyFileError as exc:
        raise LaunchError(str(exc))


def post_task(
    out: pathlib.Path,
    domain: int,
    robot_id: int,
    task_id: int,
    waypoint,
    robots_needed: int,
    radius: float,
    timeout: float = 30.0,
) -> tuple[int, str]:
    """Post the task; ``(exit status, message)``."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from maslam_msgs_py.srv import PostTask

    run_id, key = run_identity(out)
    guard = auth.MessageGuard(run_id, key, first_seq=time.time_ns() // 1000)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(domain))
    node = rclpy.create_node("maslam_post_task", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        name = f"/robot{robot_id}/post_task"
        client = node.create_client(PostTask, name)
        if not client.wait_for_service(timeout_sec=timeout):
            return 2, f"no {name} in ROS domain {domain} within {timeout:g} s (is the run going?)"
        req = PostTask.Request()
        req.task_id, req.robots_needed = int(task_id), int(robots_needed)
        req.waypoint_x, req.waypoint_y = (float(v) for v in waypoint)
        req.radius = float(radius)
        req.poster = "user"
        guard.sign_request("PostTask", req)
        future = client.call_async(req)
        executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            client.remove_pending_request(future)
            return 2, f"{name} did not answer within {timeout:g} s"
        resp = future.result()
        refusal = guard.check_reply("PostTask", f"robot{robot_id}", resp, req.mac)
        if refusal is not None:
            return 2, f"the reply of {name} was refused: {refusal}"
        if resp.accepted:
            return EXIT_ACCEPTED, f"task {task_id} accepted by robot {robot_id}"
        return EXIT_REFUSED, f"task {task_id} refused by robot {robot_id}: {resp.reason}"
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown(context=context)
