"""Increments in flight (ff_control.streaming) with a fake mover: the streaming loop mode's
every end reason, its queue bound, the joints after the queue, the release hold."""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np
import pytest
from runner_fakes import (
    POSITION,
    WAIT,
    WORK,
    FakeHandle,
    Running,
    Sensor,
    StepGate,
    make,
    pushed,
    wait_for,
)

from ff_control.goal_runner import Goal, Status, _Run
from ff_control.guiding import step_for_speed
from ff_control.loop import MODE_ORIENTATION, MODE_POSITION, WIRE_LENGTH, Reason
from ff_control.mover import MoveCall, MoveResult
from ff_control.streaming import DEADLINE_SLACK, IDLE_WAIT, POLL


def streaming(**overrides):
    return make(loop_mode="streaming", **overrides)


def one_move_at_a_time_then_cancel(mover, run) -> None:
    """While the first move is pending no second one goes out (0.1 s: many samples); once
    it completes the next one does; then the goal is cancelled and ends CANCELLED."""
    wait_for(lambda: mover.calls)
    time.sleep(0.1)
    assert len(mover.calls) == 1
    mover.complete(mover.calls[0])
    wait_for(lambda: len(mover.calls) >= 2)
    run.handle.cancel = True
    mover.complete(mover.calls[1])
    assert run.result().reason == Reason.CANCELLED


def test_streaming_keeps_queue_depth_in_flight_never_more_and_holds_twice_on_cancel():
    runner, mover, averager = streaming(behaviour="pending")
    with pushed(runner, averager, 20.0) as (_, run):
        wait_for(lambda: len(mover.calls) >= 2)
        time.sleep(0.1)                          # many samples, no room: nothing more
        assert len(mover.calls) == 2 and len(mover.pending()) == 2
        mover.complete(mover.calls[0])
        wait_for(lambda: len(mover.calls) >= 3)  # room for one: one more, blended
        time.sleep(0.05)
        assert len(mover.calls) == 3 and len(mover.pending()) == 2
        run.handle.cancel = True
        wait_for(lambda: "hold" in mover.kinds())
        for call in mover.pending():
            mover.complete(call)
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED
    assert mover.kinds()[-1] == "hold" and mover.events[-1][1] == "cancelled, after the last move"
    assert mover.moves_after_first_hold() == 0
    steps = [e[2] for e in mover.events if e[0] == "move"]
    assert all(step[0] == pytest.approx(0.002) for step in steps)     # clamped


def test_streaming_with_a_queue_of_one_never_stacks():
    runner, mover, averager = streaming(behaviour="pending", queue_depth=1)
    with pushed(runner, averager, 20.0) as (_, run):
        one_move_at_a_time_then_cancel(mover, run)


def test_streaming_a_busy_reply_drops_that_increment_and_goes_on():
    runner, mover, averager = streaming(behaviour="pending")
    with pushed(runner, averager, 20.0) as (_, run):
        wait_for(lambda: len(mover.calls) >= 2)
        mover.calls[1].done(MoveResult(False, 4, "busy: the controller's queue is full"))
        wait_for(lambda: len(mover.calls) >= 3)
        assert runner.running
        run.handle.cancel = True
        for call in mover.pending():
            mover.complete(call)
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED, outcome.message
    assert outcome.busy_drops == 1


@pytest.mark.parametrize("answer, reason, words", [
    (MoveResult(False, 2, "JT1 out of limits"), Reason.MOVE_FAILED, "JT1 out of limits"),
    (MoveResult(False, 3, "motion error"), Reason.MOVE_FAILED, "reply 3"),
    ("error", Reason.MOVE_FAILED, "server gone"),
])
def test_streaming_a_failed_increment_ends_the_goal_holds_and_sends_nothing_more(
        answer, reason, words):
    runner, mover, averager = streaming(behaviour="pending")
    with pushed(runner, averager, 20.0) as (_, run):
        wait_for(lambda: len(mover.calls) >= 2)
        if answer == "error":
            mover.calls[0].done(error="server gone")
        else:
            mover.calls[0].done(answer)
        wait_for(lambda: "hold" in mover.kinds())
        mover.complete(mover.calls[1])
        outcome = run.result()
    assert outcome.reason == reason and words in outcome.message, outcome.message
    assert mover.moves_after_first_hold() == 0 and mover.kinds()[-1] == "hold"


