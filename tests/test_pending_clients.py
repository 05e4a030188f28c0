"""The robots' get_map clients are waited on only while a request of theirs is pending
(``maslam_robot.ros.node.PendingClients``): every client of a service receives every
reply of that service, so before this an idle robot's executor woke for, took and dropped
each reply that another robot was sent. Checked on one executor in this process (own
domain), spun by ``spin()`` (it blocks until an entity or a guard condition wakes it):

- an idle robot takes none of the replies sent to another robot's requests, and its
  client is out of the wait set until it asks;
- asked after more foreign replies than its reader keeps (depth 10), it gets the answer
  to its own request (robot 2's refusal names the asker);
- a request is answered while the executor blocks with no timeout: the wake after
  sending rebuilds the wait set with the client (without it the call would wait for its
  timeout, 30 s, and return None).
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


def test_an_idle_robot_takes_no_reply_sent_to_another(graph):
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
    assert not executor.can_execute(idle_client)  # nothing pending: not waited on

    # robot 2 has taken no turn, so it refuses each asker by name: a reply tells whose
    replies = [ask(busy, 2, MapRequest(1, hard=True)) for _ in range(15)]
    assert all(r is not None and r.reason == "robot 1 is not in radio range" for r in replies)
    assert idle_client not in taken  # 15 replies of its service, none taken by it
    assert taken.count(busy_client) >= 15
    assert busy.peers.pending() == 0 and idle.peers.pending() == 0

    # its reader holds the foreign replies (at most its depth); its own is still its own
    own = ask(idle, 2, MapRequest(3, hard=True))
    assert own is not None and own.reason == "robot 3 is not in radio range"
    assert idle_client in taken
    assert idle.peers.pending() == 0
    assert not executor.can_execute(idle_client)


def test_a_request_wakes_the_askers_executor(graph):
    """The asker on an executor of its own, nothing else on it: only the wake after
    sending puts its client in the wait set (else it would wait its 30 s timeout)."""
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
