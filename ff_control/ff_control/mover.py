"""What the goal runner needs of time and of the robot: a clock and the ``Mover`` protocol.

:class:`Mover` is the robot side of a goal (send one increment, hold, the controller-side
loop); the node implements it over the bridge (``ff_control.bridge_mover``), the tests with
a fake. :class:`MoveCall` is one increment in flight, completed from any thread.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

REPLY_BUSY = 4      # Move.Result reply code "busy": the increment was dropped, not failed


class Clock(Protocol):
    """Time as the runner sees it."""

    def monotonic(self) -> float:
        """Return a monotonic time [s] (deadlines)."""

    def now_ns(self) -> int:
        """Return the time [ns] of the clock that stamps samples and statuses."""


class SystemClock:
    """Monotonic time for deadlines; the system clock (ROS time here) for stamps."""

    @staticmethod
    def monotonic() -> float:
        return time.monotonic()

    @staticmethod
    def now_ns() -> int:
        return time.time_ns()


@dataclass(frozen=True)
class MoveResult:
    """The bridge's answer to one increment (Move.Result's fields the runner needs)."""

    success: bool
    reply_code: int = 0
    message: str = ""


class MoveCall:
    """One increment in flight; :meth:`done` is called once, from any thread."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.result: MoveResult | None = None
        self.error: str | None = None
        self.sent_at = 0.0          # [s] monotonic, set by the runner
        self.accepted_at = 0.0      # [s] monotonic: the bridge accepted the goal (0: not yet)
        self.done_at = 0.0          # [s] monotonic: it ended (0: not yet)
        self.released = False       # ended by the runner's own release hold: no failure
        # The release watch's: the increment (Move target) and the loop error it was
        # computed from, 6 floats each (set by the runner when it sends it).
        self.target_planned: list[float] = [0.0] * 6
        self.error_planned: list[float] | None = None
        self._lock = threading.Lock()
        self._callbacks: list = []

    def done(self, result: MoveResult | None = None, error: str | None = None) -> None:
        with self._lock:
            self.result, self.error = result, error
            self.done_at = time.monotonic()
            self.event.set()
            callbacks, self._callbacks = self._callbacks, []
        for callback in callbacks:
            callback()

    def accepted(self) -> None:
        """The bridge accepted the goal (its goal callback sent the packet before answering)."""
        self.accepted_at = time.monotonic()
        with self._lock:
            callbacks = list(self._callbacks)
        for callback in callbacks:
            callback()

    def add_done_callback(self, callback) -> None:
        """Call ``callback()`` once done (at once if already done; from any thread)."""
        with self._lock:
            if not self.event.is_set():
                self._callbacks.append(callback)
                return
        callback()

    @property
    def busy(self) -> bool:
        """True if the controller (or the bridge) dropped the move as busy (reply 4)."""
        return self.result is not None and self.result.reply_code == REPLY_BUSY

    def failure(self) -> str | None:
        """Return why the finished move failed (a busy reply is no failure), else None."""
        if self.error is not None:
            return self.error
        if self.result is None or self.result.success or self.result.reply_code == REPLY_BUSY:
            return None
        return self.result.message


class Mover(Protocol):
    """What the runner needs of the robot side."""

    def move_ready(self) -> bool:
        """Return True when increments can be sent."""

    def send(self, kind: int, target: np.ndarray, timeout: float) -> MoveCall:
        """Send one Move goal (kind 3 or 8, target in m/rad) without blocking."""

    def hold(self, why: str) -> None:
        """Stop the robot's motion now (Com 9), without blocking."""

    def controller_loop(self, mode: int | None, kp: list, ki: list) -> tuple[bool, str]:
        """Start (mode 0/1) or stop (None) the controller-side loop; (ok, message)."""
