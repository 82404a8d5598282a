"""The waiting loop mode and the controller-side loop: increments one at a time.

:class:`WaitingMoves` is the part of :class:`~ff_control.goal_runner.GoalRunner` that runs
``loop_mode: waiting`` (the seed's pattern: each increment waits for its move, then for
``average_samples`` samples stamped after it; the regulated set points of ``auto``) and
``loop_location: controller`` (the seed's split, Com 4/6/7: the PC only streams the
error). The release watch judges every sample while a move runs
(:meth:`~ff_control.streaming.StreamingMoves._watch_release`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ff_control.errors import LoopEnded
from ff_control.loop import Reason
from ff_control.streaming import POLL

if TYPE_CHECKING:
    from ff_control.goal_runner import _Run


class WaitingMoves:
    """Mixin of :class:`~ff_control.goal_runner.GoalRunner`: one increment at a time."""

    def _run_waiting(self, run: _Run) -> LoopEnded:
        """Each increment waits for its move (wait_for_completion); then N fresh samples."""
        loop = run.loop
        self.averager.reset(self.clock.now_ns())
        while True:
            cycle_start = self.clock.monotonic()
            ended = self._wait_samples(run, self._config.average_samples)
            if ended is not None:
                return ended
            self._apply_staged(loop)
            try:
                increment = loop.step(self._observation(run))
            except LoopEnded as ended:
                return ended
            if not increment.is_zero:
                ended = self._move(run, increment)
                if ended is not None:
                    return ended
                self.averager.reset(self.clock.now_ns())  # the next error: samples after it
            run.handle.publish_feedback(loop.cycles, increment.error, increment.target)
            ended = self._sleep_until(run, cycle_start + self._config.cycle_period)
            if ended is not None:
                return ended

    def _wait_samples(self, run: _Run, count: int) -> LoopEnded | None:
        self.averager.want(count)
        while True:
            ended = self._pending_end(run)
            if ended is not None or self.averager.count >= count:
                return ended
            self.averager.wait(POLL)   # set by the count-th sample; ends within POLL

    def _move(self, run: _Run, increment) -> LoopEnded | None:
        """Send one increment; wait for it unless wait_for_completion is off."""
        config = self._config
        if not self.mover.move_ready():
            return LoopEnded(Reason.MOVE_FAILED, "the bridge's /kawasaki/move is not available")
        previous = self._last_call
        if previous is not None and not config.wait_for_completion:
            if not previous.event.is_set():
                return None          # not waiting, but never stacking increments either
            failed = previous.failure()
            if failed:
                return self._move_failure(f"previous move failed: {failed}")
        if run.ended is not None:
            return run.ended      # ended (and held) by the sample thread: send nothing more
        self.moves_sent += 1
        self.log.debug(f"move #{self.moves_sent}: kind {increment.kind} "
                       f"{np.round(increment.target, 6).tolist()}")
        call = self._send(run, increment)
        if not config.wait_for_completion:
            return None
        deadline = self.clock.monotonic() + config.move_timeout + 1.0
        self.averager.notify = run.wake     # the release watch judges every sample
        try:
            while not call.event.is_set():
                ended = self._pending_end(run)
                if ended is not None:
                    return ended
                if self.clock.monotonic() > deadline:
                    return LoopEnded(Reason.MOVE_FAILED, f"increment not completed within "
                                                         f"{config.move_timeout + 1.0:.1f} s")
                self._watch_release(run)
                self._wait_wake(run)
        finally:
            self.averager.notify = None
        run.flight = [f for f in run.flight if f[0] is not call]
        if call.released:
            return None           # stopped by our own hold: the operator let go
        if call.busy:             # dropped by the controller (e.g. still stopping after a
            run.busy_drops += 1   # release hold): not executed, the next cycle sends anew
            return None
        if call.error is not None:
            return self._move_failure(f"move failed: {call.error}")
        result = call.result
        if not result.success:
            return self._move_failure(f"move refused (reply {result.reply_code}): "
                                      f"{result.message}")
        return None

    # -- the controller-side loop (seed's split) --------------------------------------------

    def _run_on_controller(self, run: _Run) -> LoopEnded:
        config = self._config
        loop = run.loop
        ok, message = self.mover.controller_loop(
            run.goal.mode, list(config.kp_force) + list(config.kp_moment[1:]),
            list(config.ki_force) + list(config.ki_moment[1:]))
        if not ok:
            return LoopEnded(Reason.MOVE_FAILED, f"controller-side loop not started: {message}")
        run.stream_error = True
        try:
            while True:
                ended = self._sleep_until(
                    run, self.clock.monotonic() + max(self._config.cycle_period, 0.02))
                if ended is not None:
                    return ended
                obs = self._observation(run)
                self.averager.reset(self.clock.now_ns())
                loop.cycles += 1
                run.handle.publish_feedback(loop.cycles, loop.error(obs), np.zeros(6))
        finally:
            run.stream_error = False
            ok, message = self.mover.controller_loop(None, [], [])
            if not ok:
                self.log.error(f"controller-side loop stop failed: {message}")
