"""What the receiver thread hands its listener: the records of one drain, and the
listener's interface (:class:`ReceiverListener`).

A listener with ``on_raw_batch`` gets a :class:`RawBatch` (the records still in the
receiver's buffer, read as ints), any other a :class:`WrenchBatch` (decoded with numpy in N
and N·m).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np

from netft_node import rdt
from netft_node.calibration import Calibration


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
    call (:func:`netft_node.rdt.record_ints`), which
    :meth:`~netft_node.averaging.Decimator.push_counts` sums into averages directly.
    ``data`` is valid only during the call (the buffer is reused); :meth:`decoded` gives
    the arrays of the general path.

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
    # a learnt margin, :class:`~netft_node.wakeups.WakeMargin`) instead of
    # ``batch_interval``: one wake-up per published message rather than one per
    # millisecond, and the record that completes an average is read soon after it arrives.
    # With ``NetFTReceiver.wake_lead`` set it wakes that long before the record is due on
    # the sensor's own schedule (:class:`~netft_node.wakeups.RecordSchedule`) and waits for
    # it in poll: read as it arrives.