@pytest.mark.parametrize("lost, reason", [("connected", Reason.CONTROLLER_LOST),
                                          ("sampling", Reason.SENSOR_STALE)])
def test_streaming_the_link_or_the_samples_going_away_ends_the_goal_and_holds(lost, reason):
    runner, mover, averager = streaming(behaviour="pending")
    mover.hold_ends_pending = True
    with pushed(runner, averager, 20.0) as (sensor, run):
        wait_for(lambda: len(mover.calls) >= 2)
        setattr(sensor, lost, False)      # the bridge's status says lost / no more samples
        outcome = run.result()
    assert outcome.reason == reason, outcome.message
    assert mover.kinds()[-1] == "hold" and mover.moves_after_first_hold() == 0


def test_streaming_a_force_beyond_the_limit_holds_at_the_sample_and_sends_nothing_more():
    runner, mover, averager = streaming()
    with pushed(runner, averager, 20.0) as (sensor, run):
        wait_for(lambda: len(mover.calls) >= 5)
        sensor.wrench[0] = 250.0
        outcome = run.result()
    assert outcome.reason == Reason.FORCE_LIMIT, outcome.message
    assert ("hold", "wrench limit") in mover.events and mover.moves_after_first_hold() == 0


def test_streaming_checks_each_increment_against_the_joints_after_the_queue():
    """JT5 at 143.2 deg (limit 145 less 1 deg): the first 0.46 deg step fits, the second
    only fits the current joints, not the joints after the first one: refused."""
    joints = WORK.copy()
    joints[4] = math.radians(143.2)
    runner, mover, averager = streaming(behaviour="pending", ki_moment=[0.0] * 4)
    runner.joints = lambda: joints.copy()
    with Sensor(averager, runner) as sensor:
        sensor.reduced[4] = 2.0
        run = Running(runner, Goal(MODE_ORIENTATION))
        outcome = run.result()
    assert outcome.reason == Reason.JOINT_LIMIT and "joint_5" in outcome.message, \
        outcome.message
    assert mover.kinds()[:2] == ["move", "hold"] and mover.moves_after_first_hold() == 0


@pytest.mark.parametrize("mode", [MODE_POSITION, MODE_ORIENTATION])
def test_samples_wake_the_goal_thread_only_when_they_can_start_a_cycle(mode):
    """Issue 16, section 4 (CPU): with the queue full a position goal's thread sleeps through
    the samples (the sample thread checks each one: limits, let-go); once there is room the
    next sample wakes it and the next increment goes out. An orientation goal's let-go is
    the goal thread's own watch: every sample wakes it."""
    runner, mover, averager = streaming(behaviour="pending")
    with Sensor(averager, runner) as sensor:
        sensor.wrench[0] = 20.0
        sensor.reduced[4] = 2.0
        run = Running(runner, Goal(mode))
        wait_for(lambda: len(mover.calls) >= 2)             # the queue is full
        wake = run_wake(runner)
        wait_for(lambda: averager.notify is (wake if mode == MODE_ORIENTATION else None))
        observe, looks = runner._observation, []
        runner._observation = lambda *a: looks.append(1) or observe(*a)
        samples = averager.samples
        time.sleep(0.3)                                     # ~300 samples: still so
        samples = averager.samples - samples
        assert averager.notify is (wake if mode == MODE_ORIENTATION else None)
        assert len(mover.calls) == 2
        if mode == MODE_POSITION:   # no poll either: it sleeps to the first deadline
            assert len(looks) < samples / 10, (len(looks), samples)
        mover.complete(mover.calls[0])                      # room: a sample sends the next
        wait_for(lambda: len(mover.calls) >= 3)
        run.handle.cancel = True
        for call in mover.pending():
            mover.complete(call)
        assert run.result().reason == Reason.CANCELLED
    assert averager.notify is None


