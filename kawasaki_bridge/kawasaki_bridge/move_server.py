"""The ``/kawasaki/move`` action server of the bridge node, waited on by a thread of its own.

On the bridge's MultiThreadedExecutor a goal request waited for the executor's wake-up, a
rebuild of the wait set over every entity of the bridge node (publishers' event handlers,
parameter services, timers, the hold and loop services) and a hand-over to a pool thread
before the goal callback ran: sent by ff_control -> the goal callback was ~1.5 ms mean, p99
2.3 ms (issue 16, the action hop). The action server stays an entity of the one bridge node
(the ROS graph, ``ros2 node info`` and ``ros2 action info`` name ``kawasaki_bridge``), but
in the :class:`Apart` callback group no executor waits on it: :class:`EntityLoop` waits on
its entities alone (a wait set of the goal, cancel and result services and the expiry
timer, the bridge's ``/kawasaki/controller_wrench`` subscription, and a guard condition to
stop) and runs each callback on the thread that woke. A second EntityLoop serves the
bridge's ``/kawasaki/hold`` alone (a service: taken on its thread, answered from another).

That thread must never block, so a goal's execution (which waits for the move's
completion) runs on :class:`GoalThreads` (:meth:`OwnThreadsActionServer.notify_execute`),
as the MultiThreadedExecutor ran it on a pool thread: rclpy runs a coroutine awaiting
another thread's future again on every spin (a busy loop), and a blocking one would stall a
single-threaded executor. rclpy's own handling of requests and executions (its abort of a
goal left active, its logging of a raising callback, the result sent when the result future
completes) is kept as it is.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import queue
import threading
import time
from collections.abc import Callable

from rclpy.action import ActionServer
from rclpy.callback_groups import CallbackGroup
from rclpy.guard_condition import GuardCondition
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

log = logging.getLogger(__name__)


class GoalThreads:
    """Daemon threads that run goal executions, one each; a thread is added when none is
    idle, so an execution never waits for another one to end.

    Args:
        name: the threads' name prefix.
    """

    def __init__(self, name: str) -> None:
        self.name = name
        self._jobs: queue.SimpleQueue[Callable[[], None] | None] = queue.SimpleQueue()
        self._lock = threading.Lock()
        self._idle = 0          # threads waiting for a job and not yet promised one
        self._threads: list[threading.Thread] = []
        self._closed = False
        self.failures = 0       # jobs that raised (logged)

    @property
    def threads(self) -> int:
        """Threads started so far."""
        return len(self._threads)

    def submit(self, job: Callable[[], None]) -> None:
        """Run ``job()`` on an idle thread, or on a new one when none is idle.

        After :meth:`close` the job runs on the calling thread: a goal accepted while the
        bridge stopped sent nothing (the node is closing, its link is down), so its
        execution ends at once, and its goal still gets its result.
        """
        with self._lock:
            closed = self._closed
            if not closed:
                if self._idle:
                    self._idle -= 1
                else:
                    thread = threading.Thread(target=self._run,
                                              name=f"{self.name}-{len(self._threads)}",
                                              daemon=True)
                    self._threads.append(thread)
                    thread.start()
                # Queued under the lock: :meth:`shut`'s end markers, queued under it too,
                # come after every job submitted before it (a job queued behind them was
                # never run: a hold's answer lost, its caller left waiting).
                self._jobs.put(job)
        if closed:
            self._call(job)

    def close(self, timeout: float = 1.0) -> bool:
        """End the threads once their jobs are done; True if all ended within ``timeout``
        [s] (a job still running keeps its thread, a daemon, until it returns)."""
        self.shut()
        return self.join(time.monotonic() + timeout)

    def shut(self) -> None:
        """Take no more jobs onto the threads (later ones run on their caller's thread) and
        tell each thread to end once the jobs before are done; returns at once."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            for _ in self._threads:
                self._jobs.put(None)

    def join(self, deadline: float) -> bool:
        """Wait until :meth:`shut`'s threads have ended or ``deadline`` [s, monotonic]
        (one budget for all, not one each); True if all ended."""
        with self._lock:
            threads = list(self._threads)
        for thread in threads:
            thread.join(max(0.0, deadline - time.monotonic()))
        return not any(t.is_alive() for t in threads)

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            self._call(job)
            with self._lock:
                self._idle += 1

    def _call(self, job: Callable[[], None]) -> None:
        try:
            job()
        except Exception:  # noqa: BLE001 - one job's bug must not end the thread
            self.failures += 1
            log.exception("%s: a goal execution raised", self.name)


class Apart(CallbackGroup):
    """The callback group of entities served by an :class:`EntityLoop`: no executor ever
    waits on them or runs their callbacks (``can_execute`` is always False)."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class OwnThreadsActionServer(ActionServer):
    """An ActionServer whose goal executions run on :class:`GoalThreads`, never as tasks
    of an executor.

    The execute callback must be a plain function (it may block): rclpy's execution
    coroutine around it then completes in one step on the goal's thread.

    Args:
        *args: as :class:`rclpy.action.ActionServer`.
        threads: where the executions run.
        request_done: called after each goal request was handled (accepted or not), on
            its thread.
        **kwargs: as :class:`rclpy.action.ActionServer`.
    """

    def __init__(self, *args, threads: GoalThreads,
                 request_done: Callable[[], None] | None = None, **kwargs) -> None:
        self._threads = threads
        self._request_done = request_done
        super().__init__(*args, **kwargs)

    async def _execute_goal_request(self, request_header_and_message):
        # rclpy's handling of one goal request (goal callback, goal handle, response, status,
        # accepted callback), then ``request_done()`` on the same thread: the bridge learns
        # that a request its goal callback acted on was never accepted.
        try:
            await super()._execute_goal_request(request_header_and_message)
        finally:
            if self._request_done is not None:
                self._request_done()

    def notify_execute(self, goal_handle, execute_callback) -> None:
        # rclpy's notify_execute makes this an executor task; here it goes to a thread.
        if execute_callback is None:
            execute_callback = self._execute_callback
        if execute_callback is None:
            return
        self._threads.submit(lambda: _run_to_end(self._execute_goal(execute_callback,
                                                                    goal_handle)))


class EntityLoop:
    """Wait on a few entities of a node (in the :class:`Apart` group) alone, and run their
    callbacks on the calling thread: subscriptions, waitables (an action server) and
    services.

    A service's callback here is ``take(request, header)``: it answers when it can, from any
    thread, with ``service.send_response(response, header)`` (the header also carries the
    request's DDS source and reception stamps), so the loop never waits for an answer.

    Args:
        context: their rclpy context.
    """

    def __init__(self, context) -> None:
        self.context = context
        self.waitables: list = []
        self.subscriptions: list = []
        #: (service, take(request, header)) pairs
        self.services: list[tuple[object, Callable[[object, object], None]]] = []
        self._wake = GuardCondition(None, None, context=context)
        self._stopping = False
        self.handled = 0        # callbacks run

    def run(self, poll: float, on_error: Callable[[Exception], None] | None = None) -> None:
        """Serve until :meth:`stop` or the context's shutdown; wait at most ``poll`` [s] at a
        time. A callback that raises ends the loop: ``on_error(err)``, or it propagates."""
        while not self._stopping and self.context.ok():
            try:
                self.spin_once(poll)
            except Exception as err:
                if not self.context.ok():
                    return      # the context went down under the wait
                if on_error is None:
                    raise
                on_error(err)
                return

    def spin_once(self, timeout: float) -> int:
        """Wait up to ``timeout`` [s]; run the callbacks of what is ready; return how many."""
        work: list[Callable[[], None]] = []
        with contextlib.ExitStack() as stack:
            stack.enter_context(self.context.handle)
            stack.enter_context(self._wake.handle)
            subs, guards, services = len(self.subscriptions), 1, len(self.services)
            timers = clients = events = 0
            for sub in self.subscriptions:
                stack.enter_context(sub.handle)
            for srv, _take in self.services:
                stack.enter_context(srv.handle)
            for waitable in self.waitables:
                stack.enter_context(waitable)
                n = waitable.get_num_entities()
                subs += n.num_subscriptions
                guards += n.num_guard_conditions
                timers += n.num_timers
                clients += n.num_clients
                services += n.num_services
                events += n.num_events
            wait_set = _rclpy.WaitSet(subs, guards, timers, clients, services, events,
                                      self.context.handle)
            wait_set.clear_entities()
            wait_set.add_guard_condition(self._wake.handle)
            for sub in self.subscriptions:
                wait_set.add_subscription(sub.handle)
            for srv, _take in self.services:
                wait_set.add_service(srv.handle)
            for waitable in self.waitables:
                waitable.add_to_wait_set(wait_set)
            wait_set.wait(int(timeout * 1e9))
            if self._stopping:
                return 0
            if self.services:
                ready = wait_set.get_ready_entities("service")
                for srv, take in self.services:
                    if srv.handle.pointer in ready:
                        taken = srv.handle.service_take_request(srv.srv_type.Request)
                        if taken is not None and taken[1] is not None:
                            work.append(functools.partial(take, *taken))
            ready = wait_set.get_ready_entities("subscription")
            for sub in self.subscriptions:
                if sub.handle.pointer in ready:
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)
                    if taken is not None:
                        work.append(functools.partial(sub.callback, taken[0]))
            for waitable in self.waitables:
                if waitable.is_ready(wait_set):
                    data = waitable.take_data()
                    work.append(functools.partial(_run_to_end, waitable.execute(data)))
        for callback in work:
            callback()
        self.handled += len(work)
        return len(work)

    def stop(self) -> None:
        """End :meth:`run` now (any thread)."""
        self._stopping = True
        self._wake.trigger()

    def destroy(self) -> None:
        self._wake.destroy()


def _run_to_end(coroutine) -> None:
    """Run ``coroutine`` (rclpy's handling of requests or of one goal's execution) to its
    end in one step: every callback it awaits is a plain function."""
    try:
        coroutine.send(None)
    except StopIteration:
        return
    coroutine.close()
    raise RuntimeError("a Move server callback awaited: it must be a plain function "
                       "(it runs on a thread of its own, with no executor)")
