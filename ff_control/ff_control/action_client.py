"""Action clients: rclpy's under one lock (``LockedActionClient``), and a lean one over the
goal and result services alone (``GoalResultClient``, ff_control's Move increments).

Works around rclpy issue #1123 ("Race condition in ActionClient.*_goal_async functions
which result in futures that never complete", https://github.com/ros2/rclpy/issues/1123;
fix proposed in https://github.com/ros2/rclpy/pull/1308, not in Jazzy's rclpy 7.1): the
client sends a goal, cancel or result request and only then records the pending future, and
its response handling checks and deletes entries of the same dicts without a lock. With
more than one thread the response can be handled in between ("Ignoring unexpected goal
response", a future that never completes) or two threads delete one entry (``KeyError``
in the executor, issue 17.2). Retire this class once the rclpy in use has that fix.

Here sending a request and handling a response (``execute``) hold one lock, so neither sees
the other half-done. ff_control's goal thread sends its Move goals
(``ff_control.bridge_mover.BridgeMover``) while the single-threaded executor handles the
responses; their futures belong to the executor, so done callbacks always run there.
Feedback callbacks run under the lock and must not block.
"""

from __future__ import annotations

import os
import threading
import time

import numpy as np
from rclpy.action import ActionClient


class LockedActionClient(ActionClient):
    """ActionClient whose requests are registered before their responses are processed."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # Reentrant: a done callback run inline by a response may send the next request.
        self._request_lock = threading.RLock()

    def send_goal_async(self, goal, feedback_callback=None, goal_uuid=None):
        with self._request_lock:
            return super().send_goal_async(goal, feedback_callback, goal_uuid)

    def _cancel_goal_async(self, goal_handle):
        with self._request_lock:
            return super()._cancel_goal_async(goal_handle)

    def _get_result_async(self, goal_handle):
        with self._request_lock:
            return super()._get_result_async(goal_handle)

    def _remove_pending_goal_request(self, future):
        with self._request_lock:
            super()._remove_pending_goal_request(future)

    def _remove_pending_cancel_request(self, future):
        with self._request_lock:
            super()._remove_pending_cancel_request(future)

    def _remove_pending_result_request(self, future):
        with self._request_lock:
            super()._remove_pending_result_request(future)

    def take_data(self):
        # The executor's take of responses, results, feedback and status: never at the same
        # time as another thread's send on the same rcl action client.
        with self._request_lock:
            return super().take_data()

    async def execute(self, taken_data):
        # ActionClient.execute awaits nothing but a feedback callback, which is a plain
        # function here: the whole handling runs in this one step, under the lock.
        with self._request_lock:
            return await super().execute(taken_data)


class GoalResultClient:
    """A client of a stock ROS 2 action server over the action protocol's goal and result
    services alone (rcl_action's ``<action>/_action/send_goal`` and ``/_action/get_result``).

    rclpy's ActionClient also takes and converts every status array the server publishes
    (one per goal state change, each listing every goal the server still keeps) and every
    feedback message, and handles each of them, and each response, as a waitable of its
    own (a wait set, ``take_data``, a coroutine, a ``ClientGoalHandle``). For a client that
    sends ~20 goals/s and needs only their acceptance and result, that was most of a goal's
    cost on the executor thread (ff_control's Move increments, issue 16). Here a goal is one
    request and its response, and the result request goes out on acceptance, as
    ``ros2 action send_goal`` does: the server answers it at the goal's end.

    The feedback topic is subscribed raw and never converted: rcl_action's graph (``ros2
    action info``) names a node as an action's client by that subscription. Cancelling is
    not offered (ff_control stops the robot with a hold). Requests may be sent from any
    thread: rclpy's ``Client.call_async`` registers the future under the lock its response
    handling takes. The futures' done callbacks run on the executor as tasks, so an
    exception raised in one comes out of the executor's spin.

    Args:
        node: the node that owns the two service clients and the feedback subscription.
        action_type: the action (e.g. ``ff_interfaces.action.Move``).
        name: the action's name (e.g. ``/kawasaki/move``).
    """

    def __init__(self, node, action_type, name: str) -> None:
        impl = action_type.Impl
        self._goal_request = impl.SendGoalService.Request
        self._result_request = impl.GetResultService.Request
        self._goal = node.create_client(impl.SendGoalService, f"{name}/_action/send_goal")
        self._result = node.create_client(impl.GetResultService, f"{name}/_action/get_result")
        self._feedback = node.create_subscription(
            impl.FeedbackMessage, f"{name}/_action/feedback", _ignore, 10, raw=True)

    def server_is_ready(self) -> bool:
        """True if the server's goal and result services are available."""
        return self._goal.service_is_ready() and self._result.service_is_ready()

    def wait_for_server(self, timeout_sec: float) -> bool:
        """Wait up to ``timeout_sec`` [s] for both services; True if they are available."""
        deadline = time.monotonic() + timeout_sec
        return (self._goal.wait_for_service(timeout_sec)
                and self._result.wait_for_service(max(0.0, deadline - time.monotonic())))

    def send_goal_async(self, goal):
        """Send ``goal`` (an ``action_type.Goal``); return ``(goal_id, future)``.

        The future's result is the ``SendGoal`` response (``accepted``, ``stamp``);
        ``goal_id`` (a ``unique_identifier_msgs/UUID``) names the goal to
        :meth:`get_result_async`.
        """
        request = self._goal_request()
        # 16 random bytes as a uint8 array: the UUID setter then checks no element (a list
        # is checked value by value; uuid.uuid4() builds an object around the same bytes).
        request.goal_id.uuid = np.frombuffer(os.urandom(16), dtype=np.uint8)
        request.goal = goal
        return request.goal_id, self._goal.call_async(request)

    def get_result_async(self, goal_id):
        """Ask for the result of an accepted goal; the future's result is the ``GetResult``
        response: ``status`` (``action_msgs/GoalStatus.STATUS_*``: SUCCEEDED, ABORTED,
        CANCELED, or UNKNOWN when the server no longer keeps the goal) and ``result``."""
        request = self._result_request()
        request.goal_id = goal_id
        return self._result.call_async(request)


def _ignore(_data: bytes) -> None:
    """The feedback subscription's callback: raw bytes, never converted."""
