"""The force-feedback goal runner: one goal's cycles over the pure loop, without ROS.

:class:`GoalRunner` runs one /force_feedback goal at a time on the caller's thread: it waits
for the averaged samples (:class:`~ff_control.averager.SampleAverager`), asks the pure
:class:`~ff_control.loop.ForceFeedbackLoop` for the next increment, sends it through a
:class:`Mover` (the bridge's /kawasaki/move and /kawasaki/hold in the node, a fake in the
tests), and ends the goal for every reason of ForceFeedback.Result, holding the robot when
the reason asks for it. Settings are staged with :meth:`GoalRunner.stage` from any thread
and applied at the top of the next cycle; controller status and wrench samples are pushed
in with :meth:`GoalRunner.on_status` and :meth:`GoalRunner.on_sample`. Status messages are
judged by their stamp: one stamped before the goal started never ends it. ``loop_mode``
(resolved per goal, :func:`~ff_control.guiding.resolve_loop_mode`): ``waiting``
(:mod:`ff_control.waiting`) or ``streaming`` (:mod:`ff_control.streaming`, also the release
hold of both modes); under ``auto`` and ``streaming`` a position-mode goal with a force set
point runs the contact law (:func:`contact_mode`, :mod:`ff_control.contact`, the runner's
part in :mod:`ff_control.waiting`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ff_control.averager import SampleAverager
from ff_control.errors import ControlError, LoopEnded
from ff_control.guiding import CONTACT, STREAMING, resolve_loop_mode
from ff_control.kinematics import Kinematics
from ff_control.loop import (
    HOLD_REASONS,
    MODE_POSITION,
    ForceFeedbackLoop,
    LoopSettings,
    Observation,
    Reason,
)
from ff_control.mover import Clock, MoveCall, Mover, SystemClock
from ff_control.streaming import _RELEASE_LOCK, POLL, StreamingMoves
from ff_control.waiting import _CONTACT_LOCK, WaitingMoves

_log = logging.getLogger(__name__)

def contact_mode(loop_mode: str, position_mode: bool, setpoint_force) -> bool:
    """True when a goal runs the contact law: ``auto`` or ``streaming``, position mode, a
    force set point (:func:`~ff_control.guiding.resolve_loop_mode`).

    ``waiting`` keeps the waiting PI for every goal (the bench compares them); the streamed
    admittance law is for a zero set point (hand guiding): against a table it pressed
    ~50 N past a 10 N set point.
    """
    setpoint = tuple(np.asarray(setpoint_force, dtype=float)) + (0.0, 0.0, 0.0)
    return resolve_loop_mode(loop_mode, position_mode, setpoint)[0] == CONTACT


class GoalHandle(Protocol):
    """What the runner needs of the goal's handle."""

    @property
    def is_cancel_requested(self) -> bool:
        """True once the client asked to cancel."""

    def publish_feedback(self, cycle: int, error: np.ndarray, increment: np.ndarray) -> None:
        """Publish one cycle's feedback."""


@dataclass(frozen=True)
class Goal:
    """A /force_feedback goal: mode, set point (base_link, N and N·m), duration [s]."""

    mode: int
    setpoint_force: tuple = (0.0, 0.0, 0.0)
    setpoint_torque: tuple = (0.0, 0.0, 0.0)
    duration: float = 0.0

    @property
    def setpoint(self) -> np.ndarray:
        return np.array(tuple(self.setpoint_force) + tuple(self.setpoint_torque), dtype=float)


@dataclass
class Outcome:
    """How a goal ended: the ForceFeedback.Result fields."""

    reason: Reason
    message: str
    cycles: int = 0
    final_error: np.ndarray = field(default_factory=lambda: np.zeros(6))
    release_holds: int = 0      # holds sent because the operator let go
    busy_drops: int = 0         # increments the controller dropped as busy (reply 4)


@dataclass(frozen=True)
class Status:
    """One /kawasaki/status message: link state and its header stamp [ns]."""

    connected: bool
    stamp_ns: int
    message: str = ""