def test_a_streamed_moves_end_wakes_the_goal_thread_only_through_the_next_sample(
        monkeypatch):
    """Issue 16, section 4 (CPU): a successful end frees a place in the queue, but the
    goal thread sleeps on until a sample comes that can start the cycle (it woke at the
    acceptance, at the end and at the sample: ~6 wake-ups per increment); a failed move
    wakes it at once, with no sample. No time-based end is near (IDLE_WAIT, the sensor and
    status timeouts: 5 s), so every wake-up here is an event's."""
    import ff_control.streaming as streaming_module

    monkeypatch.setattr(streaming_module, "IDLE_WAIT", 5.0)
    runner, mover, averager = streaming(behaviour="pending", average_samples=1,
                                        sensor_timeout=5.0, status_timeout=5.0)
    wakes: list[bool] = []      # per wake-up of the goal thread: True if it timed out
    wait_wake = runner._wait_wake

    def counted(run, timeout=POLL):
        wait_wake(run, timeout)
        wakes.append(runner._woke[1])

    runner._wait_wake = counted
    wrench = np.array([20.0, 0, 0, 0, 0, 0])

    def sample() -> bool:
        averager.add(time.time_ns(), wrench.copy(), np.zeros(6))
        runner.on_sample(wrench.copy())
        return True

    with Sensor(averager, runner) as sensor:
        sensor.sampling = False                 # statuses only: the samples are fed here
        run = Running(runner, POSITION)
        wait_for(lambda: sample() and len(mover.calls) >= 2)        # the queue is full
        time.sleep(0.02)
        del wakes[:]
        mover.calls[0].accepted()
        mover.complete(mover.calls[0])          # room, but no sample yet
        time.sleep(0.1)
        assert not wakes and len(mover.calls) == 2
        sample()                                # this one starts the cycle
        wait_for(lambda: len(mover.calls) >= 3)
        mover.calls[1].done(MoveResult(False, 2, "JT1 out of limits"))
        outcome = run.result()
    assert outcome.reason == Reason.MOVE_FAILED
    assert "JT1 out of limits" in outcome.message
    assert not any(wakes), wakes                # each one an event's: none timed out


class _Clock:
    def __init__(self) -> None:
        self.t, self.ns = 100.0, 1_000_000_000_000

    def monotonic(self) -> float:
        return self.t

    def now_ns(self) -> int:
        return self.ns


def test_with_nothing_due_a_streaming_goal_sleeps_to_its_first_time_based_end():
    """Issue 16, section 4 (CPU): with the queue full and no cycle due the goal thread does
    not poll; it sleeps to the first end that time alone can bring: the samples or the
    status going stale, the duration, an increment's timeout (IDLE_WAIT at most)."""
    runner, _, averager = streaming(sensor_timeout=0.1, status_timeout=0.5, move_timeout=2.0)
    clock = runner.clock = _Clock()
    goal = Goal(MODE_POSITION, duration=10.0)
    loop, loop_mode = runner._make_loop(goal, runner.config)
    run = _Run(goal, FakeHandle(), loop, clock.t, clock.ns, loop_mode)

    def left() -> float:
        return runner._next_deadline(run, clock.t) - DEADLINE_SLACK

    assert left() == pytest.approx(IDLE_WAIT)                      # nothing known yet
    averager.add(clock.ns - 70_000_000, np.zeros(6), np.zeros(6))  # 70 ms old: 30 ms left
    assert left() == pytest.approx(0.03)
    runner.on_status(Status(True, clock.ns - 490_000_000))         # 10 ms left
    assert left() == pytest.approx(0.01)
    clock.t += 9.995                                               # the duration: 5 ms left
    averager.add(clock.ns, np.zeros(6), np.zeros(6))
    runner.on_status(Status(True, clock.ns))
    assert left() == pytest.approx(0.005)
    call = MoveCall()
    call.sent_at = clock.t - 2.998                                 # its timeout: 2 ms left
    run.flight.append((call, np.zeros(6), WORK))
    assert left() == pytest.approx(0.002)


def run_wake(runner):
    """The running goal's wake-up event (what the averager sets on a sample)."""
    return runner._run.wake


def test_streaming_an_increment_that_never_completes_ends_move_failed():
    runner, mover, averager = streaming(behaviour="pending", move_timeout=0.1)
    with pushed(runner, averager, 20.0) as (_, run):
        outcome = run.result()
    assert outcome.reason == Reason.MOVE_FAILED and "not completed" in outcome.message
    assert mover.moves_after_first_hold() == 0


@pytest.mark.parametrize("ready, behaviour, reason", [
    (False, "ok", Reason.MOVE_FAILED), (True, "raise", Reason.INTERNAL_ERROR)])
