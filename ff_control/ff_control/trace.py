"""Optional traces of the force-feedback loop's increments and samples, for benchmarks.

Off by default. With the environment variable ``FF_CONTROL_TRACE`` set to a file path, the
control node appends one line per increment it sends to /kawasaki/move::

    <monotonic ns at send> <stamp ns of the newest wrench sample averaged> <kind> \
        <sample in ns> <woke ns> <computed ns> <returned ns> <timed out> <allowed ns>

the last six (monotonic ns; 0 where not known) split the control decision into stages:
the newest sample handed to the goal runner (:meth:`GoalRunner.on_sample`, after the
average took it), the goal thread's wake-up that started the cycle, the increment computed
(the loop's step: law, clamps, the joints check), the send called (the first column) and
returned (``send_goal_async``), and whether that wake-up was a timeout (1: the cycle came
due by time, 0: an event: a sample or a move's end), and when the cycle could first start
(streaming: its period passed and the queue had room; a sample older than that waited for
the loop's pacing or the controller's queue, not for the PC). The line is written after the
send returns, so writing it adds nothing to the traced cycle.

The stamp is the /netft/wrench header stamp (system clock, set by netft_node when it read
the record), so ``ff_tools.bench.latency`` can measure from the record's arrival at
the Net F/T node to the move packet's arrival at the simulated D71 (its wire log, monotonic
time). When the variable is unset the node holds ``None`` and the loop does one ``is None``
test per increment.

With ``FF_CONTROL_SAMPLE_TRACE`` set to a file path, the sensing node appends one line per
wrench sample it takes::

    <monotonic ns at the callback's start> <stamp ns of the sample> <callback time ns>

from which the sample-stall benchmark reads gaps in ff_control's own sample path (arrival
gaps where the stamps have none) and the cost of each callback.
"""

from __future__ import annotations

import contextlib
import gc
import os
import threading
import time

ENV = "FF_CONTROL_TRACE"
SAMPLE_ENV = "FF_CONTROL_SAMPLE_TRACE"
SAMPLE_BLOCK = 256      # sample rows formatted and written at a time (~0.5 s at 500 Hz)


class IncrementTrace:
    """Line-buffered append-only trace file (one line per increment, from any thread)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._file = open(path, "a", buffering=1, encoding="ascii")  # noqa: SIM115

    def increment_sent(self, trigger_stamp_ns: int, kind: int, sent_ns: int | None = None,
                       stages: tuple[int, ...] = ()) -> None:
        """Record that an increment of ``kind`` (Move goal kind) was sent.

        Args:
            trigger_stamp_ns: header stamp [ns, system clock] of the newest wrench sample in
                the average the increment was computed from.
            kind: the Move goal kind (3 joints relative, 8 flange relative).
            sent_ns: when the send was called [monotonic ns] (None: now).
            stages: sample in, woke, computed, returned [monotonic ns], timed out (0/1),
                allowed [monotonic ns].
        """
        sent = time.monotonic_ns() if sent_ns is None else sent_ns
        extra = "".join(f" {int(v)}" for v in stages)
        line = f"{sent} {trigger_stamp_ns} {kind}{extra}\n"
        with self._lock:
            self._file.write(line)

    def close(self) -> None:
        with self._lock:
            self._file.close()


def from_env() -> IncrementTrace | None:
    """Return the trace named by ``FF_CONTROL_TRACE``, or None when it is unset or empty."""
    path = os.environ.get(ENV, "")
    return IncrementTrace(path) if path else None


class SampleTrace:
    """Buffered append-only trace of the sample callbacks (one thread: the executor's).

    A callback appends its three numbers to a list; the lines are formatted and written
    :data:`SAMPLE_BLOCK` rows at a time, so the benchmark that reads the trace measures less
    of its own cost in the 500 Hz path (a line formatted and written per sample was ~2 % of
    the executor thread's busy samples in py-spy). :meth:`close` writes what is left.
    """

    def __init__(self, path: str) -> None:
        self.path = path
        self._file = open(path, "a", buffering=1 << 16, encoding="ascii")  # noqa: SIM115
        self._rows: list[tuple[int, int, int]] = []

    def sample(self, start_ns: int, stamp_ns: int) -> None:
        """Record a callback that began at ``start_ns`` [monotonic ns] and ends now."""
        rows = self._rows
        rows.append((start_ns, stamp_ns, time.monotonic_ns() - start_ns))
        if len(rows) >= SAMPLE_BLOCK:
            self._write()

    def _write(self) -> None:
        rows, self._rows = self._rows, []
        self._file.write("".join(f"{a} {b} {c}\n" for a, b, c in rows))

    def close(self) -> None:
        if not self._file.closed:
            self._write()
        self._file.close()


def samples_from_env() -> SampleTrace | None:
    """Return the trace named by ``FF_CONTROL_SAMPLE_TRACE``, or None when it is unset."""
    path = os.environ.get(SAMPLE_ENV, "")
    return SampleTrace(path) if path else None


MOVE_ENV = "FF_CONTROL_MOVE_TRACE"


class MoveTrace:
    """Line-buffered trace of the Move result responses (one thread: the Move client's)::

        <goal id, hex> <result written by the server, DDS source stamp [ns, system clock]>
            <result taken here [ns, system clock]> <the call completed [monotonic ns]>
    """

    def __init__(self, path: str) -> None:
        self.path = path
        self._file = open(path, "a", buffering=1, encoding="ascii")  # noqa: SIM115

    def result(self, goal_id: bytes, source_ns: int, taken_ns: int) -> None:
        """Record a result written at ``source_ns`` and taken at ``taken_ns`` [ns, system
        clock], its call completed now."""
        self._file.write(f"{goal_id.hex()} {source_ns} {taken_ns} {time.monotonic_ns()}\n")

    def close(self) -> None:
        self._file.close()


def moves_from_env() -> MoveTrace | None:
    """Return the trace named by ``FF_CONTROL_MOVE_TRACE``, or None when it is unset."""
    path = os.environ.get(MOVE_ENV, "")
    return MoveTrace(path) if path else None


GC_ENV = "FF_CONTROL_GC_TRACE"


class GcTrace:
    """Every pass of Python's cyclic collector, from ``gc.callbacks`` (any thread)::

        <monotonic ns at the start> <duration ns> <generation> <objects collected>

    A pass holds the GIL: every Python thread of the process (the sample callback, the goal
    thread) waits for it, so a pass inside a cycle's stamps is a pause of that cycle.
    """

    def __init__(self, path: str) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._start = 0
        self._file = open(path, "a", buffering=1 << 16, encoding="ascii")  # noqa: SIM115
        gc.callbacks.append(self._on_gc)

    def _on_gc(self, phase: str, info: dict) -> None:
        now = time.monotonic_ns()
        if phase == "start":
            self._start = now
            return
        line = f"{self._start} {now - self._start} {info['generation']} {info['collected']}\n"
        with self._lock:
            if not self._file.closed:
                self._file.write(line)

    def close(self) -> None:
        with contextlib.suppress(ValueError):
            gc.callbacks.remove(self._on_gc)
        with self._lock:
            self._file.close()


def gc_from_env() -> GcTrace | None:
    """Return the collector trace named by ``FF_CONTROL_GC_TRACE``, or None when unset."""
    path = os.environ.get(GC_ENV, "")
    return GcTrace(path) if path else None
