"""BridgeMover's Move goals against a stock rclpy ActionServer over real DDS (the outside
reference for the action protocol): goals sent from a thread that is not the executor's, as
ff_control's goal thread sends its increments; accepted, succeeded, aborted with a reply code
and rejected goals each complete once with the server's result. The client speaks the goal
and result services alone (``move_client.MoveClient``, on a thread of its own): it takes no
status array, yet rcl_action's graph lists it as the action's client (``ros2 action info``)."""

from __future__ import annotations

import time

import pytest
from rclpy.action import ActionServer, GoalResponse
from rclpy.action.graph import get_action_client_names_and_types_by_node

from ff_control.bridge_mover import BridgeMover
from ff_control.node import make_executor
from ff_interfaces.action import Move
from support import spinning

ACTION = "/kawasaki/move"
GOALS = 300
REJECT = 7      # goals whose timeout is a multiple of 7 are rejected by the server
ABORT = 5       # ... of 5 (and not 7) abort with reply code ABORT_CODE
ABORT_CODE = 3


def _execute(handle) -> Move.Result:
    number = int(handle.request.timeout)
    feedback = Move.Feedback()
    feedback.elapsed = float(number)
    handle.publish_feedback(feedback)       # published, never converted by the client
    result = Move.Result()
    result.message = f"goal {number}"
    if number % ABORT == 0:
        result.reply_code = ABORT_CODE
        handle.abort()
    else:
        result.success = True
        handle.succeed()
    return result


def _on_goal(request) -> GoalResponse:
    return GoalResponse.REJECT if int(request.timeout) % REJECT == 0 else GoalResponse.ACCEPT


@pytest.fixture
def server_and_client(rclpy_context, ros_domain_id, request):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    server_node = rclpy.create_node("mover_check_server", context=rclpy_context)
    client_node = rclpy.create_node("mover_check_client", context=rclpy_context)
    # Two nodes on the client's executor, as in ff_control (see node.make_executor).
    other_node = rclpy.create_node("mover_check_other", context=rclpy_context)
    server_exec = SingleThreadedExecutor(context=rclpy_context)
    client_exec = make_executor(request.param, context=rclpy_context)
    ActionServer(server_node, Move, ACTION, _execute, goal_callback=_on_goal,
                 result_timeout=5.0)
    mover = BridgeMover(client_node)
    server_exec.add_node(server_node)
    client_exec.add_node(client_node)
    client_exec.add_node(other_node)
    try:
        with spinning(server_exec, client_exec) as errors:
            yield server_node, client_node, mover, errors
    finally:
        assert mover.close()
        server_exec.shutdown()
        client_exec.shutdown()
        for node in (other_node, client_node, server_node):
            node.destroy_node()


@pytest.mark.parametrize("server_and_client", ["events", "single_threaded"], indirect=True)
def test_move_goals_from_another_thread_each_complete_once_with_the_servers_result(
        server_and_client):
    server_node, client_node, mover, errors = server_and_client
    deadline = time.monotonic() + 10.0
    while not mover.move_ready() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert mover.move_ready()
    calls = []
    deadline = time.monotonic() + 60.0
    for i in range(GOALS):
        # This (the test's) thread sends, the client executor's thread takes the responses.
        calls.append(mover.send(Move.Goal.KIND_FLANGE_RELATIVE, [0.0] * 6, float(i)))
        while sum(not c.event.is_set() for c in calls) > 2 and time.monotonic() < deadline:
            time.sleep(0.0002)      # at most 3 in flight
    for call in calls:
        assert call.event.wait(max(0.1, deadline - time.monotonic()))
    assert not errors, errors
    for i, call in enumerate(calls):
        if i % REJECT == 0:
            assert call.error == "the bridge rejected the move goal", (i, call.error)
            assert not call.accepted_at
            continue
        assert call.error is None, (i, call.error)
        assert call.accepted_at, i
        assert call.result.message == f"goal {i}"
        if i % ABORT == 0:
            assert not call.result.success
            assert call.result.reply_code == ABORT_CODE
        else:
            assert call.result.success
    # No status array reaches the client (the server publishes one per goal state change);
    # the feedback topic is subscribed (raw) and makes the node the action's client.
    assert server_node.count_subscribers(f"{ACTION}/_action/status") == 0
    assert server_node.count_subscribers(f"{ACTION}/_action/feedback") == 1
    deadline = time.monotonic() + 5.0
    listed = []
    while time.monotonic() < deadline:
        listed = get_action_client_names_and_types_by_node(server_node, client_node.get_name(),
                                                            "/")
        if listed:
            break
        time.sleep(0.05)
    assert listed == [(ACTION, ["ff_interfaces/action/Move"])]