def test_streaming_a_missing_server_or_a_bug_ends_the_goal_and_holds(ready, behaviour, reason):
    runner, mover, averager = streaming()
    mover.ready, mover.behaviour = ready, behaviour
    with pushed(runner, averager, 20.0) as (_, run):
        outcome = run.result()
    assert outcome.reason == reason, outcome.message
    assert mover.kinds() == ["hold"]


def test_streaming_a_duration_end_with_increments_in_flight_holds_them():
    # Found by test_fault_link_drop: a duration end left up to two streamed increments on
    # the controller, running on after the goal ended (the next absolute move: busy).
    runner, mover, averager = streaming(behaviour="pending", move_timeout=5.0)
    mover.hold_ends_pending = True
    with pushed(runner, averager, 20.0, Goal(MODE_POSITION, duration=0.2)) as (_, run):
        outcome = run.result()
    assert outcome.reason == Reason.DURATION, outcome.message
    assert "hold" in mover.kinds() and mover.moves_after_first_hold() == 0
    assert not mover.pending()


def test_streaming_duration_ends_without_a_hold_and_stop_holds():
    runner, mover, averager = streaming()
    with pushed(runner, averager, 20.0, Goal(MODE_POSITION, duration=0.2)) as (_, run):
        outcome = run.result()
        assert outcome.reason == Reason.DURATION and "hold" not in mover.kinds()
        run = Running(runner, POSITION)
        wait_for(lambda: len(run.handle.feedback) >= 2)
        runner.stop("ff_control is shutting down")
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED and mover.kinds()[-1] == "hold"


@pytest.mark.parametrize("mode", ["waiting", "streaming"])
def test_letting_go_holds_once_drops_the_queue_and_the_goal_goes_on(mode):
    """Issue 16: increments in flight carried the flange on after the hand let go."""
    runner, mover, averager = make(behaviour="pending", loop_mode=mode)
    mover.hold_ends_pending = True
    with pushed(runner, averager, 20.0) as (sensor, run):
        wait_for(lambda: len(mover.calls) >= (2 if mode == "streaming" else 1))
        sent = len(mover.calls)
        sensor.wrench[0] = 0.1                      # let go
        wait_for(lambda: "hold" in mover.kinds())
        time.sleep(0.1)
        assert mover.kinds().count("hold") == 1 and len(mover.calls) == sent
        assert runner.running                       # the goal is not ended by it
        sensor.wrench[0] = 20.0                     # push again: it moves again
        wait_for(lambda: len(mover.calls) > sent)
        run.handle.cancel = True
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED, outcome.message
    assert mover.events[mover.kinds().index("hold")][1].startswith("released")


@pytest.mark.parametrize("mode", ["waiting", "streaming"])
def test_the_let_go_sample_holds_on_the_sample_thread_while_the_goal_thread_is_busy(mode):
    """Issue 16: the hold goes out with the sample that shows the release, not when the goal
    thread next runs (on a loaded machine it waits for a core: 3-48 ms were measured)."""
    runner, mover, averager = make(behaviour="pending", loop_mode=mode)
    mover.hold_ends_pending = True
    busy, entered, free = [False], threading.Event(), threading.Event()

    def joints():
        if busy[0]:                                 # the goal thread, stalled here
            entered.set()
            free.wait(WAIT)
        return WORK.copy()

    runner.joints = joints
    with pushed(runner, averager, 20.0) as (sensor, run):
        wait_for(lambda: len(mover.calls) >= (2 if mode == "streaming" else 1))
        sent = len(mover.calls)
        busy[0] = True
        assert entered.wait(WAIT)
        sensor.wrench[0] = 0.1                      # let go
        try:
            wait_for(lambda: "hold" in mover.kinds(), timeout=3.0)
        finally:
            busy[0] = False
            free.set()
        time.sleep(0.1)                             # the goal thread's own watch runs too
        assert mover.kinds().count("hold") == 1 and len(mover.calls) == sent
        assert mover.events[mover.kinds().index("hold")][1].startswith("released")
        run.handle.cancel = True
        assert run.result().reason == Reason.CANCELLED


