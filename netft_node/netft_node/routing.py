"""What the node makes of the receiver's batches (no rclpy): the two routes to the wrench
topics, the faulty records' drop, the tare and the Kalman filter.

:class:`BatchRouter` is the node's part of the receiver thread's work; the node gives it a
:class:`RouterSink` that publishes (ROS) and a clock for the stamps, and keeps the rest
here, so that a test drives the node's own routing without a ROS context
(tests/netft_node/test_fused_parity.py).

The usual drain takes the fused route: its averages summed straight from the records' ints
(:meth:`~netft_node.averaging.Decimator.push_counts`), no array. Records to drop (an error
status, unless ``publish_faulty``), to filter (Kalman) or to tare take the array route
(:meth:`BatchRouter.on_batch` on the decoded batch).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Protocol

import numpy as np

from netft_node import rdt
from netft_node.averaging import Decimator, SoftwareTare
from netft_node.batches import RawBatch, WrenchBatch
from netft_node.kalman import WrenchKalman

# Status bits that keep a record off the topics: all but the warnings (rdt.Severity.ERROR).
ERROR_BITS = 0xFFFFFFFF & ~rdt.STATUS_WARNING_MASK


class RouterSink(Protocol):
    """What :class:`BatchRouter` hands on (the node: DDS, its log and diagnostics); called
    in the receiver thread."""

    def publish_wrench(self, rows: list[list[float]], stamp_ns: int, factor: int,
                       arrival_ns: int) -> None:
        """Publish tared averages of ``factor`` records (N, N·m in ft_sensor), the newest
        stamped ``stamp_ns``; ``arrival_ns``: the batch's kernel arrival time (or 0)."""
        ...

    def publish_filtered(self, rows: list[list[float]], stamp_ns: int, factor: int) -> None:
        """Publish tared Kalman-filtered rows, one every ``factor`` records."""
        ...

    def report_faulty(self, status: int) -> None:
        """Records with error bits were not published; ``status``: the last one's word."""
        ...

    def start_tare_taken(self, offset: np.ndarray) -> None:
        """The tare asked for at start (:meth:`BatchRouter.tare_on_start`) is taken:
        ``offset`` (6,) [N, N·m] is subtracted from now on."""
        ...


