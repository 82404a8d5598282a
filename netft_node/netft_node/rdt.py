"""ATI RDT (Raw Data Transfer) over UDP: requests, records, status words, sequence tracking.

Wire format (DESIGN.md, "Net F/T (UDP RDT)"), all big-endian:

- request, 8 bytes: uint16 header 0x1234, uint16 command, uint32 sample count (0: endless);
- record, 36 bytes: uint32 rdt_sequence, uint32 ft_sequence, uint32 status,
  int32 Fx, Fy, Fz, Tx, Ty, Tz in counts.

A datagram from the sensor holds 1 record (real-time mode) or up to
:data:`MAX_RECORDS_PER_DATAGRAM` records (buffered mode). The hot path decodes many records at
once with the numpy dtype :data:`RECORD_DTYPE`; :class:`RdtRecord` is the typed form for
tests, tools and the emulator's slow paths.
"""

from __future__ import annotations

import enum
import struct
from dataclasses import dataclass

import numpy as np

from netft_node.errors import RdtProtocolError

RDT_PORT = 49152
RDT_HEADER = 0x1234
REQUEST_FORMAT = ">HHI"
RECORD_FORMAT = ">III6i"
REQUEST_SIZE = struct.calcsize(REQUEST_FORMAT)  # 8
RECORD_SIZE = struct.calcsize(RECORD_FORMAT)  # 36
# The Net F/T buffers 1..40 records per datagram (comrdtbsiz).
MAX_RECORDS_PER_DATAGRAM = 40
MAX_DATAGRAM_SIZE = RECORD_SIZE * MAX_RECORDS_PER_DATAGRAM  # 1440
MAX_SAMPLE_COUNT = 0xFFFFFFFF

_REQUEST = struct.Struct(REQUEST_FORMAT)
_RECORD = struct.Struct(RECORD_FORMAT)

RECORD_DTYPE = np.dtype([
    ("rdt_sequence", ">u4"),
    ("ft_sequence", ">u4"),
    ("status", ">u4"),
    ("counts", ">i4", (6,)),
])
assert RECORD_DTYPE.itemsize == RECORD_SIZE

INT32_MIN = -(2 ** 31)
INT32_MAX = 2 ** 31 - 1


class Command(enum.IntEnum):
    """RDT request commands (DESIGN.md)."""

    STOP = 0x0000
    START_REALTIME = 0x0002
    START_BUFFERED = 0x0003
    SET_SOFTWARE_BIAS = 0x0042


@dataclass(frozen=True)
class RdtRequest:
    """A request from the client to the sensor.

    Attributes:
        command: one of :class:`Command`.
        sample_count: records to send, 0 for an endless stream.
    """

    command: Command
    sample_count: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.sample_count <= MAX_SAMPLE_COUNT:
            raise RdtProtocolError(
                f"sample count {self.sample_count} outside 0..{MAX_SAMPLE_COUNT}")

    def pack(self) -> bytes:
        """Return the 8-byte wire form."""
        return _REQUEST.pack(RDT_HEADER, int(self.command), self.sample_count)

    @classmethod
    def unpack(cls, data: bytes) -> RdtRequest:
        """Decode an 8-byte request.

        Raises:
            RdtProtocolError: wrong length, wrong header or unknown command.
        """
        if len(data) != REQUEST_SIZE:
            raise RdtProtocolError(
                f"request of {len(data)} bytes, expected {REQUEST_SIZE}")
        header, command, count = _REQUEST.unpack(data)
        if header != RDT_HEADER:
            raise RdtProtocolError(
                f"request header 0x{header:04x}, expected 0x{RDT_HEADER:04x}")
        try:
            cmd = Command(command)
        except ValueError as err:
            known = ", ".join(f"0x{c:04x}" for c in Command)
            raise RdtProtocolError(
                f"unknown RDT command 0x{command:04x} (known: {known})") from err
        return cls(cmd, count)


@dataclass(frozen=True)
class RdtRecord:
    """One RDT record.

    Attributes:
        rdt_sequence: position in the stream (1 for the first record after a start).
        ft_sequence: the sensor's internal sample counter.
        status: the 32-bit system status word (see :func:`decode_status`).
        counts: (Fx, Fy, Fz, Tx, Ty, Tz) in counts.
    """

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]

    def __post_init__(self) -> None:
        if len(self.counts) != 6:
            raise RdtProtocolError(f"record has {len(self.counts)} axes, expected 6")
        for name in ("rdt_sequence", "ft_sequence", "status"):
            value = getattr(self, name)
            if not 0 <= value <= 0xFFFFFFFF:
                raise RdtProtocolError(f"{name} {value} outside 0..0xFFFFFFFF")
        for value in self.counts:
            if not INT32_MIN <= value <= INT32_MAX:
                raise RdtProtocolError(f"count {value} outside {INT32_MIN}..{INT32_MAX}")

    def pack(self) -> bytes:
        """Return the 36-byte wire form."""
        return _RECORD.pack(self.rdt_sequence, self.ft_sequence, self.status, *self.counts)

    @classmethod
    def unpack(cls, data: bytes) -> RdtRecord:
        """Decode exactly one 36-byte record.

        Raises:
            RdtProtocolError: wrong length.
        """
        if len(data) != RECORD_SIZE:
            raise RdtProtocolError(f"record of {len(data)} bytes, expected {RECORD_SIZE}")
        rdt_seq, ft_seq, status, *counts = _RECORD.unpack(data)
        return cls(rdt_seq, ft_seq, status, tuple(counts))


