"""kawasaki_bridge.move_server: an action server and a subscription of a node, in the Apart
group, served by a wait-set loop on a thread of its own (EntityLoop), the goals executing on
threads of their own (GoalThreads), over a real rclpy context and real DDS (an rclpy
ActionClient and a publisher on another node and executor of the same context).

The server stays the node's (the ROS graph names it), no executor takes its requests (the
node spun on one takes nothing of it), the loop does; a goal whose execute callback blocks neither
keeps the next goal request from being accepted and executed, nor makes the loop spin while
it waits (rclpy runs a coroutine that awaits another thread again on every spin: the busy
loop this design avoids); rclpy's own handling of an execute callback that raises (the goal
aborted, a result still sent) is kept.
"""

from __future__ import annotations

import threading
import time

import pytest
from action_msgs.msg import GoalStatus
from rclpy.action import ActionClient, CancelResponse, GoalResponse
from rclpy.action import get_action_server_names_and_types_by_node as rclpy_action_servers
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import String
from std_srvs.srv import Trigger

from ff_interfaces.action import Move
from ff_shutdown import SIGNAL_POLL
from kawasaki_bridge.move_server import Apart, EntityLoop, GoalThreads, OwnThreadsActionServer

WAIT = 20.0      # [s] a bound on every wait (a failing test never hangs)
BLOCKED = 1.0    # [s] how long the first goal's execution is held


# --- GoalThreads, no ROS ---------------------------------------------------------------------
def test_a_blocked_job_does_not_keep_the_next_one_waiting():
    threads = GoalThreads("t")
    gate, ran = threading.Event(), threading.Event()
    try:
        threads.submit(lambda: gate.wait(WAIT))
        threads.submit(ran.set)
        assert ran.wait(WAIT), "the second job waited for the blocked first one"
        assert threads.threads == 2
    finally:
        gate.set()
        assert threads.close(WAIT)


def test_an_idle_thread_is_reused_and_a_raising_job_does_not_end_it():
    threads = GoalThreads("t")
    names: list[str] = []
    try:
        for i in range(5):
            done = threading.Event()

            def job(done=done, fail=i == 2) -> None:
                names.append(threading.current_thread().name)
                done.set()
                if fail:
                    raise RuntimeError("a goal's bug")
            threads.submit(job)
            assert done.wait(WAIT)
            deadline = time.monotonic() + WAIT      # the thread is idle again
            while threads._idle == 0 and time.monotonic() < deadline:
                time.sleep(0.001)
        assert threads.threads == 1 and set(names) == {"t-0"}
        assert threads.failures == 1
    finally:
        assert threads.close(WAIT)


def test_after_close_a_job_runs_on_the_calling_thread():
    threads = GoalThreads("t")
    threads.submit(lambda: None)
    assert threads.close(WAIT)
    ran_on: list[threading.Thread] = []
    threads.submit(lambda: ran_on.append(threading.current_thread()))
    assert ran_on == [threading.current_thread()]



class _LatePut:
    """GoalThreads' job queue whose put of a job (not of an end marker) first waits for
    ``release``: the submitting thread losing its core between its check and its put."""

    def __init__(self, jobs, release: threading.Event) -> None:
        self.jobs, self.release = jobs, release
        self.putting = threading.Event()

    def get(self):
        return self.jobs.get()

    def put(self, job) -> None:
        if job is not None:
            self.putting.set()
            self.release.wait(BLOCKED)
        self.jobs.put(job)


def test_a_job_submitted_as_the_threads_close_still_runs():
    # REVIEW H2 (the hold-reply threads): a hold's answer submitted while the bridge stops
    # runs, on a thread or on its caller's; never queued behind the threads' end markers,
    # where no thread ever took it (its caller waited for an answer that never came).
    threads = GoalThreads("t")
    threads.submit(lambda: None)
    deadline = time.monotonic() + WAIT          # one thread, idle
    while threads._idle == 0 and time.monotonic() < deadline:
        time.sleep(0.001)
    release, ran = threading.Event(), threading.Event()
    late = _LatePut(threads._jobs, release)
    threads._jobs = late
    submitter = threading.Thread(target=threads.submit, args=(ran.set,))
    submitter.start()
    assert late.putting.wait(WAIT)
    closer = threading.Thread(target=threads.close, args=(WAIT,))
    closer.start()
    closer.join(0.2)          # (the old close was done by now; the new one waits for it)
    release.set()
    submitter.join(WAIT)
    closer.join(WAIT)
    assert ran.wait(WAIT), "a job submitted as the threads closed was never run"
    assert threads.join(time.monotonic() + WAIT)

