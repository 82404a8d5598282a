"""The receiver core against the emulator (and a raw socket for malformed datagrams)."""

import socket
import threading
import time

import numpy as np
import pytest
from rdt_stream import CAL, WRENCH

from netft_node import rdt
from netft_node.errors import CalibrationError
from netft_node.receiver import (
    Decimator,
    NetFTReceiver,
    RecordRate,
    SoftwareTare,
    WakeMargin,
    sleep_for_records,
)
from support import wait_until


class Recorder:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.rows: list[np.ndarray] = []
        self.events: list[tuple[float, str]] = []
        self.calibrations: list[tuple[object, object]] = []

    def on_batch(self, batch) -> None:
        with self.lock:
            self.rows.append(batch.wrench.copy())

    def on_stale(self, silence: float) -> None:
        with self.lock:
            self.events.append((time.monotonic(), "stale"))

    def on_fresh(self) -> None:
        with self.lock:
            self.events.append((time.monotonic(), "fresh"))

    def on_calibration(self, calibration, error) -> None:
        with self.lock:
            self.calibrations.append((calibration, error))

    def count(self) -> int:
        with self.lock:
            return sum(len(r) for r in self.rows)

    def all_rows(self) -> np.ndarray:
        with self.lock:
            return np.concatenate(self.rows) if self.rows else np.empty((0, 6))


def make_receiver(port, listener, **kw):
    kw.setdefault("calibrate", lambda: CAL)
    return NetFTReceiver("127.0.0.1", port, kw.pop("calibrate"), listener, **kw)


def test_stream_in_si_and_stop_on_shutdown(emulator):
    rec = Recorder()
    r = make_receiver(emulator.port, rec)
    r.start()
    try:
        assert wait_until(lambda: rec.count() >= 200, 5.0)
        np.testing.assert_allclose(rec.all_rows(), np.tile(WRENCH, (rec.count(), 1)), atol=1e-9)
        s = r.stats()
        assert s.lost == 0 and s.duplicated == 0 and s.bad_datagrams == 0 and not s.stale
        assert s.stream_requests == 1 and s.calibration == CAL
        assert [e for _, e in rec.events] == ["fresh"]
    finally:
        r.stop()
    assert wait_until(lambda: emulator.stats()["client"] is None, 1.0)  # sent RDT stop


def test_buffered_mode(emulator):
    rec = Recorder()
    r = make_receiver(emulator.port, rec, buffered=True)
    r.start()
    try:
        assert wait_until(lambda: rec.count() >= 100, 5.0)
        s = r.stats()
        assert emulator.stats()["buffered"] and s.records >= 10 * (s.datagrams - 1)
    finally:
        r.stop()


def test_loss_and_reorder_counted(emulator):
    rec = Recorder()
    r = make_receiver(emulator.port, rec)
    emulator.faults.drop_every = 4
    r.start()
    try:
        assert wait_until(lambda: rec.count() >= 300, 5.0)
        emulator.faults.drop_every = 0
        emulator.faults.reorder_every = 9
        time.sleep(0.3)
        emulator.faults.reorder_every = 0
        time.sleep(0.1)
        s = r.stats()
        assert s.lost == emulator.stats()["records_dropped"] > 75
        assert s.reordered >= 20 and s.duplicated == 0
    finally:
        r.stop()


def test_stale_restart_with_backoff_and_recovery(emulator):
    rec = Recorder()
    r = make_receiver(emulator.port, rec, receive_timeout=0.1, restart_min=0.1, restart_max=0.4)
    r.start()
    try:
        assert wait_until(lambda: rec.count() >= 50, 5.0)
        emulator.faults.stop_sending = True
        t_stop = time.monotonic()
        assert wait_until(lambda: any(e == "stale" for _, e in rec.events), 1.0)
        t_stale = next(t for t, e in rec.events if e == "stale")
        assert t_stale - t_stop < 0.25
        time.sleep(1.5)
        n = r.stats().stream_requests
        assert 4 <= n <= 8, n  # re-requests at 0, 0.1, 0.2, 0.4, 0.4, ... s
        emulator.faults.stop_sending = False
        assert wait_until(lambda: rec.events[-1][1] == "fresh", 2.0)
        assert not r.stats().stale
    finally:
        r.stop()


