"""ff_control's Move client (``ff_control.move_client``) over real DDS against a stock rclpy
ActionServer (and raw services where the server's answer must be one a stock server rarely
gives): the responses are taken on the client's own thread, so they complete the goal
thread's calls while the node's executor is blocked; a raise in the response handling ends
that thread with on_error and ends every call in flight with the error; close(), and the
context's shutdown, end the calls still in flight; a result the server no longer keeps is an
error."""

from __future__ import annotations

import threading
import time

import pytest
from action_msgs.msg import GoalStatus
from rclpy.action import ActionServer

from ff_control.bridge_mover import BridgeMover
from ff_control.move_client import CONTEXT_DOWN, EXPIRED, MoveClient
from ff_control.node import make_executor
from ff_interfaces.action import Move
from support import spinning

ACTION = "/move_client_check"
WAIT = 20.0         # [s] liveness bound on a loaded machine, not a timing figure


def _execute(handle) -> Move.Result:
    handle.succeed()
    result = Move.Result()
    result.success = True
    result.reply_code = int(handle.request.timeout)     # the goal's number, back
    return result


@pytest.fixture
def server(rclpy_context, ros_domain_id):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("move_client_server", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    ActionServer(node, Move, ACTION, _execute, result_timeout=5.0)
    ActionServer(node, Move, "/kawasaki/move", _execute, result_timeout=5.0)
    executor.add_node(node)
    try:
        with spinning(executor) as errors:
            yield node, errors
    finally:
        executor.shutdown()
        node.destroy_node()


def _goal(number: int) -> Move.Goal:
    goal = Move.Goal()
    goal.kind = Move.Goal.KIND_FLANGE_RELATIVE
    goal.timeout = float(number)
    return goal


def _wait_ready(ready) -> None:
    deadline = time.monotonic() + WAIT
    while not ready() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert ready()


def test_move_results_reach_the_goal_thread_while_the_nodes_executor_is_blocked(
        server, rclpy_context):
    """ff_control's executor may be busy (samples, a slow callback): the Move results must
    not wait for it (issue 16: the result's hop through the executor was p99 55 ms)."""
    import rclpy

    _, server_errors = server
    client_node = rclpy.create_node("move_client_blocked", context=rclpy_context)
    other_node = rclpy.create_node("move_client_other", context=rclpy_context)
    executor = make_executor("events", context=rclpy_context)
    release = threading.Event()
    blocking = threading.Event()

    def block() -> None:
        blocking.set()
        release.wait(2 * WAIT)

    mover = BridgeMover(client_node)
    executor.add_node(client_node)
    executor.add_node(other_node)
    try:
        with spinning(executor) as errors:
            _wait_ready(mover.move_ready)
            executor.create_task(block)     # the node's executor is stuck from here on
            assert blocking.wait(WAIT)
            calls = [mover.send(Move.Goal.KIND_FLANGE_RELATIVE, [0.0] * 6, float(i))
                     for i in range(10)]
            for call in calls:
                assert call.event.wait(WAIT), "a Move result waited for the node's executor"
            release.set()
            assert not errors and not server_errors, (errors, server_errors)
        assert [c.result.reply_code for c in calls] == list(range(10))
        assert all(c.accepted_at and c.error is None for c in calls)
    finally:
        release.set()
        close = getattr(mover, "close", None)
        if close is not None:
            assert close()
        executor.shutdown()
        other_node.destroy_node()
        client_node.destroy_node()


def _never_executed_server(rclpy_context, name: str):
    """A stock ActionServer on ACTION whose goals are accepted and never executed: their
    results stay asked for (calls in flight) until the test ends."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node(name, context=rclpy_context)
    accepted: list = []
    ActionServer(node, Move, ACTION, _execute, handle_accepted_callback=accepted.append)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    return node, executor, accepted


def _wait_accepted(calls) -> None:
    _wait_ready(lambda: all(c.accepted_at for c in calls))
    assert not any(c.event.is_set() for c in calls)


def test_a_raise_in_the_response_handling_ends_the_thread_and_every_call_in_flight(
        rclpy_context, ros_domain_id):
    # Two calls in flight (accepted, their results not yet come: the server never runs
    # them) when the third goal's response raises: all three end with the error (review L6).
    import rclpy

    server_node, executor, _accepted = _never_executed_server(rclpy_context,
                                                              "move_client_holding")
    node = rclpy.create_node("move_client_raising", context=rclpy_context)
    responses = []
    errors: list[BaseException] = []

    def on_goal_response() -> None:
        responses.append(1)
        if len(responses) == 3:
            raise ValueError("injected in the third goal response")

    client = MoveClient(node, Move, ACTION, on_goal_response=on_goal_response,
                        on_error=errors.append)
    try:
        with spinning(executor) as server_errors:
            assert client.wait_for_server(WAIT)
            first = [client.send(_goal(i)) for i in range(2)]
            _wait_accepted(first)
            assert client.in_flight() == 2
            third = client.send(_goal(2))
            for call in [*first, third]:
                assert call.event.wait(WAIT), "a call in flight outlived its response thread"
                assert "Move response thread died: ValueError('injected in the third goal " \
                       "response')" in call.error, call.error
                assert call.result is None
            deadline = time.monotonic() + WAIT
            while not errors and time.monotonic() < deadline:
                time.sleep(0.01)
            assert len(errors) == 1 and isinstance(errors[0], ValueError)
            assert client.error is errors[0]
            later = client.send(_goal(3))       # nothing is sent once the thread has died
            assert later.event.is_set()
            assert "Move response thread died: ValueError" in later.error
            assert client.in_flight() == 0
            assert not server_errors, server_errors
    finally:
        assert client.close()
        executor.shutdown()
        node.destroy_node()
        server_node.destroy_node()


def test_the_contexts_shutdown_ends_the_calls_in_flight_and_later_sends(ros_domain_id):
    # review L5: ff_control's context going down (not through close()) ended the response
    # thread silently; the calls in flight then waited until close(), and a send after it
    # was still registered to wait for a response no thread takes. (The server shares the
    # client's context, one DDS participant: it goes down with it, and no response comes.)
    import rclpy
    from rclpy.context import Context

    own = Context()
    rclpy.init(context=own)
    server_node, executor, _accepted = _never_executed_server(own, "move_client_outliving")
    node = rclpy.create_node("move_client_context_down", context=own)
    client = MoveClient(node, Move, ACTION)
    try:
        with spinning(executor):
            assert client.wait_for_server(WAIT)
            calls = [client.send(_goal(i)) for i in range(2)]
            _wait_accepted(calls)
            own.try_shutdown()
            for call in calls:
                assert call.event.wait(WAIT), "a call in flight outlived its context"
                assert call.error == CONTEXT_DOWN and call.result is None
            later = client.send(_goal(3))
            assert later.event.is_set() and later.error == CONTEXT_DOWN
            assert client.in_flight() == 0
    finally:
        own.try_shutdown()
        assert client.close()
        executor.shutdown()
        node.destroy_node()
        server_node.destroy_node()


def test_close_ends_the_calls_in_flight_with_an_error(rclpy_context, ros_domain_id):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    server_node = rclpy.create_node("move_client_slow_server", context=rclpy_context)
    node = rclpy.create_node("move_client_closing", context=rclpy_context)
    finish = threading.Event()

    def execute(handle) -> Move.Result:
        finish.wait(WAIT)       # the goal runs until the test lets it end
        handle.succeed()
        return Move.Result(success=True)

    executor = SingleThreadedExecutor(context=rclpy_context)
    ActionServer(server_node, Move, ACTION, execute)
    executor.add_node(server_node)
    client = MoveClient(node, Move, ACTION)
    try:
        with spinning(executor):
            assert client.wait_for_server(WAIT)
            call = client.send(_goal(1))
            deadline = time.monotonic() + WAIT
            while not call.accepted_at and time.monotonic() < deadline:
                time.sleep(0.01)
            assert call.accepted_at and not call.event.is_set()
            assert client.close()
            assert call.event.is_set()
            assert call.error == "ff_control's Move client closed"
            after = client.send(_goal(2))
            assert after.error == "ff_control's Move client closed"
            finish.set()
    finally:
        finish.set()
        client.close()
        executor.shutdown()
        node.destroy_node()
        server_node.destroy_node()


def test_a_result_the_server_no_longer_keeps_is_an_error(rclpy_context, ros_domain_id):
    """The action protocol's answer for a goal ID the server does not know (its result
    expired): ``STATUS_UNKNOWN``, served here by raw services, as rcl_action would."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    impl = Move.Impl
    server_node = rclpy.create_node("move_client_forgetful", context=rclpy_context)
    node = rclpy.create_node("move_client_asking", context=rclpy_context)

    def send_goal(request, response):
        response.accepted = True
        return response

    def get_result(request, response):
        response.status = GoalStatus.STATUS_UNKNOWN
        return response

    server_node.create_service(impl.SendGoalService, f"{ACTION}/_action/send_goal", send_goal)
    server_node.create_service(impl.GetResultService, f"{ACTION}/_action/get_result",
                               get_result)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(server_node)
    client = MoveClient(node, Move, ACTION)
    try:
        with spinning(executor) as errors:
            assert client.wait_for_server(WAIT)
            call = client.send(_goal(1))
            assert call.event.wait(WAIT)
            assert call.accepted_at
            assert call.error == EXPIRED
            assert not errors, errors
    finally:
        client.close()
        executor.shutdown()
        node.destroy_node()
        server_node.destroy_node()


