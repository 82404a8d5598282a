"""ff_control's Move client: goals over the action's goal and result services, their
responses taken on a wait set and a thread of its own and handed to the goal thread.

A Move increment's result is what lets the goal thread refill the bridge's queue. Taken by
ff_control's executor (rclpy's EventsExecutor) a response waited behind every wrench sample
and state message, and its future's done callback ran as one more executor task: under load
that hop read p50 1.9 / p99 55 ms (issue 16), and refills that came too late stopped the arm
(stop-and-go on d71_conservative). Here the two service clients are entities of the
ff_control node (the ROS graph names it the action's client, as before) that no executor is
given: :class:`MoveClient`'s thread waits on them and a guard condition alone, takes each
response as it lands and completes its :class:`~ff_control.mover.MoveCall` there, which
wakes the goal thread directly. The result request goes out from that thread on acceptance,
as ``ros2 action send_goal`` asks for it (the server answers at the goal's end).

Requests are sent from any thread (the goal thread): a request's sending and its
registration are one step under the lock its response's lookup takes, so a response never
finds its request half-registered (the race of rclpy issue #1123). An exception raised while
a response is handled ends the thread: every call still in flight ends with that error (the
goal thread stops waiting for them, and holds), and ``on_error(err)`` is called (ff_control
makes its executor raise it: the process holds the robot and exits, issue 17.2). However the
thread ends (that error, :meth:`MoveClient.close`, the context's shutdown), the calls still in
flight end with the reason as their error, and every later send is refused with it.

With ``FF_CONTROL_MOVE_TRACE`` set to a file path, one line per result response
(:class:`ff_control.trace.MoveTrace`).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
from action_msgs.msg import GoalStatus
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import qos_profile_services_default
from rclpy.type_support import check_is_valid_srv_type

from ff_control import trace
from ff_control.mover import MoveCall, MoveResult

log = logging.getLogger(__name__)

POLL = 0.25         # [s] longest wait before the thread looks at the context again
REJECTED = "the bridge rejected the move goal"
CLOSED = "ff_control's Move client closed"
CONTEXT_DOWN = ("ff_control's context shut down: the Move response thread ended (the call's "
                "response can no longer be taken)")
EXPIRED = ("the bridge no longer knew the move goal (its result expired before it was "
           "asked for)")


class MoveClient:
    """Move goals of a stock ROS 2 action server, over its goal and result services alone
    (rcl_action's ``<name>/_action/send_goal`` and ``/_action/get_result``), their responses
    taken on a thread of its own (see the module docstring).

    The feedback topic is subscribed raw and never converted: rcl_action's graph (``ros2
    action info``) names the node as the action's client by that subscription. No status
    array is taken and no cancel is offered (ff_control stops the robot with a hold).

    Args:
        node: the node the clients belong to (its executor never sees them).
        action_type: the action (``ff_interfaces.action.Move``).
        name: the action's name (``/kawasaki/move``).
        on_goal_response: called on the response thread before each goal response is
            handled (a test hook may raise there).
        on_error: called once with the exception that ended the response thread (None:
            it is logged only).
    """

    def __init__(self, node, action_type, name: str,
                 on_goal_response: Callable[[], None] | None = None,
                 on_error: Callable[[BaseException], None] | None = None) -> None:
        impl = action_type.Impl
        self._goal_srv, self._result_srv = impl.SendGoalService, impl.GetResultService
        self._result_type = action_type.Result
        self.context = node.context
        qos = qos_profile_services_default.get_c_qos_profile()
        for srv_type in (self._goal_srv, self._result_srv):
            check_is_valid_srv_type(srv_type)       # loads its type support, as create_client
        # Not node.create_client: an executor takes the responses of every client in a node's
        # list (the EventsExecutor ignores callback groups), and these are this thread's.
        with node.handle:
            self._goal = _rclpy.Client(node.handle, self._goal_srv,
                                       f"{name}/_action/send_goal", qos)
            self._result = _rclpy.Client(node.handle, self._result_srv,
                                         f"{name}/_action/get_result", qos)
        self._node = node
        self._feedback = node.create_subscription(
            impl.FeedbackMessage, f"{name}/_action/feedback", _ignore, 10, raw=True)
        self._on_goal_response = on_goal_response
        self._on_error = on_error
        self._lock = threading.Lock()
        self._goals: dict[int, tuple[MoveCall, object]] = {}      # sequence -> call, goal id
        self._results: dict[int, tuple[MoveCall, object]] = {}
        self._wake = GuardCondition(None, None, context=self.context)
        self._stopping = False
        self._closed = False
        self._ended: str | None = None      # why the thread ended (no more sends), if it has
        self.error: BaseException | None = None     # what ended the thread, if anything
        self._trace = trace.moves_from_env()
        self._thread = threading.Thread(target=self._run, name="ff_control-move", daemon=True)
        self._thread.start()

    # -- any thread -------------------------------------------------------------------------

    def server_is_ready(self) -> bool:
        """True if the server's goal and result services are available."""
        return (self._goal.service_server_is_available()
                and self._result.service_server_is_available())

    def wait_for_server(self, timeout_sec: float) -> bool:
        """Wait up to ``timeout_sec`` [s] for both services; True if they are available."""
        deadline = time.monotonic() + timeout_sec
        while not self.server_is_ready():
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.01)
        return True

    def send(self, goal) -> MoveCall:
        """Send ``goal`` (an ``action_type.Goal``) now, on the calling thread; the returned
        call is accepted and done from the response thread (or at once with an error when
        the request could not be sent or the thread has ended)."""
        call = MoveCall()
        request = self._goal_srv.Request()
        # 16 random bytes as a uint8 array: the UUID setter then checks no element.
        request.goal_id.uuid = np.frombuffer(os.urandom(16), dtype=np.uint8)
        request.goal = goal
        with self._lock:
            error = self._refusal()
            if error is None:
                try:
                    sequence = self._goal.send_request(request)
                except Exception as err:  # noqa: BLE001 - reported on the call
                    error = f"the move goal could not be sent: {err!r}"
                else:
                    self._goals[sequence] = (call, request.goal_id)
        if error is not None:
            call.done(error=error)
        return call

    def in_flight(self) -> int:
        """Calls whose goal or result response has not been taken yet."""
        with self._lock:
            return len(self._goals) + len(self._results)

    def close(self, timeout: float = 1.0) -> bool:
        """End the response thread (calls in flight end with an error) and destroy the two
        clients; True if the thread ended within ``timeout`` [s]. Closing again does
        nothing more."""
        with self._lock:
            self._stopping = True
            if self._closed:
                return True
        self._wake.trigger()
        self._thread.join(timeout)
        ended = not self._thread.is_alive()
        if ended:
            self._closed = True
            self._end(CLOSED)
            self._goal.destroy_when_not_in_use()
            self._result.destroy_when_not_in_use()
            self._wake.destroy()
            if self._trace is not None:
                self._trace.close()
        return ended

    # -- the response thread ----------------------------------------------------------------

    def _run(self) -> None:
        try:
            self._serve()
        except BaseException as err:  # noqa: BLE001 - every call in flight learns it
            if not self._stopping and self.context.ok():
                with self._lock:
                    self.error = err
                log.error("ff_control's Move response thread ended: %r", err)
                self._end(f"ff_control's Move response thread died: {err!r}")
                if self._on_error is not None:
                    self._on_error(err)
                return
            # else: the context went down under the wait, or close() came: as below
        # However the loop ends, no call stays pending on a thread that no longer takes
        # responses, and none is sent after (review L5: the context's shutdown left them
        # waiting until close()).
        if self._stopping:
            self._end(CLOSED)
            return
        failed = self._end(CONTEXT_DOWN)
        if failed:
            log.warning("ff_control's Move response thread ended with its context: %d calls "
                        "in flight failed", failed)

    def _serve(self) -> None:
        with self._goal, self._result, self._wake.handle, self.context.handle:
            wait_set = _rclpy.WaitSet(0, 1, 0, 2, 0, 0, self.context.handle)
            while not self._stopping and self.context.ok():
                wait_set.clear_entities()
                wait_set.add_guard_condition(self._wake.handle)
                wait_set.add_client(self._goal)
                wait_set.add_client(self._result)
                wait_set.wait(int(POLL * 1e9))
                if self._stopping:
                    return
                ready = wait_set.get_ready_entities("client")
                if self._goal.pointer in ready:
                    self._take_goal_responses()
                if self._result.pointer in ready:
                    self._take_result_responses()

    def _taken(self, client, response_type, pending: dict, what: str) -> Iterator[tuple]:
        """Yield (header, response, (call, goal id)) for each response ``client`` has, its
        request looked up in ``pending`` under the lock its sending took."""
        while True:
            with self._lock:
                header, response = client.take_response(response_type)
                if header is None:
                    return
                entry = pending.pop(header.request_id.sequence_number, None)
            if entry is None:
                log.warning("a Move %s response matched no request (ignored)", what)
                continue
            yield header, response, entry

    def _take_goal_responses(self) -> None:
        for _header, response, entry in self._taken(self._goal, self._goal_srv.Response,
                                                    self._goals, "goal"):
            call, goal_id = entry
            try:
                if self._on_goal_response is not None:
                    self._on_goal_response()
                if not response.accepted:
                    call.done(error=REJECTED)
                    continue
                call.accepted()
                request = self._result_srv.Request()
                request.goal_id = goal_id
                with self._lock:
                    sequence = self._result.send_request(request)
                    self._results[sequence] = entry
            except BaseException as err:
                call.done(error=f"ff_control's Move response thread died: {err!r}")
                raise

    def _take_result_responses(self) -> None:
        for header, response, (call, goal_id) in self._taken(
                self._result, self._result_srv.Response, self._results, "result"):
            taken_ns = time.time_ns() if self._trace is not None else 0
            if response.status == GoalStatus.STATUS_UNKNOWN:
                call.done(error=EXPIRED)
            else:
                r = response.result
                call.done(MoveResult(bool(r.success), int(r.reply_code), r.message))
            if self._trace is not None:
                self._trace.result(bytes(goal_id.uuid), header.source_timestamp, taken_ns)

    def _refusal(self) -> str | None:
        """Why no goal can be sent now (under the lock), or None."""
        if self.error is not None:
            return f"ff_control's Move response thread died: {self.error!r}"
        if self._stopping:
            return CLOSED
        return self._ended

    def _end(self, why: str) -> int:
        """No more sends (each is refused with ``why``); every call in flight ends with
        ``why`` as its error. Returns how many did."""
        with self._lock:
            if self._ended is None:
                self._ended = why
            entries = list(self._goals.values()) + list(self._results.values())
            self._goals.clear()
            self._results.clear()
        for call, _goal_id in entries:
            call.done(error=why)
        return len(entries)


def _ignore(_data: bytes) -> None:
    """The feedback subscription's callback: raw bytes, never converted."""