def test_calibration_retried_until_it_works(emulator):
    rec = Recorder()
    calls = []

    def calibrate():
        calls.append(1)
        if len(calls) < 3:
            raise CalibrationError("netftapi2.xml is malformed: test")
        return CAL

    r = make_receiver(emulator.port, rec, calibrate=calibrate, restart_min=0.02)
    r.start()
    try:
        assert wait_until(lambda: rec.count() > 10, 5.0)
        assert [c is None for c, _ in rec.calibrations] == [True, True, False]
        assert "malformed" in rec.calibrations[0][1]
    finally:
        r.stop()


def test_malformed_datagrams_are_dropped_and_counted():
    sensor = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sensor.bind(("127.0.0.1", 0))
    sensor.settimeout(2.0)
    rec = Recorder()
    r = make_receiver(sensor.getsockname()[1], rec, receive_timeout=1.0)
    r.start()
    try:
        request, client = sensor.recvfrom(64)
        assert rdt.RdtRequest.unpack(request).command == rdt.Command.START_REALTIME
        good = rdt.RdtRecord(1, 1, 0, (1000000, 0, 0, 0, 0, 2000000)).pack()
        for bad in (b"\x01" * 10, good + b"\x00", b"\x00" * 1441, good * 41, b""):
            sensor.sendto(bad, client)
        sensor.sendto(good, client)
        assert wait_until(lambda: rec.count() == 1, 2.0)
        s = r.stats()
        assert s.bad_datagrams == 5 and s.records == 1
        assert "short" in s.last_bad or "oversized" in s.last_bad or "whole" in s.last_bad
        np.testing.assert_allclose(rec.all_rows()[0], [1, 0, 0, 0, 0, 2])
    finally:
        r.stop()
        sensor.close()


def test_nobody_at_the_sensor_port_is_stale_not_a_crash():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rec = Recorder()
    r = make_receiver(port, rec, receive_timeout=0.05, restart_min=0.05, restart_max=0.1)
    r.start()
    try:
        time.sleep(0.6)
        assert r.running
        s = r.stats()
        assert s.stale and s.records == 0 and s.stream_requests >= 3
        assert [e for _, e in rec.events] == ["stale"]
    finally:
        r.stop()


def test_decimator_averages_blocks():
    d = Decimator(3)
    rows = np.arange(6 * 7, dtype=float).reshape(7, 6)
    out = d.push(rows[:2])
    assert out.shape == (0, 6)
    out = d.push(rows[2:])
    np.testing.assert_allclose(out, [rows[0:3].mean(0), rows[3:6].mean(0)])
    d.clear()
    np.testing.assert_allclose(d.push(rows[:3]), [rows[:3].mean(0)])
    assert Decimator(1).push(rows) is rows
    with pytest.raises(ValueError):
        Decimator(0)


def test_software_tare():
    t = SoftwareTare()
    done = t.request(5)
    t.feed(np.ones((3, 6)))
    assert not done.is_set()
    t.feed(np.full((4, 6), 3.0))
    assert done.is_set()
    np.testing.assert_allclose(t.offset, (3 * 1 + 2 * 3) / 5)
    t.feed(np.zeros((2, 6)))  # no tare in progress: the offset stays
    np.testing.assert_allclose(t.offset, 1.8)
    t.request(10)
    t.cancel()
    t.feed(np.zeros((20, 6)))
    np.testing.assert_allclose(t.offset, 1.8)
    t.clear()
    np.testing.assert_allclose(t.offset, 0)


class WaitingRecorder(Recorder):
    """A listener that asks to be woken when 20 records (20 ms at 1 kHz) are due."""

    def records_wanted(self) -> int:
        return 20


def test_the_listener_sets_how_long_the_receiver_lets_records_queue(emulator):
    # Without records_wanted the receiver drains every batch_interval (1 ms): about one
    # record per batch at 1 kHz; with it, about 20 per batch (one wake-up per average).
    waiting, plain = WaitingRecorder(), Recorder()
    batches = {}
    for name, listener in (("waiting", waiting), ("plain", plain)):
        r = make_receiver(emulator.port, listener)
        r.record_rate = 1000.0
        r.start()
        try:
            assert wait_until(lambda lst=listener: lst.count() >= 600, 10.0)
        finally:
            r.stop()
        with listener.lock:
            batches[name] = [len(b) for b in listener.rows[1:]]    # the first: a start-up
    assert np.mean(batches["waiting"]) >= 10.0, batches["waiting"][:20]
    assert np.mean(batches["plain"]) < np.mean(batches["waiting"]) / 2


