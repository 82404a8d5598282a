"""The latency benchmark's trace files, read: the nodes' traces (:mod:`.latency` lists
them) and the D71 emulator's wire log, and the match of each increment with its motion
packet. No cell: plain files in, rows out (times as the traces hold them).
"""

from __future__ import annotations

import bisect
import statistics
import time
from pathlib import Path

import numpy as np

MOTION_COMS = (3, 8)
TRACE_ENV = {"increments": "FF_CONTROL_TRACE", "samples": "FF_CONTROL_SAMPLE_TRACE",
             "netft": "NETFT_NODE_TRACE", "bridge": "KAWASAKI_BRIDGE_TRACE",
             "gc": "FF_CONTROL_GC_TRACE"}
#: The increment trace's stage columns after the first three (ff_control/trace.py).
STAGES = ("sample_in", "woke", "computed", "returned", "timed_out", "allowed")


def clock_offset_ns() -> int:
    """System clock minus monotonic clock [ns] (median of a few reads)."""
    return int(statistics.median(time.time_ns() - time.monotonic_ns() for _ in range(9)))


def read_trace(path: Path) -> list[tuple[int, int, int]]:
    """(monotonic ns at send, trigger stamp ns [system clock], kind) per increment."""
    out = []
    if path.exists():
        for line in path.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 3 and all(p.isdigit() for p in parts[:3]):
                out.append((int(parts[0]), int(parts[1]), int(parts[2])))
    return out


def read_stages(path: Path) -> dict[int, dict[str, int]]:
    """Per increment (by its send time [monotonic ns]), its stage stamps (:data:`STAGES`;
    rows without them are left out)."""
    out = {row[0]: dict(zip(STAGES, row[3:], strict=False))
           for row in read_columns(path, 2 + len(STAGES))}     # before "allowed" was traced
    out.update({row[0]: dict(zip(STAGES, row[3:], strict=True))
                for row in read_columns(path, 3 + len(STAGES))})
    return out


def gc_pause_ns(passes: list[tuple[int, ...]], start_ns: int, end_ns: int) -> int:
    """Collector time [ns] inside [start_ns, end_ns] (``passes``: sorted (start, duration,
    ...) rows of ff_control's gc trace)."""
    total = 0
    i = bisect.bisect_left(passes, (start_ns - 10**9,))
    for begin, duration, *_ in passes[i:]:
        if begin >= end_ns:
            break
        total += max(0, min(end_ns, begin + duration) - max(start_ns, begin))
    return total


def motion_rx_lines(wire_log: Path) -> list[tuple[float, int, int]]:
    """(monotonic time [s], ID, Com) of each relative move the simulated D71 received, in
    the order of its wire log's RX lines."""
    out = []
    for line in wire_log.read_text().splitlines():
        parts = line.split(maxsplit=2)
        if len(parts) == 3 and parts[1] == "RX":
            fields = parts[2].split()
            if len(fields) >= 2 and int(fields[1]) in MOTION_COMS:
                out.append((float(parts[0]), int(fields[0]), int(fields[1])))
    return out


def read_motion_rx(wire_log: Path) -> list[float]:
    """Monotonic times [s] at which the simulated D71 received a relative move."""
    return [t for t, _, _ in motion_rx_lines(wire_log)]


def read_motion_keys(wire_log: Path) -> list[tuple[int, int]]:
    """(ID, Com) of each relative move of :func:`read_motion_rx` (same order)."""
    return [(cmd_id, com) for _, cmd_id, com in motion_rx_lines(wire_log)]


def capture_agreement(captured: list[float], socket: list[float]) -> dict[str, int]:
    """How the capture's arrivals compare with sim_cell's socket stamps (KA), per motion
    packet with both [monotonic s]: ``equal`` within 20 µs (the clock offsets each side
    read), ``socket_later`` by more (a later segment merged into the packet's), and
    ``socket_earlier`` (never expected: the capture would be wrong)."""
    cap, ka = np.asarray(captured, float), np.asarray(socket, float)
    both = np.isfinite(cap) & np.isfinite(ka)
    diff = ka[both] - cap[both]
    return {"both": int(both.sum()), "equal": int((np.abs(diff) <= 20e-6).sum()),
            "socket_later": int((diff > 20e-6).sum()),
            "socket_earlier": int((diff < -20e-6).sum())}


def read_motion_arrivals(wire_log: Path) -> tuple[list[float], int]:
    """Per relative move of :func:`read_motion_rx` (same order), the kernel's arrival time
    of the packet at the simulated D71's socket [monotonic s] (the ``KA`` line sim_cell
    writes after its RX line; nan where there is none, e.g. an older sim_cell), and how
    many of them had bytes queued behind them when read (their stamp may then be a later
    segment's that the kernel merged: an upper bound, never early)."""
    out: list[float] = []
    behind = 0
    pending = None          # the motion RX line waiting for its KA line: (id, com) text
    for line in wire_log.read_text().splitlines():
        parts = line.split(maxsplit=2)
        if len(parts) != 3:
            continue
        if parts[1] == "RX":
            if pending is not None:
                out.append(float("nan"))
            fields = parts[2].split()
            pending = (fields[0], fields[1]) if (
                len(fields) >= 2 and int(fields[1]) in MOTION_COMS) else None
        elif parts[1] == "KA" and pending is not None:
            fields = parts[2].split()
            mine = tuple(fields[1:3]) == pending
            out.append(float(fields[0]) if mine else float("nan"))
            behind += int(mine and len(fields) > 3 and int(fields[3]) > 0)
            pending = None
    if pending is not None:
        out.append(float("nan"))
    return out, behind


def correlate(trace: list[tuple[int, int, int]], rx: list[float], offset_ns: int
              ) -> dict[str, np.ndarray]:
    """Match each increment with the first motion packet after it (before the next one)."""
    total, decide, transit = [], [], []
    unmatched = 0
    sends = [t for t, _, _ in trace]
    for i, (t_send, trigger_ns, _kind) in enumerate(trace):
        if not trigger_ns:
            unmatched += 1
            continue
        t_send_s = t_send * 1e-9
        j = bisect.bisect_left(rx, t_send_s)
        limit = sends[i + 1] * 1e-9 if i + 1 < len(sends) else float("inf")
        if j >= len(rx) or rx[j] >= limit:
            unmatched += 1
            continue
        trigger_mono_s = (trigger_ns - offset_ns) * 1e-9
        total.append(rx[j] - trigger_mono_s)
        decide.append(t_send_s - trigger_mono_s)
        transit.append(rx[j] - t_send_s)
    return {"total": np.array(total), "decide": np.array(decide),
            "transit": np.array(transit), "unmatched": unmatched}


def read_columns(path: Path, columns: int) -> list[tuple[int, ...]]:
    """Rows of ``columns`` integers of a trace file (absent file: none; torn lines skipped)."""
    out = []
    if path.exists():
        for line in path.read_text().splitlines():
            parts = line.split()
            if len(parts) == columns and all(p.lstrip("-").isdigit() for p in parts):
                out.append(tuple(int(p) for p in parts))
    return out