def test_the_move_trace_writes_one_line_per_result(server, rclpy_context, monkeypatch,
                                                   tmp_path):
    """With FF_CONTROL_MOVE_TRACE set, each result response is one line: the goal id (hex),
    the server's write stamp, the take stamp [ns, system clock], the call's completion
    [monotonic ns] (ff_control.trace.MoveTrace)."""
    import rclpy

    path = tmp_path / "moves.trace"
    monkeypatch.setenv("FF_CONTROL_MOVE_TRACE", str(path))
    node = rclpy.create_node("move_client_traced", context=rclpy_context)
    client = MoveClient(node, Move, ACTION)
    try:
        assert client.wait_for_server(WAIT)
        calls = [client.send(_goal(n)) for n in (1, 2, 3)]
        for call in calls:
            assert call.event.wait(WAIT) and call.error is None
    finally:
        assert client.close()
        node.destroy_node()
    rows = [line.split() for line in path.read_text().splitlines()]
    assert len(rows) == 3 and all(len(row) == 4 for row in rows)
    assert len({row[0] for row in rows}) == 3 and all(len(row[0]) == 32 for row in rows)
    assert all(int(value) > 0 for row in rows for value in row[1:])


GOALS = 1000
SLOW_EVERY = 5      # every 5th goal request pauses between its send and its registration


