"""The goal runner's ``Mover`` over the bridge: /kawasaki/move, /kawasaki/hold, the loop.

A Move goal is sent on the calling thread (the goal thread); its goal and result responses
are taken on the Move client's own thread (:class:`ff_control.move_client.MoveClient`), which
completes the increment's :class:`~ff_control.mover.MoveCall` and so wakes the goal thread
directly: no executor sits between the bridge's result and the next refill. The Move action
is spoken over its goal and result services alone: the bridge's status arrays and feedback
are never converted. The hold and the controller-side loop are plain service calls whose
responses the executor handles.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable

import numpy as np
from rclpy.node import Node
from std_srvs.srv import Trigger

from ff_control.loop import MODE_POSITION
from ff_control.move_client import MoveClient
from ff_control.mover import MoveCall
from ff_interfaces.action import Move
from ff_interfaces.srv import ControllerLoop

#: Test hook: ``FF_CONTROL_FAULT=move_response:N`` raises inside the handling of the N-th
#: move's goal response (on the Move client's thread), as rclpy's own action client once did
#: in the executor (issue 17.2).
FAULT_ENV = "FF_CONTROL_FAULT"


class InjectedFault(RuntimeError):
    """Raised by the FF_CONTROL_FAULT test hook."""


class BridgeMover:
    """The runner's :class:`~ff_control.goal_runner.Mover` over the bridge's interfaces.

    Move goals and holds go straight out from the calling thread; Move responses are handled
    on the Move client's thread, the hold's and the loop's on the executor's.

    Args:
        node: the node the clients belong to.
        on_error: called once with the exception that ended the Move client's thread (see
            :class:`~ff_control.move_client.MoveClient`).
    """

    def __init__(self, node: Node,
                 on_error: Callable[[BaseException], None] | None = None) -> None:
        self._node = node
        self._log = node.get_logger()
        self.responses = 0
        self._fault_at = _fault_count("move_response")
        self._move = MoveClient(node, Move, "/kawasaki/move",
                                on_goal_response=self._on_goal_response, on_error=on_error)
        self._hold = node.create_client(Trigger, "/kawasaki/hold")
        self._loop = node.create_client(ControllerLoop, "/kawasaki/controller_loop")

    def move_ready(self) -> bool:
        return self._move.server_is_ready()

    def hold_ready(self) -> bool:
        return self._hold.service_is_ready()

    def send(self, kind: int, target: np.ndarray, timeout: float) -> MoveCall:
        goal = Move.Goal()
        goal.kind = int(kind)
        goal.target = [float(v) for v in target]
        goal.timeout = float(timeout)
        return self._move.send(goal)

    def _on_goal_response(self) -> None:
        self.responses += 1
        if self._fault_at and self.responses >= self._fault_at:
            raise InjectedFault(f"{FAULT_ENV}=move_response:{self._fault_at}: injected fault "
                                f"in the response of move #{self.responses}")

    def close(self) -> bool:
        """End the Move client's thread (calls in flight end with an error); True if it
        ended within its budget."""
        return self._move.close()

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