@pytest.mark.parametrize("mode", ["waiting", "streaming"])
def test_a_sample_half_way_released_holds_without_waiting_for_the_deadband(mode):
    """Issue 16, release travel: the sensor block that straddles the release (20 N after a
    40 N push) holds at once; the block after it (inside the deadband) came 2 ms later."""
    runner, mover, averager = make(behaviour="pending", loop_mode=mode)
    mover.hold_ends_pending = True
    with pushed(runner, averager, 40.0) as (sensor, run):
        wait_for(lambda: len(mover.calls) >= (2 if mode == "streaming" else 1))
        sensor.wrench[0] = 26.0                     # 14 N less: the arm's inertia could be it
        time.sleep(0.1)
        assert "hold" not in mover.kinds()
        sensor.wrench[0] = 20.0                     # half the push: letting go
        wait_for(lambda: "hold" in mover.kinds())
        assert mover.events[mover.kinds().index("hold")][1].startswith("released")
        run.handle.cancel = True
        assert run.result().reason == Reason.CANCELLED


def test_a_steady_push_never_triggers_a_release_hold():
    runner, mover, averager = streaming()
    with pushed(runner, averager, 20.0) as (_, run):
        wait_for(lambda: len(mover.calls) >= 30)
        run.handle.cancel = True
        run.result()
    kinds = mover.kinds()
    assert kinds.count("hold") == 1 and kinds[-1] == "hold"


def test_at_rest_no_increment_is_ever_sent():
    """Zero error (and sub-resolution creep): no move at all, never an all-zero one."""
    runner, mover, averager = streaming(ki_force=[1e-6] * 3, deadband_force=0.0)
    with Sensor(averager, runner) as sensor:
        sensor.wrench[0] = 0.004          # 4e-6 m per cycle from ki: below the wire's 0.01 mm
        run = Running(runner, Goal(MODE_POSITION, duration=0.3))
        outcome = run.result()
    assert outcome.reason == Reason.DURATION
    moves = [e[2] for e in mover.events if e[0] == "move"]
    assert all(np.any(np.round(m / 1e-5) != 0) for m in moves)


def test_an_increment_that_reaches_the_bridge_after_the_release_hold_is_held_again():
    """The hold (a service) can overtake a Move goal sent just before it (an action)."""
    runner, mover, averager = streaming(behaviour="pending")
    with pushed(runner, averager, 20.0) as (sensor, run):
        wait_for(lambda: len(mover.calls) >= 2)
        mover.calls[0].accepted()                   # at the bridge; calls[1] still on its way
        sensor.wrench[0] = 0.1                      # let go
        wait_for(lambda: "hold" in mover.kinds())
        time.sleep(0.05)
        assert mover.kinds().count("hold") == 1
        mover.calls[1].accepted()                   # it arrives after the hold: hold again
        wait_for(lambda: mover.kinds().count("hold") == 2)
        assert "after the hold" in mover.events[-1][1]
        for call in mover.pending():
            call.done(MoveResult(False, 0, "held (Com 9) before completion"))
        run.handle.cancel = True
        assert run.result().reason == Reason.CANCELLED


def test_waiting_a_busy_reply_is_dropped_not_a_failure():
    runner, mover, averager = make(behaviour="pending")
    with pushed(runner, averager, 20.0) as (_, run):
        wait_for(lambda: mover.calls)
        mover.calls[0].done(MoveResult(False, 4, "busy: dropped, not executed"))
        wait_for(lambda: len(mover.calls) >= 2)
        run.handle.cancel = True
        mover.complete(mover.calls[1])
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED and outcome.busy_drops == 1, outcome.message


def test_streaming_never_acts_on_old_samples():
    """Samples 80 ms old by their stamp (inside sensor_timeout): the queue does not move on
    them; fresh ones again: it does."""
    runner, mover, averager = streaming(sensor_timeout=0.5)
    with Sensor(averager, runner) as sensor:
        sensor.wrench[0] = 20.0
        sensor.sample_lag = 0.08
        run = Running(runner, POSITION)
        time.sleep(0.3)
        assert mover.calls == [] and runner.running
        sensor.sample_lag = 0.0
        wait_for(lambda: len(mover.calls) >= 2)
        run.handle.cancel = True
        assert run.result().reason == Reason.CANCELLED


