"""Averages over the sensor's rows: the decimation to ``publish_rate`` and the software
tare (no rclpy)."""

from __future__ import annotations

import operator
import threading
from collections.abc import Callable, Iterable
from functools import reduce

import numpy as np

from netft_node import rdt


class Decimator:
    """Average every ``factor`` consecutive rows of (n, 6) batches (factor 1: pass-through).

    The open average is kept as its six running sums (Python floats, its rows added in
    order), so a batch costs no array: :meth:`push_counts` adds ``counts * scale`` straight
    from the ints of :func:`netft_node.rdt.record_ints`, :meth:`push` the rows of an array,
    and the two may follow each other. Either way an average is the sum of its rows in
    order, divided by ``factor``: to the bit the float64 of ``rows.sum(axis=0) / factor``
    (numpy sums a (n, 6) array row by row), whatever the batching.

    Args:
        factor: rows per average (>= 1).
    """

    def __init__(self, factor: int) -> None:
        if factor < 1:
            raise ValueError(f"decimation factor {factor} must be >= 1")
        self.factor = factor
        self._sums = _NO_SUMS   # running sums of the open average, one per axis
        self._count = 0         # rows in them
        self._scale: np.ndarray | None = None
        self._muls: list = []   # the scale's float multiplications, per axis

    def clear(self) -> None:
        """Drop a partial average (after stale data: never mix old and new records)."""
        self._sums, self._count = _NO_SUMS, 0

    @property
    def missing(self) -> int:
        """Rows still needed to complete the next average (``factor`` when none is open)."""
        return self.factor - self._count

    def push(self, rows: np.ndarray) -> np.ndarray:
        """Return the (m, 6) averages completed by ``rows`` (n, 6) [any unit]."""
        if self.factor == 1:
            return rows
        columns = rows.T.tolist()
        out = self._add(len(rows), lambda j, a, b: columns[j][a:b])
        return np.array(out).reshape(-1, 6)

    def push_counts(self, ints: tuple[int, ...], scale: np.ndarray) -> list[list[float]]:
        """Return the averages completed by records given as ``rdt.record_ints`` (six
        lists of floats each), their counts times ``scale`` ((6,) units per count)."""
        if scale is not self._scale:
            self._scale, self._muls = scale, [float(x).__mul__ for x in scale]
        muls, step = self._muls, rdt.RECORD_INTS
        n = len(ints) // step
        if self.factor == 1:
            return [[mul(c) for mul, c in zip(muls, ints[k + 2:k + step], strict=True)]
                    for k in range(0, n * step, step)]
        return self._add(n, lambda j, a, b: map(muls[j], ints[a * step + 2 + j:b * step:step]))

    def _add(self, n: int, column: Callable[[int, int, int], Iterable[float]]
             ) -> list[list[float]]:
        # column(j, a, b): axis j of rows a .. b - 1, in order.
        f, have, sums = self.factor, self._count, self._sums
        out = []
        a = 0
        while a < n:
            b = min(n, a + f - have)
            sums = [reduce(operator.add, column(j, a, b), sums[j]) for j in range(6)]
            have += b - a
            a = b
            if have == f:
                out.append([x / f for x in sums])
                sums, have = _NO_SUMS, 0
        self._sums, self._count = sums, have
        return out


# -0.0 + x is x for every float x (also -0.0): the first row's values, as numpy's sum starts.
_NO_SUMS = [-0.0] * 6


class SoftwareTare:
    """A software zero: averages N samples on request and subtracts them afterwards."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.offset = np.zeros(6)
        self._want = 0
        self._sum = np.zeros(6)
        self._count = 0
        self._done = threading.Event()
        self._done.set()

    @property
    def active(self) -> bool:
        """A tare is being taken (rows offered to :meth:`feed` are used); a lock-free read."""
        return bool(self._want)

    def request(self, samples: int) -> threading.Event:
        """Start averaging the next ``samples`` rows; the event is set when the tare is taken.
        """
        if samples < 1:
            raise ValueError(f"tare samples {samples} must be >= 1")
        with self._lock:
            self._want, self._sum, self._count = samples, np.zeros(6), 0
            self._done = threading.Event()
            return self._done

    def cancel(self) -> None:
        """Abandon a tare in progress (the offset stays as it was)."""
        with self._lock:
            self._want = 0

    def clear(self) -> None:
        """Set the offset to zero."""
        with self._lock:
            self.offset = np.zeros(6)

    def feed(self, rows: np.ndarray) -> None:
        """Offer raw (n, 6) rows to a tare in progress."""
        if not self._want:
            return
        with self._lock:
            if not self._want:
                return
            take = rows[: self._want - self._count]
            self._sum = self._sum + take.sum(axis=0)
            self._count += len(take)
            if self._count >= self._want:
                self.offset = self._sum / self._count
                self._want = 0
                self._done.set()
