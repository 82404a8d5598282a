"""LockedActionClient under stress over real DDS: goals sent from a thread that is not the
executor's (as ff_control's goal thread sends its increments) while responses, results,
feedback and status flow; none lost, none duplicated, no exception (rclpy#1123). The client
side runs on each executor ff_control can use (``ff_control.node.make_executor``)."""

from __future__ import annotations

import threading
import time

import pytest
from rclpy.action import ActionServer

from ff_control.action_client import LockedActionClient
from ff_interfaces.action import Move
from support import spinning

GOALS = 1000
SLOW_EVERY = 5      # every 5th request pauses between its send and its registration


class _SlowRegistration:
    """The client's C handle, pausing after some goal requests are sent: rclpy registers the
    request's future only after that, so an unlocked client would handle the response first
    and drop it ("Ignoring unexpected goal response")."""

    def __init__(self, handle) -> None:
        self._handle = handle
        self._sent = 0

    def send_goal_request(self, request):
        sequence = self._handle.send_goal_request(request)
        self._sent += 1
        if self._sent % SLOW_EVERY == 0:
            time.sleep(0.005)
        return sequence

    def __getattr__(self, name):
        return getattr(self._handle, name)

    def __enter__(self):
        return self._handle.__enter__()

    def __exit__(self, *exc):
        return self._handle.__exit__(*exc)


def _executor(kind: str, context):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor

    return (EventsExecutor(context=context) if kind == "events"
            else SingleThreadedExecutor(context=context))


@pytest.mark.parametrize("client_executor", ["single_threaded", "events"])
def test_goals_sent_from_another_thread_all_complete_once(rclpy_context, ros_domain_id,
                                                          client_executor):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    server_node = rclpy.create_node("locked_client_server", context=rclpy_context)
    client_node = rclpy.create_node("locked_client_client", context=rclpy_context)
    server_exec = SingleThreadedExecutor(context=rclpy_context)
    client_exec = _executor(client_executor, rclpy_context)

    def execute(handle):
        feedback = Move.Feedback()
        feedback.elapsed = handle.request.timeout
        handle.publish_feedback(feedback)
        handle.succeed()
        result = Move.Result()
        result.reply_code = int(handle.request.timeout)     # the goal's number, back
        return result

    ActionServer(server_node, Move, "/locked_client_check", execute, result_timeout=3.0)
    client = LockedActionClient(client_node, Move, "/locked_client_check")
    client._client_handle = _SlowRegistration(client._client_handle)
    server_exec.add_node(server_node)
    client_exec.add_node(client_node)
    lock = threading.Lock()
    responses: list[int] = []
    results: list[int] = []
    feedback: list[float] = []

    def on_result(future) -> None:
        with lock:
            results.append(future.result().result.reply_code)

    def on_goal(number: int, future) -> None:
        with lock:
            responses.append(number)
        future.result().get_result_async().add_done_callback(on_result)

    def on_feedback(msg) -> None:
        with lock:
            feedback.append(msg.feedback.elapsed)

    try:
        with spinning(server_exec, client_exec) as errors:
            assert client.wait_for_server(timeout_sec=10.0)
            deadline = time.monotonic() + 60.0
            for i in range(GOALS):
                goal = Move.Goal()
                goal.kind = 8
                goal.timeout = float(i)
                # This (the test's) thread sends, the client executor's thread takes responses.
                client.send_goal_async(goal, on_feedback).add_done_callback(
                    lambda f, n=i: on_goal(n, f))
                while time.monotonic() < deadline:      # at most 4 in flight
                    with lock:
                        if len(responses) >= i - 3:
                            break
                    time.sleep(0.0002)
            while time.monotonic() < deadline:
                with lock:
                    if len(results) >= GOALS:
                        break
                time.sleep(0.02)
            assert not errors, errors
            with lock:
                assert sorted(responses) == list(range(GOALS)), f"{len(responses)} responses"
                assert sorted(results) == list(range(GOALS)), f"{len(results)} results"
                assert len(set(feedback)) == len(feedback)      # none delivered twice
    finally:
        server_exec.shutdown()
        client_exec.shutdown()
        client.destroy()
        client_node.destroy_node()
        server_node.destroy_node()