class _Run:
    """One accepted goal: its loop and how it ended (set from any thread)."""

    def __init__(self, goal: Goal, handle: GoalHandle, loop: ForceFeedbackLoop,
                 started: float, started_ns: int, loop_mode: str) -> None:
        self.goal = goal
        self.loop_mode = loop_mode      # the mode it runs in: waiting or streaming
        self.handle = handle
        self.loop = loop
        self.started = started          # [s] monotonic
        self.started_ns = started_ns    # [ns] stamp clock
        self.setpoint = goal.setpoint
        self.ended: LoopEnded | None = None
        self.wake = threading.Event()
        self.stream_error = False
        # (call, target, joints): appended by a send, otherwise replaced, never edited in
        # place (the release watch keeps its view per list and length: _release_view).
        self.flight: list[tuple[MoveCall, np.ndarray, np.ndarray]] = []
        self.release_view: tuple | None = None
        self.release_holds = 0      # holds sent because the operator let go
        self.overtaken: list[MoveCall] = []  # released, not yet accepted by the bridge
        self.busy_drops = 0         # increments the controller dropped as busy (reply 4)
        self.old_samples = 0        # streaming cycles skipped: the newest sample too old
        self.last_done_at = 0.0     # [s] monotonic: the newest end of a reaped increment
        self.contact_holds = 0      # holds of the contact law (touched, past the set point)
        self.contact_approach = False   # contact: the steps in flight were sent in free space
        self.contact_moving = False     # contact: steps are in flight (the sample watch)
        self.contact_touched = False    # contact: the sample thread held (touch, set point)
        # Streaming position goals: the sample thread wakes the goal thread, on the first
        # sample at or after ``wake_from`` [s, monotonic] that finds room in the queue (the
        # cycle due); a move's end alone does not (GoalRunner._sample_wakes).
        self.sample_paced = False
        self.wake_from = math.inf

    def end(self, ended: LoopEnded) -> None:
        if self.ended is None:
            self.ended = ended
        self.wake.set()