def check_datagram_size(size: int) -> int:
    """Return the number of records in a sensor datagram of ``size`` bytes.

    Raises:
        RdtProtocolError: empty, not a whole number of records, or more than
            :data:`MAX_RECORDS_PER_DATAGRAM` records.
    """
    if size < RECORD_SIZE:
        raise RdtProtocolError(f"short datagram: {size} bytes, a record is {RECORD_SIZE}")
    if size > MAX_DATAGRAM_SIZE:
        raise RdtProtocolError(
            f"oversized datagram: {size} bytes, at most {MAX_DATAGRAM_SIZE} "
            f"({MAX_RECORDS_PER_DATAGRAM} records)")
    if size % RECORD_SIZE:
        raise RdtProtocolError(
            f"datagram of {size} bytes is not a whole number of {RECORD_SIZE}-byte records")
    return size // RECORD_SIZE


def decode_records(data: bytes | bytearray | memoryview) -> np.ndarray:
    """Decode a buffer of whole records into a :data:`RECORD_DTYPE` array (no copy).

    Raises:
        RdtProtocolError: the length is not a multiple of :data:`RECORD_SIZE`.
    """
    if len(data) % RECORD_SIZE:
        raise RdtProtocolError(
            f"{len(data)} bytes is not a whole number of {RECORD_SIZE}-byte records")
    return np.frombuffer(data, dtype=RECORD_DTYPE)


