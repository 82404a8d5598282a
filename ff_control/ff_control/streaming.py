"""Increments in flight: sent without waiting, the release hold, the streaming loop mode.

:class:`StreamingMoves` is the part of :class:`~ff_control.goal_runner.GoalRunner` that keeps
increments in flight: :meth:`~StreamingMoves._send` (one increment, never waiting), the
release hold (the newest sample says the operator let go while increments are in flight:
hold, so the controller drops its queue; hold again for an increment that reached the
bridge after that hold) and ``loop_mode: streaming``: the next increment goes out while the
previous one runs, at most ``queue_depth`` in flight (DESIGN.md: the running move and one
waiting), each checked against the joints after all of them. Both loop modes use it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from ff_control.errors import LoopEnded
from ff_control.loop import MODE_POSITION, Observation, Reason
from ff_control.mover import MoveCall

if TYPE_CHECKING:
    from ff_control.goal_runner import _Run

POLL = 0.005        # [s] wait granularity of the goal thread
#: [s] Longest sleep of a streaming goal's thread with nothing due (queue full, cycle not
#: due): the goal's end, a cancel request, a failed move and a sample that can start a
#: cycle wake it; the time-based ends are slept to (_next_deadline; with samples flowing
#: the sensor's: sensor_timeout after the newest). At 0.05 s it woke once per increment for
#: nothing (an increment runs ~50 ms).
IDLE_WAIT = 0.25
DEADLINE_SLACK = 0.001  # [s] woken this long after a deadline: past it, not just before
#: [s] A streamed increment acts on a sample at most this old by its stamp; with older ones
#: (a loaded machine delivering a backlog) the cycle waits. The waiting mode needs no such
#: bound: its samples are stamped after the last move. Seen in the bench at load ~7: with
#: 0.25 s old samples the queue kept going down 17 mm into a table (105 N) before the
#: contact showed.
MAX_SAMPLE_AGE = 0.05
FAILURE_GRACE = 0.3  # [s] a failed move waits this long for the status to say "lost"
#: [s] A streamed cycle that may start (its period passed, room in the queue) starts on the
#: next sample's arrival, so the increment acts on the newest world state, not on a sample
#: that aged while the cycle waited (62 % of the cycles came due by time, on a sample up to
#: a period old, and in a gap of the sensor stream much older). It waits for one as long as
#: a sample may be old at all (MAX_SAMPLE_AGE), then takes the newest it has: a shorter
#: bound (4 ms) sent the cycles that came due in a sensor gap on the aged sample after the
#: wait, 4 ms later still, and they were 95 % of the slowest 1 % of the latency bench.
NEXT_SAMPLE_WAIT = MAX_SAMPLE_AGE
#: The release watch's check-and-hold, taken by the sample thread and the goal thread.
_RELEASE_LOCK = threading.Lock()


class StreamingMoves:
    """Mixin of :class:`~ff_control.goal_runner.GoalRunner`: increments in flight."""

    def _send(self, run: _Run, increment, computed_ns: int = 0, allowed_ns: int = 0
              ) -> MoveCall:
        """Send one increment (never waiting); it joins the goal's increments in flight.

        For the trace: ``computed_ns``, when the increment was computed, and
        ``allowed_ns``, when its cycle could first start (due and room in the queue)
        [monotonic ns; 0: not known].
        """
        self.moves_sent += 1
        sent_ns = time.monotonic_ns()
        call = self.mover.send(increment.kind, increment.target,
                               float(self._config.move_timeout))
        if self.trace is not None:      # after the send: the write is not in the cycle
            stamp = self._obs_newest_ns or 0
            seen, seen_at = self._sample_in
            woke, timed_out = self._woke
            self.trace.increment_sent(stamp, increment.kind, sent_ns, (
                int(seen_at * 1e9) if seen == stamp else 0, woke, computed_ns,
                time.monotonic_ns(),
                int(timed_out), allowed_ns))
        if _debug_on(self.log):     # the line's text costs more than the check
            self.log.debug(f"move #{self.moves_sent}: kind {increment.kind} "
                           f"{np.round(increment.target, 6).tolist()}")
        call.sent_at = self.clock.monotonic()
        call.add_done_callback(partial(_move_event, run, call))
        self._last_call = call
        call.target_planned = increment.target.tolist()  # for the release watch
        call.error_planned = increment.error.tolist()    # the push it was sized for
        run.flight.append((call, np.array(increment.target), increment.joints_after))
        return call

    def _wait_wake(self, run: _Run, timeout: float = POLL) -> None:
        """Wait for a sample, a move's end or the goal's end (at most ``timeout`` [s])."""
        woken = run.wake.wait(timeout)
        self._woke = (time.monotonic_ns(), not woken)
        run.wake.clear()
        if run.ended is not None:
            run.wake.set()

    def _watch_release(self, run: _Run, obs: Observation | None = None) -> None:
        """Hold (dropping the controller's queue) once the operator lets go (release_check).

        The increments in flight would carry the flange on for up to their whole length
        after the hand has let go (issue 16: a full 2 mm increment 17-26 ms after the
        release); the newest sample shows the release first. The goal thread watches here
        on each wake; the sample thread already on the sample itself
        (:meth:`_release_on_sample`).
        """
        self._hold_overtaken(run)
        if _release_view(run) is None:
            return
        observed = obs if obs is not None else self._observation(run)  # not cheap: no lock
        self._release(run, lambda moving, planned: run.loop.let_go(observed, moving, planned))

    def _release_on_sample(self, run: _Run, wrench_in_base) -> None:
        """The sample thread's release watch (position goals): this sample says "let go".

        Called with each compensated sample as it arrives, so the hold goes out before the
        goal thread has even woken for it (on a loaded machine a woken thread waits for a
        core: 3-48 ms were seen between the sample's stamp and the goal thread's hold). An
        increment the goal thread sends after this hold is caught by its own watch, which
        holds again. Orientation goals (reduced moments, joints) stay with the goal thread.
        Plain floats (:meth:`~ff_control.loop.ForceFeedbackLoop.force_let_go`): it runs on
        every sample of a goal. The increments it judges are kept per flight change
        (:func:`_release_view`), and the verdict is asked without the lock first: only a
        "let go", a send holding the lock or a change of the increments meanwhile takes
        it, and :meth:`_release` then judges again under it, on the increments in flight
        at that moment (as it did on every sample before).
        """
        if run.loop.mode != MODE_POSITION or run.ended is not None:
            return
        view = _release_view(run)
        if view is None:
            return
        force = list(wrench_in_base[:3])    # the sample's F* [N] (a list or an array)
        let_go = run.loop.force_let_go
        # No hold, and nothing changed meanwhile: no send held the lock (it would have
        # made this sample wait, then judge with its increment) and the view is the same.
        if (not _RELEASE_LOCK.locked() and not let_go(force, view[0], view[1])
                and not _RELEASE_LOCK.locked() and _release_view(run) is view):
            return
        self._release(run, lambda moving, planned: let_go(force, moving, planned))

    def _release(self, run: _Run, let_go) -> None:
        """Hold once if the increments still in flight move against a let-go (one thread at a
        time: the sample thread and the goal thread both watch).

        ``let_go(moving, planned)``: the loop's verdict on the sum of the pending increments
        and the error the newest of them was computed from (lists of 6 floats).
        """
        with _RELEASE_LOCK:
            pending = _pending(run)
            if not pending:
                return
            moving = _moving(pending)
            # The newest increment's error: the push the queued motion was last sized for.
            if not let_go(moving, pending[-1][0].error_planned):
                return
            for f in pending:
                f[0].released = True
            # A goal sent just before may reach the bridge after the hold (action and
            # service are different channels) and run in full: hold again once the bridge
            # has it.
            run.overtaken = [f[0] for f in pending if not f[0].accepted_at]
            run.release_holds += 1
            # Read as the call begins: a thread preempted after the call would log it late
            # (bench_release's "transit" came out negative).
            sent, sent_ns = self.clock.monotonic(), self.clock.now_ns()
            self.mover.hold("released: the operator let go, the queued increments are "
                            "dropped")
        last = self.averager.last_stamp_ns
        # Once per release: where the release's time goes (sample stamp -> hold sent; the
        # bench compares it with the hold's arrival at the D71).
        self.log.info(f"release hold sent at monotonic {sent:.6f} s, "
                      f"{(sent_ns - last) * 1e-6 if last else math.nan:.1f} ms "
                      f"after the newest sample's stamp; {len(pending)} increments dropped")

    def _hold_overtaken(self, run: _Run) -> None:
        """Hold again when increments still on their way at a release hold reach the bridge."""
        if not run.overtaken:
            return
        if any(not (c.accepted_at or c.event.is_set()) for c in run.overtaken):
            return
        ran = [c for c in run.overtaken if c.accepted_at or (c.result and c.result.success)]
        run.overtaken = []
        if ran:
            self.mover.hold("released: a queued increment accepted after the hold "
                            "(it may have been sent before it)")


    def _run_streaming(self, run: _Run) -> LoopEnded:
        """The next increment goes out while the previous one runs, at most queue_depth.

        An increment is computed and sent whenever the moving window is full, fewer than
        ``queue_depth`` are in flight and ``cycle_period`` has passed since the last one;
        the controller queues it behind the running move and blends the two. Each is
        checked against the joints after all increments in flight. A busy reply (4) drops
        that increment (the next cycle sends a fresh one); any other failure ends the goal.
        After a release hold nothing is sent until every increment in flight has ended.
        """
        loop = run.loop
        self.averager.reset(self.clock.now_ns())
        self.averager.want(self._config.average_samples)
        next_cycle = self.clock.monotonic()
        # Position goals: the sample thread wakes this one on the first sample that can
        # start a cycle (GoalRunner.on_sample: due, room in the queue, the window full),
        # a move's end alone does not (_move_event): one wake-up per increment, not one
        # per move event and per sample. Orientation goals: every sample (the let-go).
        paced = loop.mode == MODE_POSITION
        self.averager.notify = None if paced else run.wake
        run.wake_from = next_cycle
        run.sample_paced = paced
        used = None
        # [s] monotonic since when the queue has had room (the trace's "allowed"): the end
        # of the increment that made it, when it was full before.
        room_since = -math.inf
        # [s] monotonic since when the goal thread has seen that the cycle may start (due,
        # room, the window full): it then waits for a sample that came in after that.
        pending_since = math.nan
        while True:
            now_obs = self._observation(run)     # once per wake
            ended = self._pending_end(run, now_obs) or self._reap(run)
            if ended is not None:
                return ended
            self._watch_release(run, now_obs)
            now = self.clock.monotonic()
            flight = run.flight
            room = len(flight) < self._config.queue_depth and not any(
                f[0].released for f in flight)
            if not room:
                room_since = math.nan
            elif math.isnan(room_since):
                room_since = run.last_done_at or now
            newest = self.averager.window_newest_ns
            may_start = room and now >= next_cycle and self.averager.full
            allowed = max(next_cycle, room_since)   # when the cycle could first start
            if not may_start:
                pending_since = math.nan
            elif math.isnan(pending_since):
                pending_since = now
            # The newest sample came in since the cycle could start, or it is so new that
            # the sample thread has not yet handed it to on_sample.
            seen, seen_at = self._sample_in
            fresh = seen != newest or seen_at >= allowed
            if may_start and newest != used and (
                    fresh or now - pending_since >= NEXT_SAMPLE_WAIT):
                # Each increment on a window with at least one sample the last one lacked:
                # the first sample that came in since the cycle could start or, past the
                # wait for it, the newest.
                pending_since = math.nan
                allowed_ns = int(allowed * 1e9)
                next_cycle, used = now + self._config.cycle_period, newest
                run.wake_from = next_cycle      # samples before it wake nothing
                holds = run.release_holds
                self._apply_staged(loop)
                planned = flight[-1][2] if flight else None
                obs = self._observation(run, planned)
                if obs.sensor_age > MAX_SAMPLE_AGE:
                    run.old_samples += 1
                    continue            # the next sample (or the sensor timeout) decides
                try:
                    increment = loop.step(obs)
                except LoopEnded as ended:
                    return ended
                computed_ns = time.monotonic_ns()
                if not increment.is_zero:
                    if not self.mover.move_ready():
                        return LoopEnded(Reason.MOVE_FAILED,
                                         "the bridge's /kawasaki/move is not available")
                    # Sent under the release watch's lock, and only if no release hold
                    # came while it was computed (on an observation from before the
                    # let-go): sent before such a hold it is in flight, and that hold
                    # drops it; after one it would run in full.
                    with _RELEASE_LOCK:
                        if run.ended is not None:
                            return run.ended   # ended (and held) by the sample thread
                        if run.release_holds == holds:
                            self._send(run, increment, computed_ns, allowed_ns)
                        else:
                            self.log.info("increment dropped: a release hold came while "
                                          "it was computed")
                run.handle.publish_feedback(loop.cycles, increment.error, increment.target)
                # Straight to the wait, not back to the top: nothing the top's pass would
                # act on now goes unseen until the next wake-up. The next cycle is not due
                # before cycle_period; a failed or busy move, a released increment's
                # events, the goal's end and a cancel set the wake-up (the wait returns at
                # once); a successful end is taken by the next sample that can start a
                # cycle, as when it ends during the wait; the time-based ends are slept
                # to; the let-go is the sample thread's watch (orientation goals: every
                # sample wakes this one). That pass (an observation, the end checks, the
                # reap and the release watch) cost ~120 µs of ff_control's CPU per
                # increment in the cell, cold.
                now = self.clock.monotonic()
            # The goal's end, a cancel request, a failed move and a sample that can start a
            # cycle wake it (position goals: GoalRunner.on_sample asks of each sample
            # whether it can start a cycle, then checks the wrench limits and the let-go),
            # every sample an orientation goal (its let-go is watched here); time-based
            # ends are slept to (_next_deadline).
            timeout = self._next_deadline(run, now)
            if not paced:
                timeout = min(timeout, POLL)
            if may_start and newest != used:
                # The next sample starts the cycle, or the wait's end does (then on the
                # newest). With no new sample at all (a gap in the sensor stream) only a
                # sample can start it: a short wait then would spin the goal thread (at
                # FIFO, a core taken from the sensor that makes the gap).
                timeout = min(timeout, max(0.0, pending_since + NEXT_SAMPLE_WAIT - now))
            self._wait_wake(run, max(0.0, timeout))

    def _next_deadline(self, run: _Run, now: float) -> float:
        """[s] from ``now`` (monotonic) until the first time-based end could be due: the
        sensor or the status going stale, the duration, an increment's timeout (at most
        IDLE_WAIT; a cancel request wakes the goal itself, :meth:`wake`)."""
        config = self._config
        wait = IDLE_WAIT
        now_ns = self.clock.now_ns()
        last = self.averager.last_stamp_ns
        if last is not None:
            wait = min(wait, config.sensor_timeout - (now_ns - last) * 1e-9)
        status = self._status
        if status is not None:
            wait = min(wait, config.status_timeout - (now_ns - status.stamp_ns) * 1e-9)
        duration = run.loop.duration
        if duration > 0.0:
            wait = min(wait, run.started + duration - now)
        limit = config.move_timeout + 1.0
        for f in run.flight:
            wait = min(wait, f[0].sent_at + limit - now)
        return wait + DEADLINE_SLACK

    def _reap(self, run: _Run) -> LoopEnded | None:
        """Take the ended increments out of flight; end the goal on a failed one."""
        limit = self._config.move_timeout + 1.0
        now = self.clock.monotonic()
        keep = []
        for f in run.flight:
            call = f[0]
            if call.event.is_set():
                run.last_done_at = max(run.last_done_at, call.done_at)
            else:
                if now - call.sent_at > limit:
                    return LoopEnded(Reason.MOVE_FAILED,
                                     f"increment not completed within {limit:.1f} s")
                keep.append(f)
                continue
            if call.released:
                continue
            if call.busy:
                run.busy_drops += 1
                self.log.debug(f"increment dropped by the controller (busy): "
                               f"{call.result.message}")
                continue
            if call.error is not None:
                run.flight = keep
                return self._move_failure(f"move failed: {call.error}")
            if not call.result.success:
                run.flight = keep
                return self._move_failure(f"move refused (reply {call.result.reply_code}): "
                                          f"{call.result.message}")
            if run.loop.guide is not None:  # hand guiding: its pace sees the completion
                # When it ended, and whether others were still running then: the goal
                # thread takes it out at the next sample that can start a cycle, later.
                done_at = call.done_at
                run.loop.guide.pace.completed(done_at, float(np.linalg.norm(f[1][:3])), any(
                    g[0] is not call and (not g[0].event.is_set() or g[0].done_at > done_at)
                    for g in run.flight))
        run.flight = keep
        return None

    def _connected(self) -> bool:
        status = self._status
        return status is not None and status.connected

    def _move_failure(self, message: str) -> LoopEnded:
        """Name why a move failed: CONTROLLER_LOST if the link went down, else MOVE_FAILED."""
        # The bridge aborts moves when it loses the controller, usually before its status
        # says so: give the status a moment.
        deadline = self.clock.monotonic() + FAILURE_GRACE
        while self._connected() and self.clock.monotonic() < deadline:
            time.sleep(POLL)
        if not self._connected():
            return LoopEnded(Reason.CONTROLLER_LOST, f"controller lost: {message}")
        return LoopEnded(Reason.MOVE_FAILED, message)


def _debug_on(log) -> bool:
    """True if ``log`` (a ``logging.Logger`` or a node's rclpy logger) passes debug lines
    (severity 10 in both)."""
    check = getattr(log, "isEnabledFor", None)
    return bool(check(logging.DEBUG) if check is not None else log.is_enabled_for(logging.DEBUG))


def _move_event(run: _Run, call: MoveCall) -> None:
    """A streamed increment was accepted by the bridge or ended (its callbacks, any thread):
    wake the goal thread when it has to act without a sample (MoveCall.accepted and .done
    both call it).

    A sample-paced goal (GoalRunner.on_sample) is woken by the sample after a successful
    end; a failure or a busy drop wakes it at once, as does every event of an increment a
    release hold dropped (the hold for one that reaches the bridge after it:
    :meth:`StreamingMoves._hold_overtaken`; ``released`` is set before the hold reads
    ``accepted_at``, so the acceptance of one it counts as on its way sees it).
    """
    if not run.sample_paced or call.released:
        run.wake.set()
        return
    if call.event.is_set() and (call.result is None or not call.result.success):
        run.wake.set()


def _pending(run: _Run) -> list:
    """The increments in flight that a release hold would drop (not ended, not released)."""
    return [f for f in list(run.flight) if not f[0].event.is_set() and not f[0].released]


def _moving(pending: list) -> list[float]:
    """The sum of the pending increments' targets (6 floats), in flight order."""
    return [sum(axis) for axis in zip(*(f[0].target_planned for f in pending), strict=True)]


def _release_view(run: _Run) -> tuple[list[float], list[float] | None] | None:
    """What the release watch judges: (the sum of the pending increments' targets, the
    error the newest of them was computed from), or None when none is pending
    (:func:`_pending`); any thread.

    The sample thread asks on every sample (500 Hz) and the answer changes only when an
    increment is sent, ends or is released: it is kept in ``run.release_view`` with what
    it was computed from (the flight list, its length, the pending calls) and computed
    again when a send appended to the list, the goal thread replaced it (it is never
    edited in place otherwise) or one of those calls has ended or been released since.
    """
    flight = run.flight
    kept = run.release_view
    if kept is not None and kept[0] is flight and kept[1] == len(flight):
        for call in kept[2]:
            if call.event.is_set() or call.released:
                break
        else:
            return kept[3]
    items = list(flight)
    pending = [f for f in items if not f[0].event.is_set() and not f[0].released]
    view = (_moving(pending), pending[-1][0].error_planned) if pending else None
    run.release_view = (flight, len(items), tuple(f[0] for f in pending), view)
    return view