class GoalRunner(StreamingMoves, WaitingMoves):
    """Runs /force_feedback goals one at a time (see the module docstring).

    Args:
        kinematics: the goal thread's own FS06N model (its own pinocchio data).
        config: the node's validated parameters (a ``params.Config``).
        averager: fed with the compensated samples by the sensing side.
        mover: sends the increments and holds the robot.
        clock: time source (a fake one in tests).
        joints: returns the latest joints [rad], or None before any.
        trace: optional increment trace (``trace.IncrementTrace``).
    """

    def __init__(self, kinematics: Kinematics, config, averager: SampleAverager, mover: Mover,
                 clock: Clock | None = None, joints=lambda: None, trace=None,
                 logger: logging.Logger | None = None) -> None:
        self.kinematics = kinematics
        self.averager = averager
        self.mover = mover
        self.clock = clock or SystemClock()
        self.joints = joints
        self.trace = trace
        self.log = logger or _log
        self.moves_sent = 0
        self._config = config
        self._staged = None
        self._stage_lock = threading.Lock()
        self._status: Status | None = None
        self._status_lock = threading.Lock()
        self._run: _Run | None = None
        self._run_lock = threading.Lock()
        self._last_call: MoveCall | None = None
        self._obs_newest_ns: int | None = None
        # The newest sample's (stamp [ns], monotonic [s] handed in: a streamed cycle starts
        # on a sample that came in once it could start) and, for the trace, the goal
        # thread's last wake-up (monotonic ns, timed out).
        self._sample_in: tuple[int | None, float] = (None, -math.inf)
        self._woke: tuple[int, bool] = (0, False)

    # -- inputs, from any thread ------------------------------------------------------------

    @property
    def config(self):
        """The settings in use (the staged ones once the next cycle has begun)."""
        with self._stage_lock:
            return self._staged if self._staged is not None else self._config

    def stage(self, config) -> None:
        """Hand new settings over; the running loop takes them at the top of its next cycle."""
        with self._stage_lock:
            self._staged = config

    def on_status(self, status: Status) -> None:
        """Take one /kawasaki/status; a "disconnected" stamped after the start ends the goal."""
        with self._status_lock:
            if self._status is None or status.stamp_ns >= self._status.stamp_ns:
                self._status = status
        run = self._run
        if run is not None and not status.connected and status.stamp_ns >= run.started_ns:
            run.end(LoopEnded(Reason.CONTROLLER_LOST, f"controller lost: {status.message}"))

    def on_sample(self, wrench_in_base: np.ndarray) -> None:
        """Check one sample against the wrench limits and for a let-go at once (not at the
        next cycle); wake a streaming goal's thread when this sample can start a cycle."""
        now = self.clock.monotonic()
        self._sample_in = (self.averager.last_stamp_ns, now)
        run = self._run
        if run is None or run.ended is not None:
            return
        if run.sample_paced and now >= run.wake_from and self._sample_wakes(run):
            # Before the checks: the goal thread's wake-up overlaps them (it needs the GIL
            # they hold anyway). A hold they send drops what it computes (release_holds).
            run.wake.set()
        values = wrench_in_base.tolist()    # plain floats: both checks run on every sample
        try:
            run.loop.check_sample(values)
        except LoopEnded as ended:
            # Under the send locks (streamed increments, contact steps): a step either went
            # out before this end (in flight: this hold and _finish's stop it) or sees the
            # end and is not sent.
            with _RELEASE_LOCK, _CONTACT_LOCK:
                run.end(ended)
            self.mover.hold("wrench limit")
            return
        self._release_on_sample(run, values)
        self._touch_on_sample(run, wrench_in_base)

    def _sample_wakes(self, run: _Run) -> bool:
        """True when a sample can start a streamed cycle now (its time has come): the window
        is full and the queue has room (fewer than ``queue_depth`` increments still running,
        none of them dropped by a release hold). Read on the sample thread from the goal
        thread's increments in flight, each one's end being its own event."""
        if not self.averager.full:
            return False
        running = 0
        for f in run.flight:
            call = f[0]
            if not call.event.is_set():
                if call.released:
                    return False        # after a release hold: nothing until all ended
                running += 1
        return running < self._config.queue_depth

    @property
    def has_status(self) -> bool:
        return self._status is not None

    @property
    def running(self) -> bool:
        return self._run is not None

    @property
    def mode(self) -> int | None:
        run = self._run
        return None if run is None else run.goal.mode

    def streamed_setpoint(self) -> np.ndarray | None:
        """The set point to add to the streamed wrench while the controller runs the loop."""
        run = self._run
        return run.setpoint if run is not None and run.stream_error else None

    def check_goal(self, goal: Goal) -> str | None:
        """Return why ``goal`` is refused now (busy, invalid), or None to accept it."""
        if self._run is not None:
            return "another force-feedback goal is running (one at a time; cancel it first)"
        try:
            self._make_loop(goal, self.config)
        except LoopEnded as ended:
            return ended.message
        return None

    def _make_loop(self, goal: Goal, config) -> tuple[ForceFeedbackLoop, str]:
        """The goal's loop and the loop mode it runs in (``auto`` resolved for this goal)."""
        try:
            loop_mode, law = resolve_loop_mode(config.loop_mode, goal.mode == MODE_POSITION,
                                               goal.setpoint)
        except ControlError as err:
            raise LoopEnded(Reason.REJECTED, str(err)) from err
        return ForceFeedbackLoop(self.kinematics, LoopSettings.from_config(config), goal.mode,
                                 goal.setpoint_force, goal.setpoint_torque, goal.duration,
                                 law), loop_mode

    def wake(self) -> None:
        """Wake the running goal's thread now (e.g. a cancel request: it need not poll)."""
        run = self._run
        if run is not None:
            run.wake.set()

    def stop(self, why: str) -> None:
        """End the running goal (e.g. at shutdown): it holds the robot and returns."""
        run = self._run
        if run is not None:
            run.end(LoopEnded(Reason.CANCELLED, f"stopped: {why}"))

    # -- the goal ---------------------------------------------------------------------------

    def run(self, goal: Goal, handle: GoalHandle) -> Outcome:
        """Run ``goal`` to its end on this thread and return how it ended."""
        config = self._take_staged()
        try:
            loop, loop_mode = self._make_loop(goal, config)
        except LoopEnded as ended:
            return Outcome(Reason(ended.reason), ended.message)
        run = _Run(goal, handle, loop, self.clock.monotonic(), self.clock.now_ns(), loop_mode)
        with self._run_lock:
            if self._run is not None:
                return Outcome(Reason.REJECTED, "rejected: another force-feedback goal is "
                                                "running (one at a time; cancel it first)")
            self._run = run
        self._last_call = None      # a move of an earlier goal says nothing about this one
        try:
            try:
                ended = self._run_goal(run)
            except Exception as err:  # noqa: BLE001 - any bug must still hold the robot
                self.log.error(f"force feedback failed: {err!r}")
                ended = LoopEnded(Reason.INTERNAL_ERROR, f"internal error: {err!r}")
            return self._finish(run, ended)
        finally:
            with self._run_lock:
                self._run = None

    def _take_staged(self):
        with self._stage_lock:
            if self._staged is not None:
                self._config, self._staged = self._staged, None
            return self._config

    def _apply_staged(self, loop: ForceFeedbackLoop) -> None:
        """Top of a cycle: settings staged since the last one take effect now."""
        with self._stage_lock:
            staged, self._staged = self._staged, None
        if staged is not None:
            self._config = staged
            loop.update_settings(LoopSettings.from_config(staged))

    def _run_goal(self, run: _Run) -> LoopEnded:
        config = self._config
        goal = run.goal
        mode_name = "position" if goal.mode == MODE_POSITION else "orientation"
        self.log.info(f"force feedback started: {mode_name} mode, set point "
                      f"{run.setpoint.round(3).tolist()}, duration {goal.duration} s, "
                      f"loop on the {config.loop_location}, {run.loop_mode} "
                      f"({run.loop.law} law)")
        if run.loop_mode == CONTACT and config.loop_mode == STREAMING:
            self.log.info("loop_mode streaming: this force set point runs the contact law "
                          "(the streamed admittance law is for hand guiding, a zero set "
                          "point; against a surface it overshoots)")
        ended = self._wait_status(run)
        if ended is not None:
            return ended
        if config.loop_location == "controller":
            return self._run_on_controller(run)
        try:
            if run.loop_mode == STREAMING:
                return self._run_streaming(run)
            if run.loop_mode == CONTACT:
                self.averager.notify = run.wake      # every sample is watched for the touch
                return self._run_contact(run)
            return self._run_waiting(run)
        finally:
            self.averager.notify = None
            run.sample_paced = False

    # -- status, observation, waits -----------------------------------------------------------

    def _wait_status(self, run: _Run) -> LoopEnded | None:
        """Wait for a status stamped at or after the start: the link as it is now."""
        deadline = run.started + self._config.status_timeout
        while True:
            if run.ended is not None:
                return run.ended
            if run.handle.is_cancel_requested:
                return LoopEnded(Reason.CANCELLED, "cancelled after 0 cycles")
            status = self._status
            if status is not None and status.stamp_ns >= run.started_ns:
                if not status.connected:
                    return LoopEnded(Reason.CONTROLLER_LOST,
                                     f"controller lost: {status.message}")
                return None
            if self.clock.monotonic() >= deadline:
                return LoopEnded(Reason.CONTROLLER_LOST, "controller lost: no /kawasaki/status "
                                 f"within {self._config.status_timeout:.2f} s of the start")
            self._wait_wake(run)

    def _observation(self, run: _Run, planned: np.ndarray | None = None) -> Observation:
        """The loop's input now; ``planned``: the joints after the increments in flight."""
        now_ns = self.clock.now_ns()
        average = self.averager.snapshot()
        if average.count:
            self._obs_newest_ns = average.newest_stamp_ns
        base = average.wrench_in_base
        joints = self.joints()
        # The sample's age from its stamp (the sensor node's clock, the system clock), not
        # from its arrival: a sample queued on a loaded machine is as old as its data.
        last = average.last_stamp_ns
        sample_age = math.inf if last is None else (now_ns - last) * 1e-9
        if joints is None:
            joints = np.zeros(6)
            sample_age = math.inf      # nothing can be compensated without joints
        status = self._status
        connected = (status is not None and status.connected
                     and (now_ns - status.stamp_ns) * 1e-9 <= self._config.status_timeout)
        if planned is not None:
            joints = planned   # increments are checked against the pose after the queue
        newest = average.newest_in_base
        return Observation(base[:3], base[3:], average.reduced_moments, np.array(joints),
                           sample_age, connected, self.clock.monotonic() - run.started,
                           None if newest is None else newest[:3], average.newest_reduced)

    def _pending_end(self, run: _Run, obs: Observation | None = None) -> LoopEnded | None:
        if run.ended is not None:
            return run.ended
        if run.handle.is_cancel_requested:
            return LoopEnded(Reason.CANCELLED, f"cancelled after {run.loop.cycles} cycles")
        try:
            run.loop.check(obs if obs is not None else self._observation(run))
        except LoopEnded as ended:
            return ended
        return None

    def _sleep_until(self, run: _Run, deadline: float) -> LoopEnded | None:
        while True:
            ended = self._pending_end(run)
            if ended is not None or self.clock.monotonic() >= deadline:
                return ended
            self._wait_wake(run, min(POLL, max(0.0, deadline - self.clock.monotonic())))

    # -- the end ----------------------------------------------------------------------------

    def _hold_late_arrivals(self, pending: list[MoveCall], held_at: float, why: str,
                            deadline: float) -> None:
        """Hold again at once for each move the bridge accepts after the end's hold (sent at
        ``held_at`` [s, monotonic]), then wait until all have ended, up to ``deadline`` [s,
        the runner's clock].

        A call's callbacks run when it is accepted and when it ends (:class:`MoveCall`, from
        the Move client's response thread, ``ff_control-move``): each wakes this wait to look
        again.
        """
        changed = threading.Event()
        for call in pending:
            call.add_done_callback(changed.set)
        held: set[int] = set()
        while True:
            late = [c for c in pending if c.accepted_at >= held_at and id(c) not in held]
            if late:
                held.update(id(c) for c in late)
                # The bridge sends a move before it answers the goal: accepted after the
                # hold, it may have been on the wire before it (and dropped by it).
                self.mover.hold(f"{why}: a move accepted after the hold (it may have been "
                                "sent before it, and dropped by it)")
            if all(c.event.is_set() for c in pending):
                return
            left = deadline - self.clock.monotonic()
            if left <= 0.0:
                return
            changed.wait(min(left, POLL))
            changed.clear()

    def _finish(self, run: _Run, ended: LoopEnded) -> Outcome:
        reason = Reason(ended.reason)
        calls = [f[0] for f in run.flight]
        if self._last_call is not None and self._last_call not in calls:
            calls.append(self._last_call)
        pending = [c for c in calls if not c.event.is_set()]
        # A duration end holds too when increments are still in flight: streamed ones would
        # otherwise run on after the goal ended (up to two on the controller).
        if reason in HOLD_REASONS or pending:
            held_at = time.monotonic()  # MoveCall.accepted_at's clock
            self.mover.hold(reason.name.lower())
            # A move sent just before the end may reach the bridge after that hold (the goal
            # and the hold travel on different channels) and run in full: hold again as soon
            # as every such move has been accepted (or has ended), and once more when all
            # have ended.
            pending = [c for c in pending if not c.event.is_set()]
            if pending:
                deadline = self.clock.monotonic() + self._config.move_timeout + 1.0
                self._hold_late_arrivals(pending, held_at, reason.name.lower(), deadline)
                self.mover.hold(f"{reason.name.lower()}, after the last move")
        outcome = Outcome(reason, ended.message, run.loop.cycles, run.loop.last_error.copy(),
                          run.release_holds, run.busy_drops)
        text = (f"force feedback ended: {reason.name} ({ended.message}); {outcome.cycles} "
                f"cycles, {self.moves_sent} moves sent in total, {run.release_holds} "
                f"release holds, {run.busy_drops} dropped as busy, {run.old_samples} "
                f"streaming cycles skipped on old samples")
        if reason in (Reason.CANCELLED, Reason.DURATION):
            self.log.info(text)
        else:
            self.log.warning(text)
        return outcome

