"""The fused drain (one struct call, counts scaled into the decimator) against the eighth
session's path, bit for bit: the same averages, the same loss/reorder/duplicate counts,
the same status words and counters, over seeded streams through a real UDP socket.

The old path is kept here as it was (decode_batch, SequenceTracker.update on the arrays,
the OR of the status array, the open-buffer Decimator, the node's fault filter and tare
offset) and fed the same records in the same order as the receiver's drains. The new path
is the node's own: the receiver's batches go through netft_node.routing.BatchRouter (both
routes, the faulty records' drop, the tare offset) as NetFTNode.on_raw_batch hands them on;
only the sink that publishes is this test's.
"""

import socket

import numpy as np
import pytest
from rdt_stream import CAL

from netft_node import rdt
from netft_node.calibration import Calibration
from netft_node.receiver import NetFTReceiver
from netft_node.routing import BatchRouter

_ERROR_BITS = 0xFFFFFFFF & ~rdt.STATUS_WARNING_MASK     # as netft_node.node
_NO_ROWS = np.empty((0, 6))


class OldDecimator:
    """netft_node.receiver.Decimator as of main 33eb80b (open (factor, 6) buffer)."""

    def __init__(self, factor: int) -> None:
        self.factor = factor
        self._open = np.empty((factor, 6))
        self._count = 0

    def clear(self) -> None:
        self._count = 0

    def push(self, rows: np.ndarray) -> np.ndarray:
        f = self.factor
        if f == 1:
            return rows
        have, n = self._count, len(rows)
        if n == f and not have:
            out = rows.sum(axis=0, keepdims=True)
            out /= f
            return out
        if have + n < f:
            self._open[have:have + n] = rows
            self._count = have + n
            return _NO_ROWS
        head = f - have
        more = (n - head) // f
        used = head + more * f
        out = np.empty((1 + more, 6))
        self._open[have:] = rows[:head]
        self._open.sum(axis=0, out=out[0])
        if more:
            rows[head:used].reshape(more, f, 6).sum(axis=1, out=out[1:])
        out /= f
        self._count = n - used
        self._open[:self._count] = rows[used:]
        return out


class OldPath:
    """The old drain's decode and bookkeeping, then the old node's values."""

    def __init__(self, factor: int, scale: np.ndarray, offset: np.ndarray,
                 publish_faulty: bool) -> None:
        self.scale, self.offset, self.publish_faulty = scale, offset, publish_faulty
        self.tracker = rdt.SequenceTracker()
        self.decimator = OldDecimator(factor)
        self.records = self.last_status = self.worst_status = self.dropped_faulty = 0
        self.out: list[np.ndarray] = []

    def drain(self, data: bytes, n: int) -> None:
        wrench, status, seq = rdt.decode_batch(data, n, self.scale)
        self.tracker.update(seq)
        worst = int(np.bitwise_or.reduce(status))
        self.records += n
        self.last_status = int(status[-1])
        self.worst_status |= worst
        if worst & _ERROR_BITS and not self.publish_faulty:
            keep = (status & _ERROR_BITS) == 0
            self.dropped_faulty += int(len(keep) - keep.sum())
            wrench = wrench[keep]
            if not len(wrench):
                return
        averaged = self.decimator.push(wrench)
        if len(averaged):
            self.out.append(averaged - self.offset)


class Collected:
    """The router's sink: the rows it would publish, in order, and the faulty reports."""

    def __init__(self) -> None:
        self.out: list[np.ndarray] = []
        self.faulty_reports = 0

    def publish_wrench(self, rows, stamp_ns, factor, arrival_ns) -> None:
        self.out.append(np.array(rows))

    def publish_filtered(self, rows, stamp_ns, factor) -> None:
        raise AssertionError("no Kalman filter here")

    def report_faulty(self, status) -> None:
        self.faulty_reports += 1

    def start_tare_taken(self, offset) -> None:
        raise AssertionError("no tare asked for")


class Counted(BatchRouter):
    """The node's router, counting the batches the receiver hands it (and the receiver's
    other calls, which the node keeps for itself, as no-ops)."""

    raw_batches = 0

    def on_raw_batch(self, batch) -> None:
        self.raw_batches += 1
        super().on_raw_batch(batch)

    def on_stale(self, silence: float) -> None: ...

    def on_fresh(self) -> None: ...

    def on_calibration(self, calibration, error) -> None: ...