class _SlowRegistration(dict):
    """MoveClient's registry of goal requests, pausing before every SLOW_EVERY-th entry,
    i.e. after that request went out: were sending and registering not one step under the
    lock the response thread's lookup takes, that response would be taken first and dropped
    ("a Move goal response matched no request", rclpy#1123's race)."""

    def __init__(self) -> None:
        super().__init__()
        self.registered = 0

    def __setitem__(self, sequence, entry) -> None:
        self.registered += 1
        if self.registered % SLOW_EVERY == 0:
            time.sleep(0.005)
        super().__setitem__(sequence, entry)


def _warnings(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "ff_control.move_client"][:5]


@pytest.mark.parametrize("client_executor", ["single_threaded", "events"])
def test_goals_sent_from_another_thread_all_end_once_with_their_own_result(
        rclpy_context, ros_domain_id, client_executor, monkeypatch, caplog):
    """review N2: MoveClient under stress (as tests/ff_control/test_action_client.py does for
    LockedActionClient): GOALS goals sent from the test's thread (ff_control's goal thread),
    at most 4 in flight, the client's node spun by each executor ff_control can use (which
    must never take these responses); every call ends exactly once, with its own result."""
    import logging

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from ff_control import mover

    ended: dict[int, int] = {}      # id(call) -> times done() was called
    real_done = mover.MoveCall.done

    def counted(call, *args, **kwargs) -> None:
        ended[id(call)] = ended.get(id(call), 0) + 1
        real_done(call, *args, **kwargs)

    monkeypatch.setattr(mover.MoveCall, "done", counted)
    caplog.set_level(logging.WARNING, logger="ff_control.move_client")
    server_node = rclpy.create_node("move_client_stress_server", context=rclpy_context)
    client_node = rclpy.create_node("move_client_stress_client", context=rclpy_context)
    ActionServer(server_node, Move, ACTION, _execute, result_timeout=5.0)
    server_exec = SingleThreadedExecutor(context=rclpy_context)
    server_exec.add_node(server_node)
    client_exec = make_executor(client_executor, context=rclpy_context)
    client_exec.add_node(client_node)
    client = MoveClient(client_node, Move, ACTION)
    client._goals = slow = _SlowRegistration()
    calls: list = []
    try:
        with spinning(server_exec, client_exec) as errors:
            assert client.wait_for_server(WAIT)
            for i in range(GOALS):
                calls.append(client.send(_goal(i)))
                until = time.monotonic() + WAIT
                while sum(not c.event.is_set() for c in calls[-8:]) >= 4:
                    assert time.monotonic() < until, (f"goal {i}: 4 calls still in flight "
                                                      f"after {WAIT} s", _warnings(caplog))
                    time.sleep(0.0002)
            for i, call in enumerate(calls):
                assert call.event.wait(WAIT), (f"goal {i} never ended", _warnings(caplog))
            assert not errors, errors
        assert slow.registered == GOALS
        failed = [(i, c.error) for i, c in enumerate(calls) if c.error is not None]
        assert failed == [], failed[:5]
        assert [c.result.reply_code for c in calls] == list(range(GOALS))
        assert all(c.accepted_at for c in calls)
        assert sorted(ended.get(id(c), 0) for c in calls) == [1] * GOALS, "a call ended twice"
        assert client.in_flight() == 0
        assert _warnings(caplog) == []
    finally:
        assert client.close()
        server_exec.shutdown()
        client_exec.shutdown()
        client_node.destroy_node()
        server_node.destroy_node()
