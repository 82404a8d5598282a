"""When the receiver thread wakes: the record rate it reports, and the sleeps for the
records its listener wants next (a learnt margin, the sensor's own record schedule, the
lateness of the record that completes an output).

Pure: no socket, no thread. :class:`netft_node.receiver.NetFTReceiver` owns one of each
tracker and calls them from its thread.
"""

from __future__ import annotations

from collections import deque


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