def test_record_rate_over_about_the_last_second_of_drains():
    # Marked at most every 0.1 s (one comparison a drain in between): the records since
    # the oldest of the last 11 marks over the time since it, 1.0 .. 1.1 s back.
    rng = np.random.default_rng(3)
    rate, t, total, marks = RecordRate(), 0.0, 0, []
    got = None
    for _ in range(3000):
        t += float(rng.uniform(0.0005, 0.004))
        total += int(rng.integers(0, 9))
        if t < rate.next_mark:
            continue
        assert not marks or t - marks[-1][0] >= 0.1
        marks.append((t, total))
        got = rate.mark(t, total)
        t0, r0 = marks[max(0, len(marks) - 11)]
        if len(marks) > 11:
            assert 1.0 <= t - t0 <= 1.1 + 10 * 0.004
        assert got == ((total - r0) / (t - t0) if t > t0 else 0.0)
    assert got == pytest.approx(total / t, rel=0.05)
    assert RecordRate().mark(5.0, 100) == 0.0              # one mark spans no time
    with pytest.raises(ValueError):
        RecordRate(marks=1)


def test_decimator_says_how_many_rows_complete_the_next_average():
    d = Decimator(5)
    assert d.missing == 5
    d.push(np.ones((7, 6)))
    assert d.missing == 3
    d.push(np.ones((3, 6)))
    assert d.missing == 5
    d.push(np.ones((1, 6)))
    d.clear()
    assert d.missing == 5 and Decimator(1).missing == 1


def test_decimator_equals_the_mean_of_consecutive_blocks_over_any_batching():
    # Against the plain formula: every block of `factor` consecutive rows of the stream,
    # averaged, whatever the batch boundaries (empty, shorter, longer than a block).
    rng = np.random.default_rng(9)
    for factor in (1, 2, 3, 14, 50):
        stream = rng.normal(size=(40 * factor + 7, 6)) * 100
        d = Decimator(factor)
        got, pos = [], 0
        while pos < len(stream):
            k = int(rng.choice([0, 1, factor - 1 or 1, factor, factor + 1, 3 * factor + 2]))
            got.append(d.push(stream[pos:pos + k]))
            pos += k
        whole = len(stream) // factor * factor
        want = stream[:whole].reshape(-1, factor, 6).mean(axis=1)
        np.testing.assert_allclose(np.concatenate(got), want, rtol=1e-12, atol=1e-12)
        assert d.missing == factor - (len(stream) - whole)


def test_a_batch_of_exactly_one_average_is_bit_for_bit_the_general_paths():
    # The receiver waits for whole averages, so most batches are one block on an empty
    # average (a shortcut): the same numbers, to the bit, as through the open buffer.
    rng = np.random.default_rng(11)
    for factor in (2, 14):
        for _ in range(50):
            rows = rng.normal(size=(factor, 6)) * 100
            fast = Decimator(factor).push(rows.copy())
            general = Decimator(factor)
            general.push(rows[:1].copy())
            np.testing.assert_array_equal(fast, general.push(rows[1:].copy()))


def test_decimator_clear_drops_the_open_average():
    d = Decimator(4)
    d.push(np.full((3, 6), 100.0))
    d.clear()
    out = d.push(np.ones((4, 6)))
    np.testing.assert_array_equal(out, np.ones((1, 6)))


def test_wake_margin_settles_where_one_wake_in_ten_is_early():
    # Lateness of the wanted record beyond its nominal time, in records: bursts of up to
    # 4 records (an emulator waking every 0.5 ms at 7 kHz).
    rng = np.random.default_rng(21)
    m = WakeMargin()
    early = []
    for _ in range(20000):
        lateness = float(rng.uniform(0.0, 3.5))
        is_early = lateness > m.records
        m.observe(is_early, 7000.0)
        early.append(is_early)
    share = np.mean(early[5000:])
    assert 0.05 < share < 0.15, share
    assert 2.8 < m.records < 3.5, m.records      # near the 90th percentile (3.15)


def test_wake_margin_stays_within_floor_and_ceiling():
    m = WakeMargin()                               # 0.2 records .. 1 ms
    for _ in range(1000):
        m.observe(False, 7000.0)
    assert m.records == 0.2
    for _ in range(1000):
        m.observe(True, 7000.0)
    assert m.records == pytest.approx(7.0)        # 1 ms of records at 7 kHz
    for _ in range(1000):
        m.observe(True, 100.0)
    assert m.records == 0.2                        # 1 ms is less than a record at 100 Hz
    with pytest.raises(ValueError):
        WakeMargin(share_on_time=1.0)
    fixed = WakeMargin(ceiling_s=0.0)                # wake_margin_max 0: the floor only
    for _ in range(100):
        fixed.observe(True, 7000.0)
    assert fixed.records == 0.2