# --- the action server over DDS --------------------------------------------------------------
class Server:
    """An OwnThreadsActionServer and a subscription in the Apart group, on an EntityLoop; the
    execute callback blocks on a gate for targets[0] == 1.0 and raises for 3.0. The node is
    also on a spinning executor, which must take none of them."""

    def __init__(self, context) -> None:
        self.gate = threading.Event()
        self.blocking = threading.Event()
        self.executed_on: list[str] = []
        self.goals = 0
        self.threads = GoalThreads("move-goal")
        self.node = Node("test_move_server", context=context)
        apart = Apart()
        self.server = OwnThreadsActionServer(
            self.node, Move, "/test/move", execute_callback=self._execute,
            goal_callback=self._on_goal, cancel_callback=lambda _h: CancelResponse.ACCEPT,
            result_timeout=5.0, threads=self.threads, callback_group=apart)
        self.heard: list[tuple[str, str]] = []
        sub = self.node.create_subscription(
            String, "/test/stream",
            lambda m: self.heard.append((m.data, threading.current_thread().name)), 10,
            callback_group=apart)
        self.loop = EntityLoop(context)
        self.loop.waitables.append(self.server)
        self.loop.subscriptions.append(sub)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.executor_stop = threading.Event()
        self.executor_thread = threading.Thread(target=spin, daemon=True,
                                                args=(self.executor, self.executor_stop))
        self.executor_thread.start()
        self.spins = 0
        spin_once = self.loop.spin_once

        def counted(timeout: float) -> bool:
            self.spins += 1
            return spin_once(timeout)
        self.loop.spin_once = counted
        self.errors: list[Exception] = []
        self.thread = threading.Thread(target=self.loop.run,
                                       args=(SIGNAL_POLL, self.errors.append),
                                       name="move-server", daemon=True)
        self.thread.start()

    def _on_goal(self, _goal) -> GoalResponse:
        self.goals += 1
        return GoalResponse.ACCEPT

    def _execute(self, goal_handle) -> Move.Result:
        self.executed_on.append(threading.current_thread().name)
        target = goal_handle.request.target[0]
        if target == 1.0:
            self.blocking.set()
            self.gate.wait(WAIT)
        if target == 3.0:
            raise RuntimeError("an execute callback's bug")
        goal_handle.succeed()
        return Move.Result(success=True, message=f"target {target}")

    def close(self) -> None:
        self.gate.set()
        self.threads.close(WAIT)
        self.loop.stop()
        self.thread.join(WAIT)
        assert not self.thread.is_alive(), "the loop did not stop"
        self.executor_stop.set()
        self.executor_thread.join(WAIT)
        self.executor.shutdown(timeout_sec=2.0)
        self.loop.destroy()
        self.server.destroy()
        self.node.destroy_node()


def spin(executor, stop: threading.Event) -> None:
    while not stop.is_set() and executor.context.ok():
        executor.spin_once(timeout_sec=SIGNAL_POLL)


class Client:
    """An rclpy ActionClient on a node and executor of its own."""

    def __init__(self, context) -> None:
        self.node = Node("test_move_client", context=context)
        self.client = ActionClient(self.node, Move, "/test/move")
        self.publisher = self.node.create_publisher(String, "/test/stream", 10)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=spin, args=(self.executor, self.stop),
                                       daemon=True)
        self.thread.start()

    def result(self, first: float):
        """Send a goal with target[0] = ``first``; return the future of its result."""
        done = threading.Event()
        box: dict = {}

        def accepted(future) -> None:
            box["result"] = future.result().get_result_async()
            box["result"].add_done_callback(lambda _f: done.set())
        self.client.send_goal_async(Move.Goal(kind=3, target=[first] + [0.0] * 5)
                                    ).add_done_callback(accepted)
        return done, box

    def close(self) -> None:
        self.stop.set()
        self.thread.join(WAIT)
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()


@pytest.fixture
def pair(rclpy_context, ros_domain_id):
    server = Server(rclpy_context)
    client = Client(rclpy_context)
    try:
        assert client.client.wait_for_server(timeout_sec=WAIT)
        yield server, client
    finally:
        client.close()
        server.close()


def test_the_loop_not_the_executor_takes_the_stream_and_the_server_stays_the_nodes(pair):
    server, client = pair
    deadline = time.monotonic() + WAIT
    while not server.heard and time.monotonic() < deadline:
        client.publisher.publish(String(data="w"))
        time.sleep(0.05)
    assert server.heard and {name for _, name in server.heard} == {"move-server"}
    # The ROS graph names the node as the action's server.
    names = client.node.get_node_names_and_namespaces()
    assert ("test_move_server", "/") in names
    servers = rclpy_action_servers(client.node, "test_move_server", "/")
    assert ("/test/move", ["ff_interfaces/action/Move"]) in servers


