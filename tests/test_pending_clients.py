"""The robots' get_map clients are never waited on by their node's executor
(``maslam_robot.ros.node.PeerClients``); the asking thread waits for its replies itself
(``wait_for_replies``). Every client of a service receives every reply of that service:
before this, an idle robot's executor woke for, took and dropped each reply that another
robot was sent. Checked on executors in this process (own domain), spun by ``spin()``:

- an idle robot takes none of the replies sent to another robot's requests (no executor
  takes any get_map reply), and its client is not in the executor's wait set;
- asked after more foreign replies than its reader keeps (depth 10), it gets the answer
  to its own request (robot 2's refusal names the asker) in at most two wakes, and
  nothing stays pending;
- a robot alone on its executor gets its replies while that executor blocks in spin().
"""

import threading

from rclpy.parameter import Parameter

from maslam_robot.exchange import MapRequest
from maslam_robot.ros.node import SlamRobotNode

TEAM = "1,2,3"


def robot(context, robot_id):
    return SlamRobotNode(
        context=context,
        namespace=f"/robot{robot_id}",
        parameter_overrides=[
            Parameter("robot_id", value=robot_id),
            Parameter("peers", value=TEAM),
            Parameter("exchange_timeout", value=30.0),
        ],
    )


def count_takes(executor):
    """Every client the executor takes a response from, in order."""
    taken = []
    take = executor._take_client

    def counting(client):
        taken.append(client)
        return take(client)

    executor._take_client = counting
    return taken


def ask(node, target, request):
    """``node``'s reply from ``target`` to ``request`` (from a thread, as a turn)."""
    out = []
    t = threading.Thread(target=lambda: out.extend(node.peers.request_all([(target, request)])))
    t.start()
    t.join(60.0)
    assert not t.is_alive()
    return out[0]


def test_an_idle_robot_takes_no_reply_sent_to_another(graph, monkeypatch):
    from maslam_robot.ros import node as robot_node

    context, add, thread = graph
    busy, server, idle = (add(robot(context, rid)) for rid in (1, 2, 3))
    executor = busy.executor
    assert executor is server.executor is idle.executor
    taken = count_takes(executor)
    thread.start()  # executor.spin(): no timeout, woken only by entities and guards
    idle_client = idle.peers._client(2)
    busy_client = busy.peers._client(2)
    assert busy_client.wait_for_service(timeout_sec=30.0)
    assert idle_client.wait_for_service(timeout_sec=30.0)
    assert not executor.can_execute(idle_client) and not executor.can_execute(busy_client)

    # robot 2 has taken no turn, so it refuses each asker by name: a reply tells whose
    replies = [ask(busy, 2, MapRequest(1, hard=True)) for _ in range(15)]
    assert all(r is not None and r.reason == "robot 1 is not in radio range" for r in replies)
    assert taken == []  # 15 replies of its service: taken by the asker's thread alone
    assert busy.peers.pending() == 0 and idle.peers.pending() == 0

    # its reader holds the foreign replies (at most its depth); its own is still its own,
    # and one wake takes them all (a take of a foreign reply returns nothing, as one of an
    # empty reader does: taking once a wake, it woke 11 times here)
    wakes = []
    take = robot_node.take_replies
    monkeypatch.setattr(robot_node, "take_replies", lambda c: (wakes.append(c), take(c)))
    own = ask(idle, 2, MapRequest(3, hard=True))
    assert 1 <= len(wakes) <= 2
    assert own is not None and own.reason == "robot 3 is not in radio range"
    assert taken == [] and idle.peers.pending() == 0


def test_a_robot_alone_on_its_executor_gets_its_replies(graph):
    """The asker on an executor of its own, nothing else on it, blocked in spin()
    (a reply left to that executor would never come: None after the 30 s timeout)."""
    from rclpy.executors import MultiThreadedExecutor

    context, add, thread = graph
    add(robot(context, 2))
    thread.start()
    asker = add(robot(context, 1), spin=False)
    own = MultiThreadedExecutor(num_threads=4, context=context)
    own.add_node(asker)
    spinner = threading.Thread(target=own.spin, daemon=True)
    spinner.start()
    try:
        assert asker.peers._client(2).wait_for_service(timeout_sec=30.0)
        for _ in range(3):
            reply = ask(asker, 2, MapRequest(1, hard=True))
            assert reply is not None and reply.reason == "robot 1 is not in radio range"
    finally:
        own.shutdown()
        spinner.join(10.0)