class BatchRouter:
    """The receiver's batches to the sink's wrench topics (see the module docstring).

    The decimator and the Kalman filter are replaced or cleared by the owner
    (:meth:`configure`, :meth:`clear`) from the receiver thread, which also runs the routes:
    their state needs no lock. ``lock`` guards what the owner's other threads read or set:
    ``dropped_faulty`` and the Kalman reset (:meth:`reset_kalman_next`).

    Args:
        sink: publishes.
        publish_faulty: publish records with error bits too.
        stamp_ns: the stamp of the rows published from the batch at hand [ns, ROS time];
            ``time.time_ns`` itself when ROS time is the system clock (one C call a batch).
    """

    def __init__(self, sink: RouterSink, publish_faulty: bool,
                 stamp_ns: Callable[[], int] = time.time_ns) -> None:
        self._sink = sink
        self._stamp_ns = stamp_ns
        self.publish_faulty = publish_faulty
        self.lock = threading.Lock()
        self.decimator = Decimator(1)
        self.kalman: WrenchKalman | None = None
        self.tare = SoftwareTare()
        self._phase = 0               # records since the last filtered row, modulo factor
        self._reset_kalman = False
        self._start_tare: threading.Event | None = None
        self._start_tare_announced = False
        self._offset = self._offset_values = None   # the tare offset, and as floats
        self.published = 0            # averages published (written by the routes only)
        self.published_filtered = 0   # filtered rows published (the same)
        self.dropped_faulty = 0       # records not published for their status (lock)

    # --- the owner's controls -----------------------------------------------------------
    def configure(self, factor: int, kalman: WrenchKalman | None) -> None:
        """Average ``factor`` records a row (a new, empty decimator) and filter with
        ``kalman`` (None: no filter)."""
        self.decimator = Decimator(factor)
        self.kalman = kalman

    def clear(self) -> None:
        """Stale data: drop the open average and restart the filter (never mix old and new
        records)."""
        self.decimator.clear()
        self._phase = 0
        if self.kalman is not None:
            self.kalman.reset()

    def reset_kalman_next(self) -> None:
        """Restart the filter at the next batch, in the thread that runs it (the output
        jumps: a hardware bias)."""
        with self.lock:
            self._reset_kalman = True

    def tare_on_start(self, samples: int) -> bool:
        """Ask for the tare of ``bias_on_start`` over ``samples`` records unless it was
        taken (again if staleness cut it short); True when asked. Once taken, the sink's
        :meth:`RouterSink.start_tare_taken` is told."""
        start_tare = self._start_tare
        if start_tare is not None and start_tare.is_set():
            return False
        self._start_tare = self.tare.request(samples)
        return True

    def records_wanted(self) -> int:
        """Records still needed to complete the next published average (the receiver
        sleeps until they are due); 0 (no preference) when every record is published."""
        decimator = self.decimator      # an atomic read: no lock on this path
        return decimator.missing if decimator.factor > 1 else 0

    # --- the routes (receiver thread) ----------------------------------------------------
    def on_raw_batch(self, batch: RawBatch) -> None:
        """Route one drain: the fused route, or the array route when records are to be
        dropped, filtered or tared."""
        if ((batch.status_or & ERROR_BITS and not self.publish_faulty)
                or self.kalman is not None or self.tare.active
                or (self._start_tare is not None and not self._start_tare_announced)):
            self.on_batch(batch.decoded())   # records to drop, filter or tare: arrays
            return
        # The usual drain: the averages summed from the records' ints, no array.
        stamp_ns = self._stamp_ns()
        decimator = self.decimator
        averages = decimator.push_counts(batch.ints, batch.scale)
        if averages:
            offset = self.tare.offset
            if offset is not self._offset:
                self._offset, self._offset_values = offset, offset.tolist()
            values = self._offset_values
            self._sink.publish_wrench([[a - o for a, o in zip(row, values, strict=True)]
                                       for row in averages],
                                      stamp_ns, decimator.factor, batch.arrival_ns)
            self.published += len(averages)

    def on_batch(self, batch: WrenchBatch) -> None:
        """The array route: drop faulty records, feed a tare, average, filter, publish."""
        wrench, status = batch.wrench, batch.status
        if batch.status_or & ERROR_BITS and not self.publish_faulty:
            keep = (status & ERROR_BITS) == 0
            with self.lock:
                self.dropped_faulty += int(len(keep) - keep.sum())
            self._sink.report_faulty(int(status[~keep][-1]))
            wrench = wrench[keep]
            if not len(wrench):
                return
        self.tare.feed(wrench)
        start_tare = self._start_tare
        if start_tare is not None and start_tare.is_set() and not self._start_tare_announced:
            self._start_tare_announced = True
            self._sink.start_tare_taken(self.tare.offset)
        offset = self.tare.offset
        # Attribute reads are atomic: the lock only for the read-and-clear of the flag.
        decimator, kalman = self.decimator, self.kalman
        if self._reset_kalman:
            with self.lock:
                reset_kalman, self._reset_kalman = self._reset_kalman, False
            if reset_kalman and kalman is not None:
                kalman.reset()  # here, in the thread that runs the filter
        stamp_ns = self._stamp_ns()
        averaged = decimator.push(wrench)
        if len(averaged):
            self._sink.publish_wrench((averaged - offset).tolist(), stamp_ns,
                                      decimator.factor, batch.arrival_ns)
            self.published += len(averaged)
        if kalman is not None:
            filtered = kalman.filter(wrench)
            n = decimator.factor
            picks = np.flatnonzero((self._phase + np.arange(1, len(wrench) + 1)) % n == 0)
            self._phase = (self._phase + len(wrench)) % n
            if len(picks):
                self._sink.publish_filtered((filtered[picks] - offset).tolist(), stamp_ns, n)
                self.published_filtered += len(picks)