def test_a_goal_executing_does_not_keep_the_next_one_from_being_served(pair):
    server, client = pair
    first_done, first = client.result(1.0)
    assert server.blocking.wait(WAIT), "the first goal never executed"
    spins = server.spins
    second_done, second = client.result(2.0)
    assert second_done.wait(WAIT), "the second goal waited for the first one's execution"
    response = second["result"].result()
    assert response.status == GoalStatus.STATUS_SUCCEEDED
    assert response.result.message == "target 2.0"
    time.sleep(BLOCKED)
    # Waiting, the executor slept in its wait set: a few spins per SIGNAL_POLL (0.1 s) at
    # most, where an execution awaiting the gate as a coroutine would spin it thousands of
    # times a second.
    assert server.spins - spins < 60, f"{server.spins - spins} spins in {BLOCKED} s"
    assert server.errors == []
    assert not first_done.is_set()
    server.gate.set()
    assert first_done.wait(WAIT)
    assert first["result"].result().status == GoalStatus.STATUS_SUCCEEDED
    assert all(name.startswith("move-goal-") for name in server.executed_on)
    assert server.threads.threads == 2


def test_an_execute_callback_that_raises_ends_its_goal_aborted_with_a_result(pair):
    server, client = pair
    done, box = client.result(3.0)
    assert done.wait(WAIT)
    assert box["result"].result().status == GoalStatus.STATUS_ABORTED
    # ... and the server serves the next goal.
    done, box = client.result(4.0)
    assert done.wait(WAIT)
    assert box["result"].result().status == GoalStatus.STATUS_SUCCEEDED


# --- EntityLoop: a raising callback is reported, never a silently dead thread ------------------
def test_a_callback_that_raises_ends_the_loop_through_on_error(rclpy_context, ros_domain_id):
    node = Node("test_entity_loop", context=rclpy_context)
    publisher_node = Node("test_entity_loop_pub", context=rclpy_context)
    loop = EntityLoop(rclpy_context)

    def boom(_msg) -> None:
        raise RuntimeError("a callback's bug")
    loop.subscriptions.append(node.create_subscription(String, "/test/boom", boom, 10,
                                                       callback_group=Apart()))
    publisher = publisher_node.create_publisher(String, "/test/boom", 10)
    errors: list[Exception] = []
    thread = threading.Thread(target=loop.run, args=(SIGNAL_POLL, errors.append), daemon=True)
    try:
        thread.start()
        deadline = time.monotonic() + WAIT
        while thread.is_alive() and time.monotonic() < deadline:
            publisher.publish(String(data="x"))
            time.sleep(0.05)
        assert not thread.is_alive(), "the loop went on after its callback raised"
        assert [str(e) for e in errors] == ["a callback's bug"]
        publisher.publish(String(data="x"))
        with pytest.raises(RuntimeError, match="a callback's bug"):
            for _ in range(int(WAIT / SIGNAL_POLL)):
                loop.spin_once(SIGNAL_POLL)
                publisher.publish(String(data="x"))
    finally:
        loop.destroy()
        node.destroy_node()
        publisher_node.destroy_node()


# --- EntityLoop: a service taken on the loop, answered later from another thread ------------
def test_a_service_is_taken_on_the_loop_and_answered_from_another_thread(rclpy_context,
                                                                         ros_domain_id):
    # The node is also on a spinning executor, which must take none of the requests; the
    # loop takes a second request while the first one's answer is still outstanding.
    node = Node("test_entity_loop_srv", context=rclpy_context)
    caller = Client(rclpy_context)
    service = node.create_service(Trigger, "/test/trigger", lambda _q, r: r,
                                  callback_group=Apart())
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    executor_stop = threading.Event()
    executor_thread = threading.Thread(target=spin, args=(executor, executor_stop),
                                       daemon=True)
    loop = EntityLoop(rclpy_context)
    taken: list[tuple[object, str]] = []

    def take(_request, header) -> None:
        taken.append((header, threading.current_thread().name))
    loop.services.append((service, take))
    errors: list[Exception] = []
    thread = threading.Thread(target=loop.run, args=(SIGNAL_POLL, errors.append),
                              name="srv-loop", daemon=True)
    client = caller.node.create_client(Trigger, "/test/trigger")
    try:
        executor_thread.start()
        thread.start()
        assert client.wait_for_service(timeout_sec=WAIT)
        first = client.call_async(Trigger.Request())
        second = client.call_async(Trigger.Request())
        deadline = time.monotonic() + WAIT
        while len(taken) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [name for _, name in taken] == ["srv-loop", "srv-loop"]
        assert not first.done() and not second.done()    # nobody answered: not the executor
        for k, (header, _) in enumerate(reversed(taken)):
            answer = threading.Thread(target=service.send_response,
                                      args=(Trigger.Response(success=True, message=str(k)),
                                            header))
            answer.start()
            answer.join(WAIT)
        deadline = time.monotonic() + WAIT
        while not (first.done() and second.done()) and time.monotonic() < deadline:
            time.sleep(0.01)
        assert (first.result().message, second.result().message) == ("1", "0")
        assert errors == []
    finally:
        loop.stop()
        thread.join(WAIT)
        executor_stop.set()
        executor_thread.join(WAIT)
        executor.shutdown(timeout_sec=2.0)
        caller.close()
        loop.destroy()
        node.destroy_node()
