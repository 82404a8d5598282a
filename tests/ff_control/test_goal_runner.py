"""The pure goal runner (ff_control.goal_runner) with a fake mover: every end reason."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from runner_fakes import POSITION, FakeHandle, Running, Sensor, _values, make, pushed, wait_for

from ff_control import params
from ff_control.goal_runner import Goal, Status
from ff_control.loop import KIND_FLANGE_RELATIVE, MODE_ORIENTATION, MODE_POSITION, Reason
from ff_control.mover import MoveResult


def test_cancel_ends_cancelled_and_holds():
    runner, mover, averager = make()
    with pushed(runner, averager, 10.0) as (_, run):
        wait_for(lambda: len(run.handle.feedback) >= 3)
        run.handle.cancel = True
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED and outcome.cycles >= 3
    assert mover.kinds()[-1] == "hold"
    assert all(e[1] == KIND_FLANGE_RELATIVE for e in mover.events if e[0] == "move")
    assert not runner.running


def test_duration_ends_without_a_hold():
    runner, mover, averager = make()
    with Sensor(averager, runner):
        outcome = Running(runner, Goal(MODE_POSITION, duration=0.2)).result()
    assert outcome.reason == Reason.DURATION, outcome.message
    assert "hold" not in mover.kinds()


@pytest.mark.parametrize("lost, reason, words", [
    ("sampling", Reason.SENSOR_STALE, "no wrench sample"),
    ("connected", Reason.CONTROLLER_LOST, "controller lost"),   # a disconnected status
])
def test_no_sample_or_a_lost_link_after_the_start_ends_the_goal_and_holds(lost, reason, words):
    runner, mover, averager = make()
    with Sensor(averager, runner) as sensor:
        run = Running(runner, POSITION)
        wait_for(lambda: len(run.handle.feedback) >= 2)
        setattr(sensor, lost, False)
        outcome = run.result()
    assert outcome.reason == reason and words in outcome.message, outcome.message
    assert mover.kinds()[-1] == "hold"


def test_samples_that_arrive_but_are_old_by_their_stamp_end_sensor_stale():
    runner, mover, averager = make(sensor_timeout=0.1)
    with Sensor(averager, runner) as sensor:
        sensor.sample_lag = 0.5     # arriving every 1 ms, taken 0.5 s ago
        outcome = Running(runner, POSITION).result()
    assert outcome.reason == Reason.SENSOR_STALE, outcome.message
    assert "move" not in mover.kinds()


def test_a_status_stamped_before_the_start_never_ends_the_goal():
    runner, mover, averager = make()
    stale = Status(False, time.time_ns(), "protocol error (previous link)")
    with Sensor(averager, runner):
        run = Running(runner, POSITION)
        runner.on_status(stale)         # queued behind samples, processed after the start
        count = len(run.handle.feedback)
        wait_for(lambda: len(run.handle.feedback) >= count + 5)
        run.handle.cancel = True
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED, outcome.message


def test_no_status_since_the_start_ends_controller_lost_without_moving():
    runner, mover, averager = make(status_timeout=0.2)
    with Sensor(averager, runner) as sensor:
        sensor.statuses = False
        outcome = Running(runner, POSITION).result()
    assert outcome.reason == Reason.CONTROLLER_LOST and "no /kawasaki/status" in outcome.message
    assert "move" not in mover.kinds()


@pytest.mark.parametrize("axis, reason", [(0, Reason.FORCE_LIMIT), (5, Reason.MOMENT_LIMIT)])
def test_wrench_limits_hold_at_the_sample(axis, reason):
    runner, mover, averager = make()
    with Sensor(averager, runner) as sensor:
        run = Running(runner, POSITION)
        wait_for(lambda: len(run.handle.feedback) >= 2)
        sensor.wrench[axis] = 250.0 if axis < 3 else 25.0
        outcome = run.result()
    assert outcome.reason == reason, outcome.message
    kinds = mover.kinds()
    assert ("hold", "wrench limit") in mover.events
    first_hold = kinds.index("hold")
    assert "move" not in kinds[first_hold:]


def test_an_increment_beyond_the_step_limit_ends_joint_limit():
    runner, mover, averager = make(clamp_steps=False, kp_force=[1e-3] * 3,
                                   step_limit_linear=1e-3)
    with pushed(runner, averager, 20.0) as (_, run):
        outcome = run.result()
    assert outcome.reason == Reason.JOINT_LIMIT and "step limit" in outcome.message
    assert mover.kinds() == ["hold"]


def test_a_refused_move_while_connected_ends_move_failed():
    runner, mover, averager = make(behaviour="refuse")
    with pushed(runner, averager, 10.0) as (_, run):
        outcome = run.result()
    assert outcome.reason == Reason.MOVE_FAILED and "JT1 out of limits" in outcome.message
    assert mover.kinds() == ["move", "hold"]


def test_a_refused_move_with_the_link_going_down_ends_controller_lost():
    runner, mover, averager = make(behaviour="pending")
    with pushed(runner, averager, 10.0) as (sensor, run):
        wait_for(lambda: mover.calls)
        sensor.statuses = False             # the bridge's status lags its abort of the move
        runner.on_status(Status(False, time.time_ns(), "controller lost: test"))
        mover.calls[0].done(MoveResult(False, 3, "aborted: controller lost"))
        outcome = run.result()
    assert outcome.reason == Reason.CONTROLLER_LOST, outcome.message


def test_move_server_missing_ends_move_failed():
    runner, mover, averager = make()
    mover.ready = False
    with pushed(runner, averager, 10.0) as (_, run):
        outcome = run.result()
    assert outcome.reason == Reason.MOVE_FAILED and "not available" in outcome.message


def test_a_bug_in_the_goal_path_ends_internal_error_and_holds():
    runner, mover, averager = make(behaviour="raise")
    with pushed(runner, averager, 10.0) as (_, run):
        outcome = run.result()
    assert outcome.reason == Reason.INTERNAL_ERROR and "mover broke" in outcome.message
    assert mover.kinds() == ["hold"]
    assert not runner.running


def test_hold_again_when_a_move_completes_after_the_abort():
    runner, mover, averager = make(behaviour="pending")
    with pushed(runner, averager, 10.0) as (_, run):
        wait_for(lambda: mover.calls)
        run.handle.cancel = True
        wait_for(lambda: "hold" in mover.kinds())
        mover.complete(mover.calls[0])
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED
    assert mover.kinds() == ["move", "hold", "completed", "hold"]
    assert mover.events[-1][1] == "cancelled, after the last move"


@pytest.mark.parametrize("goal, words", [
    (Goal(7), "neither 0"),
    (Goal(MODE_POSITION, duration=-1.0), "duration"),
    (Goal(MODE_POSITION, setpoint_force=(math.nan, 0.0, 0.0)), "finite"),
    (Goal(MODE_POSITION, setpoint_force=(0.0, 0.0, -500.0)), "limits"),
])
def test_invalid_goals_are_refused_before_they_run(goal, words):
    runner, mover, averager = make()
    assert words in runner.check_goal(goal)
    outcome = runner.run(goal, FakeHandle())
    assert outcome.reason == Reason.REJECTED and words in outcome.message
    assert mover.events == []


def test_a_second_goal_is_refused_while_one_runs():
    runner, mover, averager = make()
    with Sensor(averager, runner):
        run = Running(runner, POSITION)
        assert "another" in runner.check_goal(Goal(MODE_ORIENTATION))
        second = runner.run(Goal(MODE_ORIENTATION), FakeHandle())
        assert second.reason == Reason.REJECTED and "another" in second.message
        assert runner.running
        run.handle.cancel = True
        assert run.result().reason == Reason.CANCELLED
    assert runner.check_goal(Goal(MODE_ORIENTATION)) is None


def test_staged_settings_take_effect_at_the_top_of_the_next_cycle():
    runner, mover, averager = make(kp_force=[5e-5] * 3)
    with pushed(runner, averager, 10.0) as (_, run):
        wait_for(lambda: len(mover.calls) >= 3)
        runner.stage(params.validate({**_values(runner.config), "kp_force": [1e-4] * 3}))
        count = len(mover.calls)
        wait_for(lambda: len(mover.calls) >= count + 3)
        run.handle.cancel = True
        run.result()
    steps = [round(float(e[2][0]), 9) for e in mover.events if e[0] == "move"]
    assert set(steps) == {5e-4, 1e-3}
    switch = steps.index(1e-3)
    assert all(s == 5e-4 for s in steps[:switch]) and all(s == 1e-3 for s in steps[switch:])


def test_without_waiting_for_completion_increments_never_stack():
    runner, mover, averager = make(behaviour="pending", wait_for_completion=False)
    with pushed(runner, averager, 10.0) as (_, run):
        wait_for(lambda: len(run.handle.feedback) >= 10)
        assert len(mover.calls) == 1
        mover.complete(mover.calls[0])
        wait_for(lambda: len(mover.calls) >= 2)
        mover.complete(mover.calls[1])
        run.handle.cancel = True
        assert run.result().reason == Reason.CANCELLED


def test_controller_side_loop_starts_streams_and_stops():
    runner, mover, averager = make(loop_location="controller")
    goal = Goal(MODE_POSITION, setpoint_force=(1.0, 0.0, 0.0))
    with pushed(runner, averager, 3.0, goal) as (_, run):
        wait_for(lambda: len(run.handle.feedback) >= 2)
        np.testing.assert_allclose(runner.streamed_setpoint(), [1.0, 0, 0, 0, 0, 0])
        run.handle.cancel = True
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED
    assert mover.kinds() == ["controller_loop", "controller_loop", "hold"]
    assert [e[1] for e in mover.events[:2]] == [MODE_POSITION, None]
    assert runner.streamed_setpoint() is None
    assert run.handle.feedback[-1][1][0] == pytest.approx(4.0)


def test_a_controller_loop_that_does_not_start_ends_move_failed():
    runner, mover, averager = make(loop_location="controller")
    mover.loop_answer = (False, "/kawasaki/controller_loop is not available")
    with Sensor(averager, runner):
        outcome = Running(runner, POSITION).result()
    assert outcome.reason == Reason.MOVE_FAILED and "not available" in outcome.message


def test_stop_at_shutdown_ends_the_goal_and_holds():
    runner, mover, averager = make()
    with Sensor(averager, runner):
        run = Running(runner, POSITION)
        wait_for(lambda: len(run.handle.feedback) >= 2)
        runner.stop("ff_control is shutting down")
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED and "shutting down" in outcome.message
    assert mover.kinds()[-1] == "hold"