def test_auto_streams_a_hand_guiding_goal_in_admittance_steps():
    runner, mover, averager = make(behaviour="pending", loop_mode="auto",
                                   max_step_linear=0.015, step_limit_linear=0.03)
    with pushed(runner, averager, 20.0) as (_, run):
        wait_for(lambda: len(mover.calls) >= 2)     # the second goes out before the first ends
        assert len(mover.pending()) == 2
        run.handle.cancel = True
        for call in mover.pending():
            mover.complete(call)
        assert run.result().reason == Reason.CANCELLED
    config = runner.config
    expected = step_for_speed(config.admittance * (20.0 - config.deadband_force),
                              config.stream_accel, config.blend_accuracy)
    steps = [e[2] for e in mover.events if e[0] == "move"]
    assert expected > 0.004          # far beyond the PI's 3 mm per cycle at 20 N
    for step in steps:
        np.testing.assert_allclose(step, [expected, 0, 0, 0, 0, 0], atol=WIRE_LENGTH / 2)


def test_waiting_waits_for_each_move_where_a_set_point_is_regulated():
    # (auto runs the contact law there: tests/ff_control/test_contact_runner.py)
    runner, mover, averager = make(behaviour="pending", loop_mode="waiting")
    contact = Goal(MODE_POSITION, setpoint_force=(0.0, 0.0, -10.0))
    with Sensor(averager, runner):
        run = Running(runner, contact)
        one_move_at_a_time_then_cancel(mover, run)
    first = [e[2] for e in mover.events if e[0] == "move"][0]
    # the PI's low gain: kp x error per cycle, 1.5 mm down for the 10 N asked
    np.testing.assert_allclose(first[:3], [0.0, 0.0, -1.5e-4 * 10.0], atol=WIRE_LENGTH / 2)


def test_an_increment_computed_across_a_release_hold_is_never_sent(monkeypatch):
    """The goal thread computes an increment (its IK) on a window from before the let-go
    while the sample thread holds the release: that increment is dropped, never sent to
    run in full after the hold (REVIEW: the contact law's race, here in the stream)."""
    runner, mover, averager = streaming(behaviour="pending")
    gate = StepGate(monkeypatch, when=lambda: len(mover.calls) == 1)  # the 2nd increment
    gate.armed = True
    with pushed(runner, averager, 20.0) as (sensor, run):
        assert gate.entered.wait(3.0)          # the goal thread is inside the next step
        sent = len(mover.calls)
        sensor.wrench[0] = 0.1                    # let go: the sample thread holds
        wait_for(lambda: "hold" in mover.kinds())
        gate.free()
        time.sleep(0.1)
        assert len(mover.calls) == sent, mover.kinds()   # nothing sent after the hold
        assert mover.kinds().count("hold") == 1
        for call in mover.pending():
            call.done(MoveResult(False, 0, "held (Com 9) before completion"))
        run.handle.cancel = True
        assert run.result().reason == Reason.CANCELLED


def test_a_traced_increment_carries_its_stages_in_order(tmp_path):
    """The bench's decision stages: sample in, the goal thread's wake, computed, send
    called and returned, and when the cycle could first start (its period passed, room in
    the queue)."""
    from ff_control.trace import IncrementTrace

    runner, mover, averager = streaming(cycle_period=0.05)
    runner.trace = IncrementTrace(str(tmp_path / "inc.trace"))
    with pushed(runner, averager, 20.0) as (_, run):
        wait_for(lambda: len(mover.calls) >= 4)
        run.handle.cancel = True
        assert run.result().reason == Reason.CANCELLED
    runner.trace.close()
    rows = [[int(v) for v in line.split()]
            for line in (tmp_path / "inc.trace").read_text().splitlines()]
    assert len(rows) == len(mover.calls) and all(len(r) == 9 for r in rows)
    for sent, stamp, kind, seen, woke, computed, returned, timed_out, allowed in rows:
        assert stamp > 0 and kind == 8 and timed_out in (0, 1)
        assert 0 < woke <= computed <= sent <= returned
        assert seen == 0 or seen <= sent
        assert 0 < allowed <= woke         # the cycle could start (due, room) before it did
    assert any(r[3] for r in rows)
    # Each later cycle came due a cycle period after the wake-up of the one before.
    for before, after in zip(rows, rows[1:], strict=False):
        assert after[8] - before[4] >= 50_000_000


