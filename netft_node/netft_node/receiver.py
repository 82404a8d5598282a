"""The Net F/T client core (no rclpy): the receiver thread.

:class:`NetFTReceiver` owns a connected, non-blocking UDP socket with a large receive
buffer. Its thread obtains the calibration (retrying with back-off), requests an endless
stream, and then drains every datagram waiting in the socket into one preallocated buffer
(a ``recvmmsg``-style loop of ``recv_into``), reads all records' fields as ints in one
``struct`` call (sequence tracking and the status OR on them) and hands the batch to a
:class:`~netft_node.batches.ReceiverListener`: as a :class:`~netft_node.batches.RawBatch`
to one with ``on_raw_batch`` (the node: its averages summed straight from the ints by
:meth:`netft_node.averaging.Decimator.push_counts`, no array on the usual drain), else
decoded with numpy in N and N·m (:class:`~netft_node.batches.WrenchBatch`). When no
record arrives for ``receive_timeout`` (steady clock)
the data is stale: the listener is told and the stream is requested again with a doubling
back-off until records flow again. How long it sleeps between drains is
:mod:`netft_node.wakeups`'s.

The names that lived here before the module was split (the batches, the wake-up trackers,
``Decimator``, ``SoftwareTare``) are imported from here still.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import logging
import operator
import select
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import reduce

import numpy as np

from netft_node import rdt
from netft_node.averaging import Decimator, SoftwareTare
from netft_node.batches import RawBatch, ReceiverListener, WrenchBatch
from netft_node.calibration import Calibration
from netft_node.errors import CalibrationError, NetFTError, RdtProtocolError
from netft_node.wakeups import (
    Lateness,
    RecordRate,
    RecordSchedule,
    WakeMargin,
    late_sleep,
    sleep_before_record,
    sleep_for_records,
)

__all__ = [
    "DEFAULT_RCVBUF", "Decimator", "Lateness", "NetFTReceiver", "RawBatch", "ReceiverListener",
    "ReceiverStats", "RecordRate", "RecordSchedule", "SoftwareTare", "WakeMargin",
    "WrenchBatch", "last_arrival_ns", "late_sleep", "sleep_before_record",
    "sleep_for_records",
]

_log = logging.getLogger(__name__)

DEFAULT_RCVBUF = 4 * 1024 * 1024  # [bytes] asked for; the kernel caps it (rmem_max)
_PR_SET_NAME = 15   # prctl option (linux/prctl.h)
_SIOCGSTAMPNS = 0x8907  # ioctl: receive time of the last datagram read (linux/sockios.h)
_SHORT_SLEEP = 0.01  # [s] batching sleeps up to this use time.sleep, longer ones the stop Event
_STAMP = struct.Struct("@qq")  # struct timespec


def last_arrival_ns(sock: socket.socket) -> int:
    """Kernel receive time of the last datagram read from ``sock`` [ns, system clock].

    ``SIOCGSTAMPNS`` (socket(7)); its first use turns the socket's time stamping on, so
    datagrams before it have none. Returns 0 when there is none or the ioctl is refused.
    """
    try:
        sec, nsec = _STAMP.unpack(fcntl.ioctl(sock.fileno(), _SIOCGSTAMPNS, _NO_STAMP))
    except OSError:
        return 0
    return sec * 1_000_000_000 + nsec


_NO_STAMP = bytes(_STAMP.size)


def _name_os_thread(name: str) -> None:
    """Give the calling thread its kernel name (``top -H``, /proc/<pid>/task/*/comm).

    Per-thread CPU figures then say which thread is the receiver. Linux only; elsewhere,
    or if libc refuses, the thread keeps the process' name.
    """
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)
    except (OSError, AttributeError):
        pass


@dataclass
class ReceiverStats:
    """The receiver's counters and state, as :meth:`NetFTReceiver.stats` copies them.

    Counts since the receiver was made: datagrams, records, bad_datagrams,
    stream_requests, refused, the wake-up counts, and from the sequence tracker lost,
    reordered, duplicated (``lost`` goes down again when a late record fills its gap).
    State as last seen: stale, last_status, last_bad (the last bad datagram's error),
    rate [Hz] (records over about the last second), calibration, calibration_error.
    worst_status: the OR of the status words since the last
    :meth:`NetFTReceiver.reset_worst_status`. ``extra`` is not used by the receiver (and
    not copied: a copy shares the dict).
    """

    datagrams: int = 0
    records: int = 0
    bad_datagrams: int = 0
    lost: int = 0
    reordered: int = 0
    duplicated: int = 0
    stream_requests: int = 0
    refused: int = 0
    stale: bool = True
    due_wakes: int = 0      # wake-ups after a sleep for the listener's records (all kinds)
    early_wakes: int = 0    # of them: unplanned, fewer records than waited for (margin low)
    lead_wakes: int = 0     # of them: planned ahead of the record (wake_lead), not early
    late_sleeps: int = 0    # after a lead wake-up, slept for a late record instead of polls
    last_status: int = 0
    worst_status: int = 0
    last_bad: str = ""
    rate: float = 0.0
    calibration: Calibration | None = None
    calibration_error: str = ""
    extra: dict = field(default_factory=dict)


class NetFTReceiver:
    """RDT client with its own receiver thread.

    Args:
        host: sensor address.
        port: RDT port (49152).
        calibrate: returns the :class:`Calibration` (e.g. reads netftapi2.xml); called in
            the thread, retried with back-off while it raises :class:`CalibrationError`.
        listener: receives batches and state changes, in the receiver thread.
        receive_timeout: silence after which data is stale [s].
        restart_min, restart_max: stream re-request back-off, doubling [s].
        buffered: request buffered (0x0003) instead of real-time (0x0002) streaming.
        batch_interval: least time between two drains [s]; bounds wake-ups at high rates
            (a listener's ``records_wanted`` replaces it, up to receive_timeout / 4).
        rcvbuf: SO_RCVBUF to ask for [bytes].
        clock: steady clock [s].
    """

    def __init__(self, host: str, port: int, calibrate: Callable[[], Calibration],
                 listener: ReceiverListener, receive_timeout: float = 0.1,
                 restart_min: float = 0.1, restart_max: float = 2.0, buffered: bool = False,
                 batch_interval: float = 0.001, rcvbuf: int = DEFAULT_RCVBUF,
                 max_batch_records: int = 8192,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if receive_timeout <= 0 or restart_min <= 0 or restart_max < restart_min:
            raise NetFTError(
                f"bad timing: receive_timeout {receive_timeout}, restart {restart_min}.."
                f"{restart_max} (need > 0 and min <= max)")
        self.host, self.port = host, port
        self._calibrate = calibrate
        self._listener = listener
        self.receive_timeout = receive_timeout
        self.restart_min, self.restart_max = restart_min, restart_max
        self.start_command = (rdt.Command.START_BUFFERED if buffered
                              else rdt.Command.START_REALTIME)
        self.batch_interval = batch_interval
        self._clock = clock
        self._tracker = rdt.SequenceTracker()
        self._stats = ReceiverStats()
        self._stats_lock = threading.Lock()
        self._stop = threading.Event()
        self._closed = False
        self._thread: threading.Thread | None = None
        self._buf = bytearray(max_batch_records * rdt.RECORD_SIZE + rdt.MAX_DATAGRAM_SIZE + 1)
        self._view = memoryview(self._buf)
        self._on_raw = getattr(listener, "on_raw_batch", None)
        self._records_wanted = getattr(listener, "records_wanted", None)
        self._scale: np.ndarray | None = None
        self.record_rate = 0.0      # [Hz] nominal; set by the owner once calibrated
        self.stamp_arrivals = False  # hand the kernel's arrival times on in each batch
        # Time the sleep for wanted records from the kernel's arrival time of the last
        # datagram read (one ioctl a drain), not from the wake-up that read it: a late
        # wake-up then does not delay the next one too (see :func:`sleep_for_records`).
        self.anchor_wakes = True
        self._arrival_ns = 0         # kernel arrival of the last datagram read [ns, system]
        self._last_sequence = 0      # rdt_sequence of the last record read
        self.margin = WakeMargin()
        # [s] > 0: wake this long before the record that completes the listener's next
        # output is due on the sensor's schedule (learnt from the arrival stamps) and wait
        # for it in poll, so it is read on arrival (one more wake-up per output); 0: sleep
        # until it is due plus the learnt margin (a late or bursty record then waits).
        self.wake_lead = 0.0
        self.schedule = RecordSchedule()
        # How late the record that completes an output comes against the schedule: woken
        # ahead of it with two or more records still missing (a late or bursty sender), the
        # receiver sleeps until that lateness (a quantile) past the record's due time
        # instead of ending a poll on each datagram before it.
        self.lateness = Lateness()
        self._hold_due_ns = 0        # when the record held for is due on the schedule [ns]
        # Woken ahead of a wanted record, the records read before it stay in the buffer
        # undecoded until it comes (one decode and one delivery per output, as without the
        # lead): bytes held, and the records the listener wanted when the wait began.
        self._held = 0
        self._hold_for = 0
        self._rate = RecordRate()
        self._bad_log_time = -1e9
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
            self.sock.bind(("127.0.0.1", 0) if host.startswith("127.") else ("0.0.0.0", 0))
            self.sock.connect((host, port))
        except OSError as err:
            self.sock.close()
            raise NetFTError(f"cannot open RDT socket to {host}:{port}: {err}") from err
        self.sock.setblocking(False)
        self.rcvbuf = self.sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)

    # --- control -------------------------------------------------------------------------
    def start(self) -> None:
        """Start the receiver thread (it calibrates, then requests the stream)."""
        if self._thread is not None:
            raise NetFTError("receiver already started")
        self._thread = threading.Thread(target=self._run, name="netft-receiver", daemon=True)
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        """Send RDT stop (0x0000), stop the thread and close the socket (idempotent)."""
        if self._closed:
            return
        self._stop.set()
        try:  # first: whatever interrupts the rest, the sensor has been told
            self.send(rdt.Command.STOP)
        except NetFTError as err:
            _log.warning("stop request not sent: %s", err)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
            # Again: the thread may have re-requested the stream meanwhile.
            with contextlib.suppress(NetFTError):
                self.send(rdt.Command.STOP)
        self._closed = True
        self.sock.close()

    def send(self, command: rdt.Command, sample_count: int = 0) -> None:
        """Send one RDT request (thread-safe).

        Raises:
            NetFTError: the socket refused it.
        """
        try:
            self.sock.send(rdt.RdtRequest(command, sample_count).pack())
        except OSError as err:
            raise NetFTError(f"RDT request 0x{command:04x} to {self.host}:{self.port} "
                             f"failed: {err}") from err

    def hardware_bias(self) -> None:
        """Ask the box to take its current reading as zero (RDT 0x0042)."""
        self.send(rdt.Command.SET_SOFTWARE_BIAS)

    def stats(self) -> ReceiverStats:
        """Return a copy of the counters (a new :class:`ReceiverStats`); any thread may call.

        Not one instant's: each field is a value it had during the call, but the receiver
        thread does not stop for the copy. It writes the per-drain counters (datagrams,
        bad_datagrams, refused, last_bad, records, last_status, rate, due_wakes,
        early_wakes, lead_wakes) without ``_stats_lock``, and lost, reordered and duplicated
        are read from the sequence tracker after the lock is released; a copy taken during
        a drain may hold that drain's datagrams but not yet its records, or a gap's loss and
        not yet the late record's reorder. The fields written under the lock (stale,
        stream_requests, calibration, calibration_error, worst_status, late_sleeps) are one
        consistent state. Good for diagnostics and tests that wait for a count; a figure
        that needs two counters of one drain is not in it.
        """
        with self._stats_lock:
            s = ReceiverStats(**{k: getattr(self._stats, k)
                                 for k in self._stats.__dataclass_fields__})
        s.lost, s.reordered = self._tracker.lost, self._tracker.reordered
        s.duplicated = self._tracker.duplicated
        return s

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # --- thread --------------------------------------------------------------------------
    def _run(self) -> None:
        _name_os_thread("netft-receiver")
        try:
            if self._calibrate_until_done():
                self._stream()
        except Exception:  # noqa: BLE001 - the thread must report, not vanish silently
            _log.exception("netft receiver thread failed")
            raise

    def _calibrate_until_done(self) -> bool:
        backoff = self.restart_min
        while not self._stop.is_set():
            try:
                cal = self._calibrate()
            except CalibrationError as err:
                with self._stats_lock:
                    self._stats.calibration_error = str(err)
                self._listener.on_calibration(None, str(err))
                self._stop.wait(backoff)
                backoff = min(2 * backoff, self.restart_max)
                continue
            self._scale = cal.scale()
            with self._stats_lock:
                self._stats.calibration, self._stats.calibration_error = cal, ""
            self._listener.on_calibration(cal, None)
            return True
        return False

    def _request_stream(self) -> None:
        if self._stop.is_set():
            return
        self._tracker.restart()
        self.schedule.reset()       # a new stream may number its records afresh
        try:
            self.send(self.start_command)
        except NetFTError as err:
            _log.warning("%s", err)
        with self._stats_lock:
            self._stats.stream_requests += 1

    def _stream(self) -> None:
        poller = select.poll()
        poller.register(self.sock, select.POLLIN)
        now = self._clock()
        self._request_stream()
        last_rx = now
        backoff = self.restart_min
        next_restart = now + self.receive_timeout
        stale = True  # until the first record
        announced_stale = False
        check = self.receive_timeout / 4
        slept = False   # a batching sleep just ended: read at once, without a poll first
        expected = 0    # records the listener waited for over that sleep
        planned_lead = False  # that sleep was planned to end ahead of them (wake_lead)
        while not self._stop.is_set():
            if slept:
                polled = False
            else:
                now = self._clock()
                wait = check if not stale else min(check, max(0.0, next_restart - now))
                polled = bool(poller.poll(wait * 1000.0))
            t_wake = self._clock()
            n = self._drain(t_wake) if slept or polled else 0
            early = bool(expected) and n < expected
            if expected:
                self._count_wake(early, planned_lead)
                expected = 0
            slept = False
            if n:
                last_rx = t_wake
                if stale:
                    stale, announced_stale = False, False
                    backoff = self.restart_min
                    with self._stats_lock:
                        self._stats.stale = False
                    self._listener.on_fresh()
            now = self._clock()
            silence = now - last_rx
            if silence > self.receive_timeout:
                self._held = self._hold_for = 0     # never mix old records into new output
                if not announced_stale:
                    stale, announced_stale = True, True
                    with self._stats_lock:
                        self._stats.stale = True
                    self._listener.on_stale(silence)
                    next_restart = now
                if now >= next_restart:
                    self._request_stream()
                    next_restart = now + backoff
                    backoff = min(2 * backoff, self.restart_max)
            elif self._held:
                # Woken ahead of the wanted record with the ones before it in hand: wait
                # for it in poll once it is near; far off (a sleep cut at `check`, a record
                # that completes only part of the output), sleep on, not a poll per datagram.
                rest = self._sleep_before(self._hold_for, check)
                if rest is not None and rest > self.wake_lead:   # never a sleep of a few µs
                    self._sleep(rest)
                    slept = True
                elif rest is not None and self._missing() >= 2:
                    # Near or past its due time and still two or more records short: the
                    # sender is late. The ones before the wanted record need no wake-up of
                    # their own; sleep until the wanted one's usual lateness past its due.
                    rest = late_sleep(self._hold_due_ns, time.time_ns(),
                                      self.lateness.seconds, check)
                    if rest > self.lateness.least_sleep:
                        with self._stats_lock:
                            self._stats.late_sleeps += 1
                        self._sleep(rest)
                        slept = True
            elif early:
                pass    # the wanted record is late: poll wakes at the next datagram, no margin
            elif (n or polled) and self.batch_interval > 0:
                # Let a few more datagrams queue up: fewer wake-ups, same records. Wait for
                # what the listener needs next (e.g. a whole average), at least the interval,
                # then read without polling (one wake-up per batch, not two). An empty read
                # after the sleep goes back to blocking in poll.
                wanted = self._wanted() if n and self._records_wanted is not None else 0
                if wanted and self.record_rate > 0:
                    expected = wanted
                    rest = self._sleep_before(wanted, check) if self.leads() else None
                    self._hold_for = wanted if rest is not None else 0
                    planned_lead = rest is not None
                    if rest is None:
                        age = (time.time_ns() - self._arrival_ns) * 1e-9 \
                            if self._arrival_ns else None
                        rest = sleep_for_records(wanted, self.margin.records,
                                                 self.record_rate, now - t_wake, age, check)
                else:
                    rest = self.batch_interval - (now - t_wake)
                self._sleep(rest)
                slept = True

    def _sleep(self, rest: float) -> None:
        if rest > _SHORT_SLEEP:
            self._stop.wait(rest)     # long: stop() must not wait for it
        elif rest > 0:
            time.sleep(rest)          # the usual case: cheaper than an Event

    def _drain(self, t_receive: float) -> int:
        """Read every waiting datagram; decode and deliver the valid ones. Return the
        records read.

        While the receiver waits for a record it woke ahead of (``_hold_for``), fewer
        records than that stay in the buffer, read but not decoded nor delivered, and are
        delivered with the one that completes them.
        """
        record, most = rdt.RECORD_SIZE, rdt.MAX_DATAGRAM_SIZE
        buf_end = len(self._buf) - (most + 1)
        view, sock = self._view, self.sock
        off = start = self._held
        datagrams = bad = refused = 0
        limit = most + 1
        last_bad = ""
        while off <= buf_end:
            try:
                size = sock.recv_into(view[off:], limit)
            except BlockingIOError:
                break
            except ConnectionRefusedError:
                refused += 1  # ICMP: nothing listens at the sensor's port
                continue
            except OSError as err:
                _log.warning("RDT receive failed: %s", err)
                break
            datagrams += 1
            if size % record or not size or size > most:   # not whole records, or too many
                bad += 1
                try:
                    rdt.check_datagram_size(size)
                except RdtProtocolError as err:
                    last_bad = str(err)
                continue
            off += size
        n = off // record
        read = (off - start) // record
        if bad:
            self._log_bad(last_bad, bad)
        if datagrams or refused:
            self._count_datagrams(datagrams, bad, refused, last_bad)
        if n and n < self._hold_for and off <= buf_end:
            self._held = off
            return read
        if not n:
            return 0
        held_for = self._hold_for
        held_due = self._hold_due_ns if held_for and n >= held_for else 0
        self._held = self._hold_for = 0
        # One struct call for the whole drain, as Python ints: the usual drain's
        # bookkeeping (and, for a listener that takes them, its averages) without an array.
        ints = rdt.record_ints(self._buf, n)
        seq, status = ints[0::rdt.RECORD_INTS], ints[1::rdt.RECORD_INTS]
        if not self._tracker.continues(seq):
            self._tracker.update(np.array(seq, dtype=np.int64))
        worst = reduce(operator.or_, status) if any(status) else 0
        s = self._stats   # counters written by this thread only (see stats())
        s.records += n
        s.last_status = status[-1]
        if worst:
            with self._stats_lock:   # reset_worst_status() reads and clears it
                s.worst_status |= worst
        rate = self._rate
        if t_receive >= rate.next_mark:
            s.rate = rate.mark(t_receive, s.records)
        arrival = last_arrival_ns(sock) if self.stamp_arrivals or self.anchor_wakes else 0
        self._arrival_ns = arrival if self.anchor_wakes else 0
        self._last_sequence = seq[-1]
        if arrival and self.leads():
            if held_due:
                # The stamp is the last datagram's: the wanted record's own when it was read
                # last; read with later ones (after a sleep), it came before them, so only a
                # stamp inside the estimate says which side of it the record was.
                late = (arrival - held_due) * 1e-9
                if n == held_for or late <= self.lateness.seconds:
                    self.lateness.observe(late)
            self.schedule.observe(self._last_sequence, arrival, self.record_rate)
        batch = RawBatch(self._buf, n, ints, self._scale, t_receive, worst,
                         arrival if self.stamp_arrivals else 0)
        if self._on_raw is not None:
            self._on_raw(batch)
        else:
            self._listener.on_batch(batch.decoded())
        return read

    def _count_datagrams(self, datagrams: int, bad: int, refused: int, last_bad: str
                         ) -> None:
        s = self._stats
        s.datagrams += datagrams
        s.bad_datagrams += bad
        s.refused += refused
        if last_bad:
            s.last_bad = last_bad

    def _wanted(self) -> int:
        wanted = self._records_wanted
        return int(wanted()) if wanted is not None else 0

    def leads(self) -> bool:
        """Whether the receiver wakes ahead of the record that completes an output: with a
        ``wake_lead`` that fits in 0.9 of a record period.

        A longer lead (0.5 ms at 7 kHz is 3.5 records) would be cut to 0.9 of a period: it
        buys at most that (129 µs at 7 kHz) and costs a wake-up more per output, and more
        when the sender's records come farther apart than a period (in bursts, or a
        network's jitter): each datagram before the wanted one then ends the poll. Such a
        rate sleeps until the records are due plus the learnt margin, one wake-up per output.
        """
        return 0 < self.wake_lead * self.record_rate <= 0.9

    def _missing(self) -> int:
        """Records still to come for the output held for."""
        return self._hold_for - self._held // rdt.RECORD_SIZE

    def _sleep_before(self, wanted: int, longest: float) -> float | None:
        """The sleep until ``wake_lead`` before the ``wanted``-th record from the last one
        read is due on the sensor's schedule [s] (<= 0: wait in poll now); None when the
        schedule is not known yet (no arrival stamps)."""
        due = self.schedule.due_ns(self._last_sequence + wanted)
        if due is None:
            return None
        self._hold_due_ns = due
        return sleep_before_record(due, time.time_ns(), self.wake_lead, self.record_rate,
                                   longest)

    def _count_wake(self, early: bool, planned_lead: bool) -> None:
        # After a sleep for the listener's records: fewer came than it waited for. Woken
        # ahead of the record on purpose (wake_lead), that is the plan, not an early
        # wake-up, and the margin past the record is not used.
        if not planned_lead:
            self.margin.observe(early, self.record_rate)
        s = self._stats
        s.due_wakes += 1
        if planned_lead:
            s.lead_wakes += 1
        else:
            s.early_wakes += early

    def _log_bad(self, why: str, count: int) -> None:
        now = self._clock()
        if now - self._bad_log_time >= 1.0:
            self._bad_log_time = now
            _log.warning("dropped %d bad RDT datagram(s) from %s:%d: %s", count, self.host,
                         self.port, why)

    def reset_worst_status(self) -> int:
        """Return the OR of status words since the last call and clear it."""
        with self._stats_lock:
            worst, self._stats.worst_status = self._stats.worst_status, 0
        return worst