def _stream(rng: np.random.Generator, count: int, first: int):
    """Sequence numbers with gaps, reordered pairs, duplicates and the 32-bit wrap; status
    words mostly clean, some warnings, some errors; counts over the whole int32 range."""
    seq, s = [], first
    while len(seq) < count:
        r = rng.random()
        if r < 0.03:
            s += int(rng.integers(2, 40))                 # a gap
        if r > 0.97 and seq:
            seq.append(seq[-1])                          # a duplicate
        seq.append(s & 0xFFFFFFFF)
        s += 1
        if 0.5 < r < 0.52 and len(seq) >= 2:
            seq[-1], seq[-2] = seq[-2], seq[-1]          # reordered
    seq = np.array(seq[:count], dtype=np.int64)
    status = np.zeros(count, dtype=np.int64)
    faulty = rng.random(count)
    status[faulty < 0.02] = rdt.STATUS_ERROR_SUMMARY | rdt.STATUS_SATURATION
    status[(faulty >= 0.02) & (faulty < 0.04)] = rdt.STATUS_MONITOR_LATCHED
    counts = rng.integers(-2_000_000, 2_000_000, size=(count, 6))
    counts[rng.random(count) < 0.01] = rdt.INT32_MIN
    counts[rng.random(count) < 0.01] = rdt.INT32_MAX
    return rdt.encode_records(seq, seq, status, counts)


@pytest.mark.parametrize(("factor", "calibration", "publish_faulty", "seed"), [
    (14, CAL, False, 1),
    (14, Calibration(1_000_000 / 7.3, 1_000_000 / 0.91), False, 2),
    (2, Calibration(816.7, 2340.3), False, 3),
    (5, Calibration(816.7, 2340.3), True, 4),
    (1, CAL, False, 5),
])
def test_the_fused_drain_is_the_old_path_bit_for_bit(factor, calibration, publish_faulty,
                                                     seed):
    rng = np.random.default_rng(seed)
    scale = calibration.scale()
    offset = rng.normal(size=6)
    old = OldPath(factor, scale, offset, publish_faulty)
    sink = Collected()
    new = Counted(sink, publish_faulty)
    new.configure(factor, None)
    new.tare.offset = offset     # what a taken tare leaves (the fused route subtracts it)
    sensor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sensor.bind(("127.0.0.1", 0))
    r = NetFTReceiver("127.0.0.1", sensor.getsockname()[1], lambda: calibration, new)
    try:
        r._scale = scale         # what the thread's calibration sets; drains driven here
        target = r.sock.getsockname()
        data = _stream(rng, 6000, first=int(rng.choice([1, 0xFFFFFFFF - 2000])))
        pos, pending = 0, b""
        while pos < len(data):
            # A drain of 0..40 datagrams of 1..3 records (buffered mode), sometimes a bad
            # one (not a whole record), sometimes held for more records (the lead wait).
            for _ in range(int(rng.integers(0, 41))):
                size = rdt.RECORD_SIZE * int(rng.choice([1, 1, 1, 2, 3]))
                chunk, pos = data[pos:pos + size], pos + size
                if not chunk:
                    break
                sensor.sendto(chunk, target)
                pending += chunk
                if rng.random() < 0.02:
                    sensor.sendto(b"\x00" * 20, target)
            r._hold_for = int(rng.integers(0, 30)) if rng.random() < 0.2 else 0
            r._drain(0.0)
            if r._held or not pending:
                continue              # held (undecoded) or nothing: nothing delivered yet
            old.drain(pending, len(pending) // rdt.RECORD_SIZE)
            pending = b""
            if rng.random() < 0.01:   # stale: both drop the open average (the node's on_stale)
                old.decimator.clear()
                new.clear()
        r._hold_for = 0
        r._drain(0.0)
        if pending:
            old.drain(pending, len(pending) // rdt.RECORD_SIZE)
    finally:
        r.stop()
        sensor.close()
    assert new.raw_batches > 100
    assert len(sink.out) == len(old.out) > 0
    for got, want in zip(sink.out, old.out, strict=True):
        np.testing.assert_array_equal(got, want)
    s, t = r.stats(), old.tracker
    assert (s.lost, s.reordered, s.duplicated) == (t.lost, t.reordered, t.duplicated)
    assert t.lost > 0 and t.reordered > 0 and t.duplicated > 0
    assert s.records == old.records == 6000
    assert (s.last_status, r.reset_worst_status()) == (old.last_status, old.worst_status)
    assert new.dropped_faulty == old.dropped_faulty
    assert (sink.faulty_reports > 0) == (old.dropped_faulty > 0)
    assert new.published == sum(len(rows) for rows in sink.out)
    assert s.bad_datagrams > 0 and s.records == r._tracker.received