def test_kernel_arrival_time_of_the_last_datagram():
    from netft_node.receiver import last_arrival_ns

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        rx.bind(("127.0.0.1", 0))
        assert last_arrival_ns(rx) == 0            # nothing read yet (this turns it on)
        before = time.time_ns()
        tx.sendto(b"b", rx.getsockname())
        tx.sendto(b"c", rx.getsockname())
        rx.recv(16)
        first = last_arrival_ns(rx)
        time.sleep(0.01)
        rx.recv(16)
        second = last_arrival_ns(rx)
        after = time.time_ns()
    assert before <= first <= second <= after


def test_receiver_stamps_batches_with_arrival_times_when_asked(emulator):
    class Stamps(Recorder):
        def __init__(self) -> None:
            super().__init__()
            self.arrivals: list[tuple[int, float]] = []

        def on_batch(self, batch) -> None:
            super().on_batch(batch)
            with self.lock:
                self.arrivals.append((batch.arrival_ns, time.time_ns()))

    for on in (False, True):
        rec = Stamps()
        r = make_receiver(emulator.port, rec)
        r.stamp_arrivals = on
        r.start()
        try:
            assert wait_until(lambda rec=rec: rec.count() >= 50, 5.0)
        finally:
            r.stop()
        stamped = [(a, t) for a, t in rec.arrivals[1:] if a]
        if on:
            assert len(stamped) == len(rec.arrivals) - 1
            assert all(a <= t for a, t in stamped)     # arrived before it was handed over
        else:
            assert not stamped


def test_publish_trace_round_trip(tmp_path, monkeypatch):
    from netft_node import trace

    monkeypatch.delenv(trace.ENV, raising=False)
    assert trace.from_env() is None
    path = tmp_path / "netft.trace"
    monkeypatch.setenv(trace.ENV, str(path))
    t = trace.from_env()
    t.published(1, 2, 3)
    t.published(0, 5, 6)
    t.close()
    with open(path, "a") as fh:
        fh.write("7 8")                                 # a torn last line
    assert trace.read(path) == [(1, 2, 3), (0, 5, 6)]


def test_the_sleep_for_records_counts_from_the_last_records_arrival():
    # 2 records + 0.2 margin at 1 kHz: due 2.2 ms after the last record read arrived.
    assert sleep_for_records(2, 0.2, 1000.0, 0.0004, 0.0007, 0.025) == pytest.approx(0.0015)
    # A wake-up 0.9 ms late does not push the next one later: the arrival is the reference.
    assert sleep_for_records(2, 0.2, 1000.0, 0.0001, 0.0009, 0.025) == pytest.approx(0.0013)
    # Already due (a long read or a late wake-up): read at once.
    assert sleep_for_records(2, 0.2, 1000.0, 0.0, 0.003, 0.025) < 0
    # No kernel stamp, or an age outside 0..longest (a clock step): from the wake-up.
    for age in (None, -0.5, 0.03):
        assert sleep_for_records(2, 0.2, 1000.0, 0.0004, age, 0.025) == pytest.approx(0.0018)
    # Never longer than `longest`.
    assert sleep_for_records(500, 0.2, 1000.0, 0.0, 0.001, 0.025) == 0.025
    assert sleep_for_records(500, 0.2, 1000.0, 0.005, None, 0.025) == pytest.approx(0.02)


def test_the_receiver_anchors_its_sleep_on_kernel_arrival_stamps(emulator):
    # The arrival stamps the sleep is timed from are real (SIOCGSTAMPNS on the socket):
    # each drain's is at or before the read, and recent.
    stamps = []

    class Stamped(WaitingRecorder):
        def on_batch(self, batch) -> None:
            super().on_batch(batch)
            stamps.append((r._arrival_ns, time.time_ns()))

    listener = Stamped()
    r = make_receiver(emulator.port, listener)
    r.record_rate = 1000.0
    r.start()
    try:
        assert wait_until(lambda: listener.count() >= 200, 10.0)
    finally:
        r.stop()
    assert r.anchor_wakes and len(stamps) > 3
    assert all(0 < arrival <= now for arrival, now in stamps[1:]), stamps[:5]
    assert all(now - arrival < 5_000_000_000 for arrival, now in stamps[1:])