def decode_batch(data: bytes | bytearray | memoryview, count: int, scale: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Decode the first ``count`` records of a buffer in one pass, into new arrays.

    The receiver's hot path: one structured view of the buffer and three conversions, so
    the cost per drain does not grow with the number of fields. The results do not alias
    ``data`` (the receiver reuses its buffer).

    Args:
        data: at least ``count * RECORD_SIZE`` bytes of whole records.
        count: records to decode (>= 0).
        scale: (6,) SI units per count (N per count for Fx..Fz, N·m per count for Tx..Tz).

    Returns:
        (wrench, status, rdt_sequence): (count, 6) float64 in N and N·m, (count,) int64
        status words, (count,) int64 sequence numbers (0..2^32-1).

    Raises:
        RdtProtocolError: ``data`` holds fewer than ``count`` records, ``count`` is
            negative, or ``scale`` is not six values.
    """
    have = len(data) // RECORD_SIZE
    if not 0 <= count <= have:
        raise RdtProtocolError(
            f"{count} records asked from {len(data)} bytes ({have} whole records)")
    if np.shape(scale) != (6,):
        raise RdtProtocolError(f"scale of shape {np.shape(scale)}, expected (6,)")
    records = np.frombuffer(data, dtype=RECORD_DTYPE, count=count)
    return (records["counts"] * scale, records["status"].astype(np.int64),
            records["rdt_sequence"].astype(np.int64))


# Larger drains (a backlog) go through numpy: a struct format per count is cached, and one
# for thousands of records would be compiled for a single use.
_INTS_MAX = 64
_INTS: dict[int, struct.Struct] = {}
#: Ints per record in :func:`record_ints`: rdt_sequence, status, then Fx, Fy, Fz, Tx, Ty, Tz.
RECORD_INTS = 8


def record_ints(data: bytes | bytearray | memoryview, count: int) -> tuple[int, ...]:
    """The first ``count`` records as one flat tuple of ints, :data:`RECORD_INTS` a record:
    rdt_sequence, status, then the six counts (ft_sequence is left out).

    The receiver's usual drain of a few tens of records in one ``struct`` call: sequence
    tracking, the status OR and the averages then run on these ints (``values[0::8]`` are
    the sequence numbers, ``values[1::8]`` the status words, ``values[2 + j::8]`` axis j),
    where numpy would take some ten array operations. The same values as
    :func:`decode_batch`'s before scaling.

    Raises:
        RdtProtocolError: ``data`` holds fewer than ``count`` records, or ``count`` < 0.
    """
    have = len(data) // RECORD_SIZE
    if not 0 <= count <= have:
        raise RdtProtocolError(
            f"{count} records asked from {len(data)} bytes ({have} whole records)")
    if count > _INTS_MAX:
        records = np.frombuffer(data, dtype=RECORD_DTYPE, count=count)
        flat = np.empty((count, RECORD_INTS), dtype=np.int64)
        flat[:, 0], flat[:, 1] = records["rdt_sequence"], records["status"]
        flat[:, 2:] = records["counts"]
        return tuple(flat.ravel().tolist())
    ints = _INTS.get(count)
    if ints is None:
        ints = _INTS[count] = struct.Struct(">" + "I4xI6i" * count)
    return ints.unpack_from(data)


def encode_records(rdt_sequence: np.ndarray, ft_sequence: np.ndarray, status: np.ndarray,
                   counts: np.ndarray) -> bytes:
    """Encode n records at once into ``n * RECORD_SIZE`` bytes.

    Args:
        rdt_sequence: (n,) unsigned.
        ft_sequence: (n,) unsigned.
        status: (n,) or scalar status word.
        counts: (n, 6) counts, already within int32.
    """
    n = len(rdt_sequence)
    out = np.empty(n, dtype=RECORD_DTYPE)
    out["rdt_sequence"] = rdt_sequence
    out["ft_sequence"] = ft_sequence
    out["status"] = status
    out["counts"] = counts
    return out.tobytes()


# --- status word ---------------------------------------------------------------------------

# Names of the status bits this project decodes (after the Net F/T manual's "System Status
# Code" list: error summary, board/CPU faults, calibration, network, RDT, saturation and the
# monitor-condition latch). Bits not listed decode as "bit_<n>".
STATUS_BITS: dict[int, str] = {
    0x80000000: "error_summary",
    0x40000000: "cpu_ram_error",
    0x20000000: "digital_board_error",
    0x10000000: "analog_board_error",
    0x08000000: "calibration_mismatch",
    0x04000000: "network_error",
    0x02000000: "rdt_error",
    0x01000000: "watchdog_reset",
    0x00020000: "saturation",
    0x00010000: "monitor_latched",
}
STATUS_ERROR_SUMMARY = 0x80000000
STATUS_SATURATION = 0x00020000
STATUS_MONITOR_LATCHED = 0x00010000
# Summary plus monitor latch alone is a warning (a monitor condition tripped); any other
# non-zero bit is an error.
STATUS_WARNING_MASK = STATUS_ERROR_SUMMARY | STATUS_MONITOR_LATCHED


class Severity(enum.IntEnum):
    """How bad a status word is (ordered, comparable)."""

    OK = 0
    WARNING = 1
    ERROR = 2


def decode_status(status: int) -> tuple[str, ...]:
    """Return the names of the bits set in ``status``, most significant first."""
    names = []
    for bit in range(31, -1, -1):
        mask = 1 << bit
        if status & mask:
            names.append(STATUS_BITS.get(mask, f"bit_{bit}"))
    return tuple(names)


def status_severity(status: int) -> Severity:
    """Classify a status word: 0 OK, only summary/monitor-latch bits WARNING, else ERROR."""
    if status == 0:
        return Severity.OK
    if status & ~STATUS_WARNING_MASK & 0xFFFFFFFF:
        return Severity.ERROR
    return Severity.WARNING


def describe_status(status: int) -> str:
    """Return e.g. ``"0x80020000 (error_summary, saturation)"``."""
    names = decode_status(status)
    return f"0x{status:08x}" + (f" ({', '.join(names)})" if names else "")


# --- sequence tracking ---------------------------------------------------------------------


class SequenceTracker:
    """Count lost, reordered and duplicated records from their ``rdt_sequence`` numbers.

    A record whose sequence is above every one seen before is new; the numbers it skips are
    lost. A record below the highest one seen is late: if it fills a gap still remembered
    (within ``window`` of the highest) it was reordered, and no longer counts as lost;
    otherwise it is a duplicate. 32-bit wrap-around is handled. A jump back by more than
    ``reorder_window`` is taken as a new stream (the sensor restarted it after a re-request),
    not as duplicates: a network does not reorder datagrams by that much. A new
    stream starts at 1; if its first record seen is a little later, the ones before were
    lost.

    The common case (consecutive numbers) is pure numpy; gaps and late records take a small
    Python path.
    """

    def __init__(self, window: int = 4096, reorder_window: int = 256) -> None:
        if window < 1 or reorder_window < 1:
            raise ValueError(f"window {window} and reorder_window {reorder_window} must be >= 1")
        self.window = window
        self.reorder_window = min(reorder_window, window)
        self.received = 0
        self.lost = 0
        self.reordered = 0
        self.duplicated = 0
        self.resyncs = 0
        self._last: int | None = None
        self._old: int | None = None  # highest number of the stream before a restart
        self._old_seen = 0
        self._missing: set[int] = set()

    def restart(self) -> None:
        """A new stream was requested: forget the baseline; counters are kept.

        Records of the old stream may still arrive (the sensor had only been late): until a
        record that cannot continue the old stream shows up (the new one starts again at 1),
        records just above the old highest number are counted as received and nothing
        else. If the sensor keeps numbering across requests, tracking resumes after
        ``window`` such records.
        """
        self._old = self._last
        self._old_seen = 0
        self._last = None
        self._missing.clear()

    @property
    def highest(self) -> int | None:
        """The highest sequence seen (mod 2^32), None before the first record."""
        return None if self._last is None else self._last & 0xFFFFFFFF

    def continues(self, sequences: tuple[int, ...]) -> bool:
        """Count a batch that continues the stream without a gap and return True; False
        (nothing counted) for any other batch, which then goes to :meth:`update`.

        The receiver's usual drain, on the Python ints of :func:`record_ints`:
        the same test and the same counts as :meth:`update`'s own shortcut.
        """
        last, n = self._last, len(sequences)
        if self._old is not None or last is None or not n:
            return False
        first = sequences[0]
        if first != (last + 1) & 0xFFFFFFFF or sequences[-1] - first != n - 1:
            return False
        if n >= 3 and sequences != tuple(range(first, first + n)):
            return False
        self.received += n
        self._last = last + n
        return True

    def update(self, sequences: np.ndarray) -> None:
        """Account for a batch of received sequence numbers, in arrival order."""
        seq = np.asarray(sequences, dtype=np.int64)
        if self._old is None and self._last is not None and len(seq):
            # The usual batch continues the stream without a gap: count it and move on
            # (the general path costs some ten array operations per batch).
            first, n = int(seq[0]), len(seq)
            if (first == (self._last + 1) & 0xFFFFFFFF and int(seq[-1]) - first == n - 1
                    and (n < 3 or bool((seq[1:] - seq[:-1] == 1).all()))):
                self.received += n
                self._last += n
                return
        self._update_general(seq)

    def _update_general(self, seq: np.ndarray) -> None:
        if self._old is not None:
            seq = self._skip_old_stream(seq)
        while len(seq):
            seq = self._update_until_resync(seq)

    def _skip_old_stream(self, seq: np.ndarray) -> np.ndarray:
        old = self._old
        ahead = (seq - (old & 0xFFFFFFFF)) % 2 ** 32
        continuing = (ahead > 0) & (ahead <= self.window)
        n_old = int(np.argmin(continuing)) if not continuing.all() else len(seq)
        self.received += n_old
        self._old_seen += n_old
        if n_old < len(seq) or self._old_seen > self.window:
            if n_old == len(seq):  # numbering continued across the request: resume on it
                self._last = old + int(ahead[-1]) if len(seq) else old
            self._old = None
        else:
            self._old = old + int(ahead[-1]) if n_old else old
        return seq[n_old:]

    def _update_until_resync(self, seq: np.ndarray) -> np.ndarray:
        if self._last is None:
            # A stream starts at 1: numbers below the first one seen were lost (or come
            # late), unless the stream is already far along (joined mid-way).
            first = int(seq[0])
            self._last = 0 if first <= self.window else first - 1
        last = self._last
        rel = (seq - (last & 0xFFFFFFFF) + 2 ** 31) % 2 ** 32 - 2 ** 31
        unwrapped = last + rel
        prev_max = np.maximum.accumulate(np.concatenate(([last], unwrapped)))[:-1]
        step = unwrapped - prev_max
        far_back = np.flatnonzero(step < -self.reorder_window)
        rest = seq[:0]
        if len(far_back):
            cut = int(far_back[0])
            rest = seq[cut:]
            unwrapped, prev_max, step = unwrapped[:cut], prev_max[:cut], step[:cut]
        self.received += len(step)
        new = step > 0
        gaps = np.flatnonzero(step > 1)
        for i in gaps:
            lo, hi = int(prev_max[i]) + 1, int(unwrapped[i])
            self.lost += hi - lo
            if hi - lo <= self.window:
                self._missing.update(range(lo, hi))
        for value in unwrapped[~new]:
            value = int(value)
            if value in self._missing:
                self._missing.discard(value)
                self.reordered += 1
                self.lost -= 1
            else:
                self.duplicated += 1
        if len(step):
            self._last = max(int(prev_max[-1]), int(unwrapped[-1]))
            if len(self._missing) > 2 * self.window:
                floor = self._last - self.window
                self._missing = {m for m in self._missing if m >= floor}
        if len(rest):
            self.resyncs += 1
            self._last = None
            self._missing.clear()
        return rest
