"""rclpy's action client under one lock (``LockedActionClient``; ff_tools' cell client).
ff_control's own Move increments go over ``ff_control.move_client.MoveClient``.

Works around rclpy issue #1123 ("Race condition in ActionClient.*_goal_async functions
which result in futures that never complete", https://github.com/ros2/rclpy/issues/1123;
fix proposed in https://github.com/ros2/rclpy/pull/1308, not in Jazzy's rclpy 7.1): the
client sends a goal, cancel or result request and only then records the pending future, and
its response handling checks and deletes entries of the same dicts without a lock. With
more than one thread the response can be handled in between ("Ignoring unexpected goal
response", a future that never completes) or two threads delete one entry (``KeyError``
in the executor, issue 17.2). Retire this class once the rclpy in use has that fix.

Here sending a request and handling a response (``execute``) hold one lock, so neither sees
the other half-done: one thread sends goals while an executor handles the responses; their
futures belong to the executor, so done callbacks always run there. Feedback callbacks run
under the lock and must not block.
"""

from __future__ import annotations

import threading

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