def test_an_increment_that_reaches_the_bridge_after_the_end_hold_is_held_at_once():
    """Review (session 6): at a goal's end a Move still on its way overtook by the hold
    used to run in full (up to max_step_linear), held only after its result; now the
    runner holds again as soon as the bridge accepts it, before it can complete."""
    runner, mover, averager = streaming(behaviour="pending", move_timeout=5.0)
    with pushed(runner, averager, 20.0) as (_, run):
        wait_for(lambda: mover.calls)
        late = mover.calls[-1]                      # still on its way to the bridge
        run.handle.cancel = True
        wait_for(lambda: "hold" in mover.kinds())
        time.sleep(0.05)
        assert mover.kinds().count("hold") == 1 and not late.event.is_set()
        late.accepted()                             # reaches the bridge after the hold
        wait_for(lambda: mover.kinds().count("hold") == 2)
        assert "after the hold" in mover.events[-1][1]
        assert run.outcome is None                  # the goal waits for its result
        for call in mover.pending():
            mover.complete(call)
        outcome = run.result()
    assert outcome.reason == Reason.CANCELLED
    assert mover.kinds()[-1] == "hold" and "after the last move" in mover.events[-1][1]


def test_a_streamed_cycle_that_comes_due_starts_on_the_next_sample(tmp_path):
    """A cycle that comes due by time acts on the first sample that came in after that,
    here 15 ms later (a gap in the sensor stream, within NEXT_SAMPLE_WAIT), not on the
    newest one, which aged while it waited: the old timer start sent it on sample A, and so
    did a 4 ms bound on the wait, 4 ms after the cycle came due."""
    from ff_control.trace import IncrementTrace

    runner, mover, averager = streaming(cycle_period=0.04, average_samples=1,
                                        sensor_timeout=1.0)
    runner.trace = IncrementTrace(str(tmp_path / "inc.trace"))
    wrench = np.array([20.0, 0, 0, 0, 0, 0])

    def sample() -> int:
        stamp = time.time_ns()
        averager.add(stamp, wrench.copy(), np.zeros(6))
        runner.on_sample(wrench.copy())
        return stamp

    with Sensor(averager, runner) as sensor:
        sensor.sampling = False                 # statuses only: the samples are fed here
        run = Running(runner, POSITION)
        wait_for(lambda: sample() and len(mover.calls) >= 1)    # once the goal took one
        first_sent = time.monotonic()
        stamp_a = sample()                      # before the next cycle is due
        time.sleep(max(0.0, first_sent + 0.055 - time.monotonic()))
        stamp_b = sample()                      # 15 ms after it came due
        wait_for(lambda: len(mover.calls) >= 2)
        run.handle.cancel = True
        for _ in range(3):
            sample()
        assert run.result().reason == Reason.CANCELLED
    runner.trace.close()
    stamps = [int(line.split()[1]) for line in
              (tmp_path / "inc.trace").read_text().splitlines()]
    assert stamps[1] == stamp_b and stamps[1] != stamp_a


def test_a_gap_in_the_sensor_stream_never_spins_the_goal_thread(monkeypatch):
    """Review (session 6): a cycle that may start but has no new sample (the stream stopped
    for 150 ms, within sensor_timeout) sleeps until a sample comes; the next-sample wait
    once woke it with a zero timeout over and over (7869 passes, 153 ms of CPU in 150 ms)."""
    from ff_control.streaming import StreamingMoves

    runner, mover, averager = streaming(sensor_timeout=1.0, average_samples=1)
    passes = [0]
    reap = StreamingMoves._reap

    def counting(self, run):
        passes[0] += 1
        return reap(self, run)

    monkeypatch.setattr(StreamingMoves, "_reap", counting)
    with Sensor(averager, runner) as sensor:
        sensor.wrench[0] = 20.0
        run = Running(runner, POSITION)
        wait_for(lambda: len(mover.calls) >= 2)
        sensor.sampling = False                 # the stream stops: a gap
        time.sleep(0.05)
        before = passes[0]
        time.sleep(0.15)
        in_gap = passes[0] - before
        sensor.sampling = True
        run.handle.cancel = True
        assert run.result().reason == Reason.CANCELLED
    assert in_gap <= 0.15 / POLL * 2            # woken at most by its POLL, not spinning


