"""The goal runner's ``Mover`` over the bridge: /kawasaki/move, /kawasaki/hold, the loop.

A Move goal is sent on the calling thread (the goal thread), and every response is handled
on the executor's thread. The Move action is spoken over its goal and result services alone
(``action_client.GoalResultClient``): the bridge's status arrays and feedback are never
converted. rclpy's ``Client.call_async`` registers a request's future under the lock its
response handling takes, so the two threads never see each other half-done (the race of
rclpy#1123). The increment does not wait for an executor wake-up.
"""

from __future__ import annotations

import os
import threading
from functools import partial

import numpy as np
from action_msgs.msg import GoalStatus
from rclpy.node import Node
from std_srvs.srv import Trigger

from ff_control.action_client import GoalResultClient
from ff_control.loop import MODE_POSITION
from ff_control.mover import MoveCall, MoveResult
from ff_interfaces.action import Move
from ff_interfaces.srv import ControllerLoop

#: Test hook: ``FF_CONTROL_FAULT=move_response:N`` raises inside the executor's handling of
#: the N-th move's goal response, as rclpy's own action client once did (issue 17.2).
FAULT_ENV = "FF_CONTROL_FAULT"


class InjectedFault(RuntimeError):
    """Raised by the FF_CONTROL_FAULT test hook."""


class BridgeMover:
    """The runner's :class:`~ff_control.goal_runner.Mover` over the bridge's interfaces.

    Move goals and holds go straight out from the calling thread (rclpy's
    ``Client.call_async`` is locked); responses are handled on the executor's thread.
    """

    def __init__(self, node: Node) -> None:
        self._node = node
        self._log = node.get_logger()
        self._move = GoalResultClient(node, Move, "/kawasaki/move")
        self._hold = node.create_client(Trigger, "/kawasaki/hold")
        self._loop = node.create_client(ControllerLoop, "/kawasaki/controller_loop")
        self.responses = 0
        self._fault_at = _fault_count("move_response")

    def move_ready(self) -> bool:
        return self._move.server_is_ready()

    def hold_ready(self) -> bool:
        return self._hold.service_is_ready()

    def send(self, kind: int, target: np.ndarray, timeout: float) -> MoveCall:
        goal = Move.Goal()
        goal.kind = int(kind)
        goal.target = [float(v) for v in target]
        goal.timeout = float(timeout)
        call = MoveCall()
        goal_id, future = self._move.send_goal_async(goal)
        future.add_done_callback(partial(self._on_goal, call, goal_id))
        return call

    def _on_goal(self, call: MoveCall, goal_id, future) -> None:
        self.responses += 1
        if self._fault_at and self.responses >= self._fault_at:
            raise InjectedFault(f"{FAULT_ENV}=move_response:{self._fault_at}: injected fault "
                                f"in the response of move #{self.responses}")
        if future.exception() is not None:
            call.done(error=repr(future.exception()))
            return
        if not future.result().accepted:
            call.done(error="the bridge rejected the move goal")
            return
        call.accepted()
        self._move.get_result_async(goal_id).add_done_callback(partial(self._on_result, call))

    @staticmethod
    def _on_result(call: MoveCall, future) -> None:
        if future.exception() is not None:
            call.done(error=repr(future.exception()))
            return
        response = future.result()
        if response.status == GoalStatus.STATUS_UNKNOWN:
            call.done(error="the bridge no longer knew the move goal (its result expired "
                      "before it was asked for)")
            return
        r = response.result
        call.done(MoveResult(bool(r.success), int(r.reply_code), r.message))

    def hold(self, why: str) -> None:
        if not self._hold.service_is_ready():
            self._log.error(f"cannot hold the robot ({why}): /kawasaki/hold is not available")
            return
        self._hold.call_async(Trigger.Request())

    def controller_loop(self, mode: int | None, kp: list, ki: list) -> tuple[bool, str]:
        request = ControllerLoop.Request()
        if mode is None:
            request.mode = ControllerLoop.Request.MODE_STOP
        else:
            request.mode = (ControllerLoop.Request.MODE_POSITION if mode == MODE_POSITION
                            else ControllerLoop.Request.MODE_ORIENTATION)
            request.kp, request.ki = [float(v) for v in kp], [float(v) for v in ki]
        if not self._loop.service_is_ready():
            return False, "/kawasaki/controller_loop is not available"
        done = threading.Event()
        future = self._loop.call_async(request)
        future.add_done_callback(lambda _f: done.set())
        if not done.wait(2.0):
            return False, "no reply from /kawasaki/controller_loop within 2 s"
        if future.exception() is not None:
            return False, repr(future.exception())
        reply = future.result()
        return bool(reply.success), reply.message


def _fault_count(where: str) -> int:
    """Return N of ``FF_CONTROL_FAULT=<where>:N`` (0: no fault injected there)."""
    spec = os.environ.get(FAULT_ENV, "")
    name, _, count = spec.partition(":")
    return int(count or 1) if name == where else 0
