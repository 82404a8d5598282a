"""The Net F/T client core (no rclpy): a receiver thread, decimation and software tare.

:class:`NetFTReceiver` owns a connected, non-blocking UDP socket with a large receive
buffer. Its thread obtains the calibration (retrying with back-off), requests an endless
stream, and then drains every datagram waiting in the socket into one preallocated buffer
(a ``recvmmsg``-style loop of ``recv_into``), reads all records' fields as ints in one
``struct`` call (sequence tracking and the status OR on them) and hands the batch to a
:class:`ReceiverListener`: as a :class:`RawBatch` to one with ``on_raw_batch`` (the node:
its averages summed straight from the ints by :meth:`Decimator.push_counts`, no array on
the usual drain), else decoded with numpy in N and N·m (:class:`WrenchBatch`). When no
record arrives for ``receive_timeout`` (steady clock)
the data is stale: the listener is told and the stream is requested again with a doubling
back-off until records flow again.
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
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from functools import reduce
from typing import NamedTuple, Protocol

import numpy as np

from netft_node import rdt
from netft_node.calibration import Calibration
from netft_node.errors import CalibrationError, NetFTError, RdtProtocolError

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


class WrenchBatch(NamedTuple):
    """Records received together, in arrival order.

    Attributes:
        wrench: (n, 6) Fx, Fy, Fz [N], Tx, Ty, Tz [N·m] in ft_sensor.
        status: (n,) status words.
        rdt_sequence: (n,) sequence numbers.
        t_receive: steady-clock time the batch was read [s].
        status_or: the OR of the batch's status words (0: every record is fault-free), so
            that a listener tests one int instead of the array on every batch.
        arrival_ns: kernel receive time of the batch's last datagram [ns, system clock]
            when ``NetFTReceiver.stamp_arrivals`` is on and the kernel gave one, else 0.
    """

    wrench: np.ndarray
    status: np.ndarray
    rdt_sequence: np.ndarray
    t_receive: float
    status_or: int
    arrival_ns: int = 0


class RawBatch(NamedTuple):
    """Records received together, still in the receiver's buffer: what a listener with an
    ``on_raw_batch`` method gets instead of a :class:`WrenchBatch`.

    The usual drain then costs no array at all: its records as ints from one ``struct``
    call (:func:`netft_node.rdt.record_ints`), which :meth:`Decimator.push_counts` sums
    into averages directly. ``data`` is valid only during the call (the buffer is reused);
    :meth:`decoded` gives the arrays of the general path.

    Attributes:
        data: the receive buffer; the records are its first ``count * RECORD_SIZE`` bytes.
        count: number of records.
        ints: ``rdt.record_ints`` of them (rdt_sequence, status, six counts a record).
        scale: (6,) SI units per count (N, N·m).
        t_receive, status_or, arrival_ns: as in :class:`WrenchBatch`.
    """

    data: bytearray
    count: int
    ints: tuple[int, ...]
    scale: np.ndarray
    t_receive: float
    status_or: int
    arrival_ns: int = 0

    @property
    def rdt_sequence(self) -> tuple[int, ...]:
        return self.ints[0::rdt.RECORD_INTS]

    @property
    def status(self) -> tuple[int, ...]:
        return self.ints[1::rdt.RECORD_INTS]

    def decoded(self) -> WrenchBatch:
        """The same records as a :class:`WrenchBatch` (:func:`netft_node.rdt.decode_batch`:
        new arrays, valid after the call)."""
        wrench, status, seq = rdt.decode_batch(self.data, self.count, self.scale)
        return WrenchBatch(wrench, status, seq, self.t_receive, self.status_or,
                           self.arrival_ns)


class ReceiverListener(Protocol):
    """What the receiver thread calls (from its own thread)."""

    def on_batch(self, batch: WrenchBatch) -> None: ...

    def on_stale(self, silence: float) -> None: ...

    def on_fresh(self) -> None: ...

    def on_calibration(self, calibration: Calibration | None, error: str | None) -> None: ...

    # Optional: ``on_raw_batch(batch: RawBatch)``, called instead of ``on_batch``.
    # Optional: ``records_wanted() -> int``, how many more records the listener needs for
    # its next output (e.g. the rest of a decimated average), 0 for "no preference". With
    # ``NetFTReceiver.record_rate`` set, the receiver then sleeps until they are due (plus
    # a learnt margin, :class:`WakeMargin`) instead of ``batch_interval``: one wake-up per
    # published message rather than one per millisecond, and the record that completes an
    # average is read soon after it arrives. With ``NetFTReceiver.wake_lead`` set it wakes
    # that long before the record is due on the sensor's own schedule
    # (:class:`RecordSchedule`) and waits for it in poll: read as it arrives.


@dataclass
class ReceiverStats:
    """Counters of the receiver (a snapshot; cumulative since start)."""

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
        """Return a snapshot of the counters."""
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


class RecordRate:
    """Records per second over about the last second, from the receiver's record counter.

    The receiver marks (time, records so far) at most every ``step`` [s], one comparison a
    drain in between; the rate is the records since the oldest of the last ``marks`` marks
    over the time since it, so it spans ``(marks - 1) * step`` to ``marks * step`` [s].

    Args:
        step: least time between two marks [s].
        marks: marks kept (>= 2).
    """

    def __init__(self, step: float = 0.1, marks: int = 11) -> None:
        if step <= 0 or marks < 2:
            raise ValueError(f"bad record rate window: step {step} s, {marks} marks")
        self.step = step
        self._marks: deque[tuple[float, int]] = deque(maxlen=marks)
        self.next_mark = -float("inf")   # [s] the receiver calls mark() from then on

    def mark(self, t: float, records: int) -> float:
        """Record ``records`` (a running total) at time ``t`` [s]; return the rate [Hz]
        (0 until two marks span some time)."""
        marks = self._marks
        marks.append((t, records))
        self.next_mark = t + self.step
        t0, r0 = marks[0]
        return (records - r0) / (t - t0) if t > t0 else 0.0


def sleep_for_records(wanted: int, margin_records: float, record_rate: float,
                      since_wake: float, arrival_age: float | None, longest: float) -> float:
    """How long the receiver sleeps for ``wanted`` more records [s] (<= 0: read now).

    They are due ``(wanted + margin_records) / record_rate`` after the last record read
    arrived. With its kernel arrival time (``arrival_age`` [s] ago) that is the reference;
    without it (None, or an age outside 0..``longest``: no stamp, a clock step) the wake-up
    that read it, ``since_wake`` [s] ago, stands in for it, which adds that wake-up's own
    lateness to the next one. Never longer than ``longest`` [s] from now.
    """
    due = (wanted + margin_records) / record_rate
    if arrival_age is not None and 0.0 <= arrival_age <= longest:
        return min(due - arrival_age, longest)
    return min(due, longest) - since_wake


def sleep_before_record(due_ns: int, now_ns: int, lead: float, record_rate: float,
                        longest: float) -> float:
    """How long the receiver sleeps to wake ``lead`` [s] before a record due at ``due_ns``
    [ns, system clock; now ``now_ns``] (<= 0: wait for it in poll now).

    The lead is at most 0.9 of a record period (``record_rate`` [Hz]): woken earlier, the
    record before it would end the poll, a wake-up for nothing. Never longer than
    ``longest`` [s].
    """
    lead = min(lead, 0.9 / record_rate)
    return min((due_ns - now_ns) * 1e-9 - lead, longest)


def late_sleep(due_ns: int, now_ns: int, lateness: float, longest: float) -> float:
    """How long the receiver sleeps for a record due at ``due_ns`` [ns, system clock; now
    ``now_ns``] that usually comes ``lateness`` [s] after it (<= 0: wait in poll now).
    Never longer than ``longest`` [s]."""
    return min((due_ns - now_ns) * 1e-9 + lateness, longest)


class Lateness:
    """How late the record that completes an output arrives against its due time.

    A quantile tracker (as :class:`WakeMargin`): a later arrival than the estimate raises it
    by ``quantile * step``, an earlier one lowers it by ``(1 - quantile) * step``; it
    settles where ``quantile`` of the arrivals come before it. Bounded to 0..``ceiling``.

    Args:
        quantile: aimed share of records come by the estimate (0 < quantile < 1).
        step: adaptation step [s].
        ceiling: largest estimate [s].
        least_sleep: a sleep for a late record shorter than this [s] is not worth a
            wake-up of its own (the receiver waits in poll instead).
    """

    def __init__(self, quantile: float = 0.5, step: float = 20e-6, ceiling: float = 0.002,
                 least_sleep: float = 50e-6) -> None:
        if not (0 < quantile < 1 and step > 0 and ceiling >= 0 and least_sleep >= 0):
            raise ValueError(f"bad lateness tracker: quantile {quantile}, step {step} s, "
                             f"ceiling {ceiling} s, least_sleep {least_sleep} s")
        self.quantile, self.step, self.ceiling = quantile, step, ceiling
        self.least_sleep = least_sleep
        self.seconds = 0.0

    def observe(self, late: float) -> None:
        """Account for one record that came ``late`` [s] after its due time."""
        if late > self.seconds:
            self.seconds += self.quantile * self.step
        else:
            self.seconds -= (1.0 - self.quantile) * self.step
        self.seconds = min(max(self.seconds, 0.0), self.ceiling)


class RecordSchedule:
    """When the sensor's records arrive on time, learnt from kernel arrival stamps.

    A sensor samples on its own clock: record ``s`` is sent at ``phase + s / rate``. A
    record is late, never early (network and scheduler jitter, a sender that catches up in
    bursts only add), so the phase is the smallest ``arrival - s / rate`` seen. It is kept
    per bucket of ``window_s / buckets`` and taken over the last ``window_s``: a sensor
    clock that drifts against the PC's is followed within a window, and a restarted stream
    (numbered afresh) replaces the old one after one window (:meth:`reset` at once).

    Args:
        window_s: how far back the earliest arrival is looked for [s].
        buckets: how many parts the window is kept in.
    """

    def __init__(self, window_s: float = 0.25, buckets: int = 5) -> None:
        if window_s <= 0 or buckets < 1:
            raise ValueError(f"bad record schedule window: {window_s} s in {buckets} buckets")
        self._bucket_ns = max(1, int(window_s * 1e9 / buckets))
        self._buckets: deque[tuple[int, int]] = deque(maxlen=buckets)  # (bucket, phase ns)
        self._rate = 0.0
        self._period_ns = 0.0

    def reset(self) -> None:
        """Forget the phase (a new stream)."""
        self._buckets.clear()

    def observe(self, sequence: int, arrival_ns: int, record_rate: float) -> None:
        """Account for record ``sequence`` that arrived at ``arrival_ns`` [ns, system
        clock] at the nominal ``record_rate`` [Hz] (another rate: the phase starts afresh).
        """
        if record_rate != self._rate:
            self._rate, self._period_ns = record_rate, 1e9 / record_rate
            self._buckets.clear()
        phase = arrival_ns - round(sequence * self._period_ns)
        bucket = arrival_ns // self._bucket_ns
        buckets = self._buckets
        if buckets and buckets[-1][0] == bucket:
            if phase < buckets[-1][1]:
                buckets[-1] = (bucket, phase)
        else:
            buckets.append((bucket, phase))

    def due_ns(self, sequence: int) -> int | None:
        """When record ``sequence`` arrives if on time [ns, system clock]; None before any
        record was observed."""
        buckets = self._buckets
        if not buckets:
            return None
        newest = buckets[-1][0]
        phase = min(p for b, p in buckets if newest - b < buckets.maxlen)
        return phase + round(sequence * self._period_ns)


class WakeMargin:
    """How far past the nominal arrival of the wanted records the receiver sleeps.

    Records do not arrive on their nominal times: the sensor (or the emulator) sends in
    bursts, the network and the scheduler add jitter. Waking before the wanted record is
    there costs a second wake-up for nothing; waking much later delays the output. This
    is a quantile tracker of the lateness: an early wake-up raises the margin by
    ``share_on_time * step`` records, an on-time one lowers it by ``(1 - share_on_time) *
    step``; it settles where about ``1 - share_on_time`` of the wake-ups come early.

    Args:
        floor: least margin [records].
        ceiling_s: largest margin [s] (converted with the record rate; 0: the floor).
        step: adaptation step [records].
        share_on_time: aimed share of on-time wake-ups (0 < share < 1).
    """

    def __init__(self, floor: float = 0.2, ceiling_s: float = 0.001, step: float = 0.25,
                 share_on_time: float = 0.9) -> None:
        if not (0 < share_on_time < 1 and step > 0 and floor >= 0 and ceiling_s >= 0):
            raise ValueError(f"bad wake margin: floor {floor}, ceiling {ceiling_s} s, "
                             f"step {step}, share_on_time {share_on_time}")
        self.floor, self.ceiling_s, self.step = floor, ceiling_s, step
        self.share_on_time = share_on_time
        self.records = floor

    def observe(self, early: bool, record_rate: float) -> None:
        """Account for one wake-up after a sleep for wanted records.

        Args:
            early: fewer records had arrived than were waited for.
            record_rate: nominal record rate [Hz] (bounds the margin to ``ceiling_s``).
        """
        if early:
            self.records += self.share_on_time * self.step
        else:
            self.records -= (1.0 - self.share_on_time) * self.step
        ceiling = max(self.floor, self.ceiling_s * record_rate)
        self.records = min(max(self.records, self.floor), ceiling)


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
_NO_ROWS = np.empty((0, 6))
_NO_ROWS.flags.writeable = False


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
