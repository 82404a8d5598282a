"""The loop's input: a moving average of the last compensated samples (pure).

The sensing side adds every compensated sample (its header stamp and its base-frame wrench
and reduced moments). The average is a moving window over the last ``window`` samples
(:meth:`SampleAverager.want` sets it): the loop's input is always the newest ``window``
samples, never a mean that still holds a rest period before a push (issue 16: the first
increment after a push was a 0.1-0.2 mm token step because the mean then held the whole
rest). After a move the goal runner calls :meth:`SampleAverager.reset`: samples stamped
before it were taken at the pose before the move (or queued somewhere on a loaded machine)
and leave the window; the window is full again, and :meth:`SampleAverager.wait` returns,
on the sample that completes it. Every method may be called from any thread.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Average:
    """A snapshot of the average.

    Attributes:
        wrench_in_base: mean Fx, Fy, Fz [N], Mx, My, Mz [N·m] in base_link (the newest
            sample when nothing has been averaged yet).
        reduced_moments: mean m1 … m6 [N·m].
        count: samples in the mean (0: the values are the newest sample's).
        newest_stamp_ns: header stamp [ns] of the newest sample in the mean (or the newest
            sample at all when count is 0); None before any sample.
        last_stamp_ns: header stamp [ns] of the newest sample seen; None before any.
        newest_in_base: the newest sample's own wrench in base_link (not averaged): the
            operator's present intent, e.g. a hand let go shows here first.
        newest_reduced: the newest sample's own m1 … m6 [N·m].
    """

    wrench_in_base: np.ndarray
    reduced_moments: np.ndarray
    count: int
    newest_stamp_ns: int | None
    last_stamp_ns: int | None
    newest_in_base: np.ndarray | None = None
    newest_reduced: np.ndarray | None = None


class SampleAverager:
    """Moving window over the last samples stamped at or after the last :meth:`reset`.

    Each sample is kept as one row of 12 values (the base-frame wrench, then the reduced
    moments) in a ring of ``window`` rows that is written twice (row ``i`` and ``i +
    window``), so the window, oldest first, is always one contiguous block: a snapshot is
    one sum over its rows, oldest first, as ``np.mean`` of each half would sum them (the
    same values, bit for bit), with no array built from a list of rows (the goal thread
    takes a snapshot on each wake-up).

    Args:
        window: samples in the moving window (changed with :meth:`want`).
    """

    def __init__(self, window: int = 1) -> None:
        self._lock = threading.Lock()
        self._ready = threading.Event()
        size = max(1, window)
        self._stamps: deque[int] = deque(maxlen=size)     # the window's, oldest first
        self._ring = np.zeros((2 * size, 12))
        self._head = 0          # ring row of the next sample, in [0, size)
        self._after_ns = 0
        self._last_ns: int | None = None
        self._last = np.zeros(12)       # the newest sample seen: wrench, reduced moments
        self.samples = 0        # every sample ever added
        #: Set on every added sample (the goal runner's wake-up event), or None.
        self.notify: threading.Event | None = None

    def add(self, stamp_ns: int, wrench_in_base: np.ndarray, reduced_moments: np.ndarray
            ) -> None:
        """Add one compensated sample stamped ``stamp_ns`` (the sensor node's header stamp)."""
        self.add_row(stamp_ns, np.concatenate((wrench_in_base, reduced_moments)))

    def add_row(self, stamp_ns: int, row: np.ndarray) -> None:
        """:meth:`add` of one row of 12 values: the base-frame wrench, then the reduced
        moments (copied; the caller may reuse its buffer, as the compensator does)."""
        with self._lock:
            self.samples += 1
            if self._last_ns is None or stamp_ns >= self._last_ns:
                self._last_ns = stamp_ns
                self._last[:] = row
            if stamp_ns < self._after_ns:
                return
            size = self._stamps.maxlen
            head = self._head
            ring = self._ring
            ring[head] = row
            ring[head + size] = row
            self._head = head + 1 if head + 1 < size else 0
            self._stamps.append(stamp_ns)
            if len(self._stamps) == size and not self._ready.is_set():
                self._ready.set()       # cleared only under the lock held here
        notify = self.notify
        if notify is not None:
            notify.set()

    def reset(self, after_ns: int) -> None:
        """Empty the window; from now on only samples stamped at or after ``after_ns`` [ns]."""
        with self._lock:
            self._after_ns = after_ns
            self._stamps.clear()
            self._ready.clear()

    def want(self, count: int) -> None:
        """Make the window ``count`` samples long; :meth:`wait` returns once it is full."""
        count = max(1, int(count))
        with self._lock:
            if count != self._stamps.maxlen:
                kept = self._window()[-count:]
                self._stamps = deque(self._stamps, maxlen=count)
                self._ring = np.zeros((2 * count, 12))
                n = len(kept)
                self._ring[:n] = kept
                self._ring[count:count + n] = kept
                self._head = n if n < count else 0
            if len(self._stamps) >= count:
                self._ready.set()
            else:
                self._ready.clear()

    def _window(self) -> np.ndarray:
        """The window's rows, oldest first (a view into the ring; under the lock)."""
        n = len(self._stamps)
        start = (self._head - n) % self._stamps.maxlen
        return self._ring[start:start + n]

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` [s] for a full window; True when it is full."""
        return self._ready.wait(timeout)

    @property
    def count(self) -> int:
        """Samples in the window now."""
        return len(self._stamps)

    @property
    def full(self) -> bool:
        """True when the window holds its ``count`` samples."""
        stamps = self._stamps
        return len(stamps) == stamps.maxlen

    @property
    def last_stamp_ns(self) -> int | None:
        return self._last_ns

    @property
    def window_newest_ns(self) -> int | None:
        """Stamp [ns] of the sample added last to the window (None: the window is empty)."""
        stamps = self._stamps
        return stamps[-1] if stamps else None

    def snapshot(self) -> Average:
        """Return the mean of the window (or the newest sample when the window is empty)."""
        with self._lock:        # held for one copy: the sample thread adds meanwhile
            n = len(self._stamps)
            if n:
                rows = self._window().copy()
                stamps = self._stamps
                newest_ns = max(stamps)
                k = stamps.index(newest_ns)     # the first of the newest stamp, as max()
            else:
                last = self._last.copy()
            last_ns = self._last_ns
        if n:
            # Summed over the rows oldest first (axis 0 of a C-ordered block), as np.mean.
            mean = np.add.reduce(rows, axis=0) / n
            newest = rows[k]
            return Average(mean[:6], mean[6:], n, newest_ns, last_ns, newest[:6], newest[6:])
        return Average(last[:6], last[6:], 0, last_ns, last_ns, last[:6].copy(),
                       last[6:].copy())