def test_a_sent_increment_has_its_debug_line_only_with_debug_on(caplog):
    """The "move #N" line (its target rounded, as text) is built only when the runner's
    logger passes debug lines: a logging.Logger's level, or a node's rclpy logger's."""
    from rclpy.impl.rcutils_logger import RcutilsLogger

    from ff_control.streaming import _debug_on

    for level, expected in ((logging.DEBUG, True), (logging.INFO, False)):
        caplog.clear()
        caplog.set_level(level, logger="ff_control")
        runner, mover, averager = streaming(behaviour="pending")
        with pushed(runner, averager, 20.0) as (_, run):
            wait_for(lambda m=mover: len(m.calls) >= 1)
            run.handle.cancel = True
            for call in mover.pending():
                mover.complete(call)
            run.result()
        assert any("move #1: kind" in r.getMessage() for r in caplog.records) is expected
    rcl = RcutilsLogger("ff_control_test_debug")
    rcl.set_level(logging.DEBUG)
    assert _debug_on(rcl)
    rcl.set_level(logging.INFO)
    assert not _debug_on(rcl)


def test_a_wrench_limit_on_the_sample_thread_ends_the_goal_only_between_two_sends():
    """Review C1 (session 8): the sample thread ends the goal on a wrench limit under the
    locks the streamed send and the contact step hold while they check ``run.ended``, so a
    step is either sent before the end (and held with it) or sees the end: never sent
    after it. Here the goal thread's send is stood in for by holding the locks."""
    from ff_control.streaming import _RELEASE_LOCK
    from ff_control.waiting import _CONTACT_LOCK

    runner, mover, _ = streaming(force_limit=50.0)
    goal = POSITION
    loop, loop_mode = runner._make_loop(goal, runner.config)
    run = _Run(goal, FakeHandle(), loop, time.monotonic(), time.time_ns(), loop_mode)
    runner._run = run
    for lock in (_RELEASE_LOCK, _CONTACT_LOCK):
        run.ended = None
        sample = threading.Thread(target=runner.on_sample,
                                  args=(np.array([80.0, 0, 0, 0, 0, 0]),))
        with lock:                              # a send between its check and its call
            sample.start()
            time.sleep(0.05)
            assert run.ended is None            # the end waits for the send
        sample.join(WAIT)
        assert run.ended is not None and run.ended.reason == Reason.FORCE_LIMIT
    assert mover.kinds() == ["hold", "hold"]


def test_after_a_send_the_goal_thread_goes_straight_to_its_wait():
    """Issue 16, section 4 (CPU per increment): a send is followed by the wait, not by a
    second pass over the top of the loop (an observation, the end checks, the reap, the
    release watch: ~120 µs per increment in the cell, cold): every pass but the first
    begins with a wake-up. What that pass would have seen still ends the goal: a move that
    fails at once (its event wakes the wait) and a cancel."""
    runner, mover, averager = streaming(behaviour="pending", average_samples=1)
    steps: list[str] = []       # "p": a pass over the loop's top, "w": a wait
    reap, wait_wake = runner._reap, runner._wait_wake

    def counted_reap(run):
        steps.append("p")
        return reap(run)

    def counted_wait(run, timeout=POLL):
        steps.append("w")
        wait_wake(run, timeout)

    runner._reap, runner._wait_wake = counted_reap, counted_wait
    with pushed(runner, averager, 20.0) as (_, run):
        wait_for(lambda: len(mover.calls) >= 2)         # two sends: the queue is full
        time.sleep(0.05)
        sent = len(mover.calls)
        passes = "".join(steps)
        # A stale observation (a sensor thread stalled >= MAX_SAMPLE_AGE under load) is the
        # one pass that goes back to the top without a wait: allow those, no other.
        back_to_back = sum(passes[i:i + 2] == "pp" for i in range(len(passes) - 1))
        assert back_to_back <= runner._run.old_samples, passes
        mover.calls[0].done(MoveResult(False, 2, "JT1 out of limits"))
        outcome = run.result()
    assert outcome.reason == Reason.MOVE_FAILED and "JT1 out of limits" in outcome.message
    assert len(mover.calls) == sent and "hold" in mover.kinds()


def test_a_move_that_fails_within_its_send_ends_the_goal_with_its_failure():
    """The safety side of going straight to the wait after a send: a move refused before its
    send returns still ends the goal with that failure, and no second move goes out."""
    runner, mover, averager = streaming(behaviour="refuse", average_samples=1,
                                        sensor_timeout=5.0, status_timeout=5.0)
    with pushed(runner, averager, 20.0) as (_, run):
        outcome = run.result()
    assert outcome.reason == Reason.MOVE_FAILED
    assert len(mover.calls) == 1
