"""ff_control's executors (ff_control.node.make_executor, Spinner) over a real rclpy context:
both nodes run on the EventsExecutor (no guard conditions), a coroutine waiting for another
thread resumes on Spinner.wake with no other traffic, and a task that raises ends the spin."""

from __future__ import annotations

import threading
import types

import pytest
from rclpy.action import CancelResponse
from rclpy.task import Future

from ff_control.errors import ParameterError
from ff_control.node import ControlNode, Spinner, _Handle, make_executor
from ff_control.sensing import SensingNode

KINDS = ["events", "single_threaded"]
LONG = 60.0         # [s] a slice this long ends only by a wake (the test fails on its join)


def _spin_in_thread(spinner: Spinner, errors: list, slices: int = 1) -> threading.Thread:
    def spin() -> None:
        try:
            for _ in range(slices):
                spinner.spin_once(timeout_sec=LONG)
        except BaseException as err:  # noqa: BLE001 - reported by the test
            errors.append(err)
    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    return thread


def test_an_unknown_executor_is_refused():
    with pytest.raises(ParameterError, match="'events' or 'single_threaded'"):
        make_executor("multi_threaded")


@pytest.mark.parametrize("kind", KINDS)
def test_both_nodes_run_on_the_executor(rclpy_context, ros_domain_id, kind):
    control = ControlNode(context=rclpy_context)
    sensing = SensingNode(control.config, control.pipeline, control.averager, control.runner,
                          context=rclpy_context)
    executor = make_executor(kind, rclpy_context)
    try:
        # The EventsExecutor refuses guard conditions.
        assert not list(control.guards) and not list(sensing.guards)
        executor.add_node(control)
        executor.add_node(sensing)
        spinner = Spinner(executor, kind == "events")
        control.wake_executor = spinner.wake
        for _ in range(5):
            spinner.spin_once(timeout_sec=0.05)     # takes both nodes' entities
        # The goal thread's end: _run_goal completes the Future and wakes the executor.
        done, resumed = Future(), []

        async def waiting() -> None:
            resumed.append(await done)

        executor.create_task(waiting)
        spinner.spin_once(timeout_sec=0.05)
        errors: list = []
        thread = _spin_in_thread(spinner, errors)
        done.set_result("outcome")
        control._poke()
        thread.join(LONG / 2)
        assert not thread.is_alive(), "the wake did not end the slice"
        for _ in range(20):     # the single-threaded one runs one callback per spin_once
            if resumed:
                break
            spinner.spin_once(timeout_sec=0.05)
        assert resumed == ["outcome"] and not errors
    finally:
        executor.shutdown(timeout_sec=1.0)
        sensing.destroy_node()
        control.destroy_node()


@pytest.mark.parametrize("kind", KINDS)
def test_a_crash_on_another_thread_is_raised_by_the_spin(rclpy_context, kind):
    # Both nodes, as in main(): jazzy's EventsExecutor (rclpy 7.1.6) segfaults when a task
    # raises while exactly one node is on it (see make_executor).
    control = ControlNode(context=rclpy_context)
    sensing = SensingNode(control.config, control.pipeline, control.averager, control.runner,
                          context=rclpy_context)
    executor = make_executor(kind, rclpy_context)
    try:
        executor.add_node(control)
        executor.add_node(sensing)
        spinner = Spinner(executor, kind == "events")
        control.wake_executor = spinner.wake
        spinner.spin_once(timeout_sec=0.05)
        errors: list = []
        thread = _spin_in_thread(spinner, errors, slices=2)
        threading.Thread(target=control.fail, args=(ValueError("goal thread broke"),)).start()
        thread.join(LONG / 2)
        assert not thread.is_alive()
        assert len(errors) == 1 and "goal thread died" in str(errors[0])
        assert isinstance(errors[0].__cause__, ValueError)
    finally:
        executor.shutdown(timeout_sec=1.0)
        sensing.destroy_node()
        control.destroy_node()


def test_an_accepted_cancel_flags_the_running_goal_and_wakes_its_thread(rclpy_context):
    """A streaming goal's thread sleeps while nothing is due (ff_control.streaming): the
    cancel callback wakes it, and flags the goal at once (rclpy marks it CANCELING only
    after the callback returned). A cancel of another goal touches neither."""
    control = ControlNode(context=rclpy_context)
    try:
        running, other = object(), object()
        control._handle = _Handle(running, control)
        control.runner._run = types.SimpleNamespace(wake=threading.Event())
        assert control._on_cancel(other) == CancelResponse.ACCEPT
        assert not control._handle.cancelled and not control.runner._run.wake.is_set()
        assert control._on_cancel(running) == CancelResponse.ACCEPT
        assert control._handle.is_cancel_requested and control.runner._run.wake.is_set()
    finally:
        control.runner._run = None
        control.destroy_node()


def test_main_sets_the_gils_switch_interval_before_anything_starts(monkeypatch):
    # A stop signal before rclpy.init: main returns at once, after its process setup.
    import sys

    from ff_control import node

    monkeypatch.setattr(node, "enable_stack_dumps", lambda: None)
    monkeypatch.setattr(node.StopSignals, "stopped_early", lambda self, name: True)
    before = sys.getswitchinterval()
    try:
        sys.setswitchinterval(0.005)            # CPython's default
        assert node.main([]) == 0
        assert sys.getswitchinterval() == pytest.approx(0.0005)    # as sim_cell, the bridge
    finally:
        sys.setswitchinterval(before)
