"""Benchmark 3: PC-side loop latency, from the RDT record's arrival at netft_node to the
relative-move packet arriving at the simulated D71 (command latency 0), and its parts.

The whole simulated cell runs with a position-mode force-feedback goal and the tool pushed
back and forth (every cycle sends an increment). Each node writes a trace (off unless the
benchmark sets its environment variable):

- netft_node (``NETFT_NODE_TRACE``, netft_node/trace.py): per /netft/wrench message the
  kernel's arrival time of the last datagram averaged into it, its header stamp (the time
  the node read the batch) and the time the publish returned (system clock);
- ff_control (``FF_CONTROL_SAMPLE_TRACE``, ff_control/trace.py): when the sensing callback
  of each sample began (monotonic), with the sample's header stamp;
- ff_control (``FF_CONTROL_TRACE``): per increment the header stamp of the newest sample it
  was computed from and the time it was handed to the action client (monotonic);
- kawasaki_bridge (``KAWASAKI_BRIDGE_TRACE``, kawasaki_bridge/trace.py): when each Move
  goal was accepted and when its packet was queued to the I/O thread (monotonic);
- the D71 emulator's wire log: when the Com 3/8 packet arrived (monotonic).

The header stamp ties a cycle's first three traces together; the first bridge goal and the
first packet after the increment (before the next one) close it. Parts of a cycle:

- sensor node: record arrival -> ff_control's sample callback (of which, in netft_node:
  arrival -> published);
- control decision: sample callback -> increment handed to the action client;
- action hop: increment sent -> the bridge takes the Move goal and begins its check (of
  which sent -> the bridge's goal callback: DDS transport plus the wake-up and dispatch;
  the bridge checks and sends the move in its goal callback, so rclpy's accept path, the
  goal handle, goal response and status publish, comes after the packet);
- bridge: the check begins -> packet at the D71 (of which the target check: -> queued;
  -> the packet's last byte into the socket, i.e. it left the PC; and socket ->
  read by the emulator, which is sim_cell's own wake-up: on a real cell the D71 is not on
  the PC, so the "into the socket" totals are the PC side alone, the others an upper bound).

Both clocks are the machine's; the system-minus-monotonic offset is read here. The packet is
stamped after the emulator read it: an upper bound of "leaving the bridge". Parts missing
from a run (a node that writes no trace) are reported as nan, the rest still are.
"""

from __future__ import annotations

import bisect
import contextlib
import math
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from .. import priority as prio
from .cellrun import PushingOperator, start_cell, use_own_domain
from .common import Row, load_average
from .wire_capture import WireCapture, match_motion

TARGET_P99_MS = 5.0        # issue 16, section 3: PC-side latency p99 on an idle machine
MOTION_COMS = (3, 8)
PARTS = ("sensor_node", "netft_node", "decision", "decision_pacing", "decision_sample",
         "decision_wake",
         "decision_compute", "decision_send", "decision_gc", "action", "send_call",
         "action_request", "action_accept", "bridge", "bridge_check", "bridge_socket",
         "emulator_read", "bridge_d71", "loopback", "arrival_read")
#: The parts that add up to the headline (the kernel's arrival at the D71's socket), the
#: candidates for the part that dominates the slowest cycles; without arrival stamps
#: "bridge" (to the emulator's read) replaces "bridge_d71". The others are shares of these.
HEADLINE_PARTS = ("sensor_node", "decision", "action", "bridge_d71")
PART_NAMES = {"sensor_node": "sensor node (record arrival -> ff_control sample callback)",
              "netft_node": "  of which in netft_node (arrival -> published)",
              "decision": "control decision (sample callback -> increment sent)",
              "decision_pacing": "  of which the sample waited for the cycle period or "
                                 "queue room on the D71 (not the PC's)",
              "decision_sample": "  of which callback -> the sample in the window "
                                 "(compensation)",
              "decision_wake": "  of which sample in -> the goal thread's wake-up that "
                               "sent (the cycle due, room, a core and the GIL)",
              "decision_compute": "  of which awake -> increment computed (snapshot, law, "
                                  "joints check)",
              "decision_send": "  of which computed -> send called (release lock, server "
                               "ready)",
              "decision_gc": "  of which Python's collector (passes in callback -> send "
                             "returned)",
              "action": "action hop (increment sent -> bridge accepts the Move)",
              "send_call": "  of which send_goal_async itself (called -> returned, ff_control)",
              "action_request": "  of which sent -> the bridge's goal callback (DDS, "
                                "executor wake and dispatch)",
              "action_accept": "  of which goal callback -> the check begins (rclpy's "
                               "goal handle, response and status come after the send)",
              "bridge": "bridge (the check begins -> packet read by the emulator)",
              "bridge_check": "  of which the target check (-> packet queued)",
              "bridge_socket": "  of which -> packet into the socket (left the PC)",
              "emulator_read": "  of which socket -> read by the emulator (sim_cell's wake)",
              "bridge_d71": "bridge (the check begins -> the packet's kernel arrival at the "
                            "D71's socket)",
              "loopback": "  of which into the socket -> the kernel's arrival at the D71's "
                          "socket (loopback TCP)",
              "arrival_read": "  of which the kernel's arrival -> read by the emulator "
                              "(sim_cell's own wake-up, not the PC's)"}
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


def read_motion_rx(wire_log: Path) -> list[float]:
    """Monotonic times [s] at which the simulated D71 received a relative move."""
    times = []
    for line in wire_log.read_text().splitlines():
        parts = line.split(maxsplit=2)
        if len(parts) == 3 and parts[1] == "RX":
            fields = parts[2].split()
            if len(fields) >= 2 and int(fields[1]) in MOTION_COMS:
                times.append(float(parts[0]))
    return times


def read_motion_keys(wire_log: Path) -> list[tuple[int, int]]:
    """(ID, Com) of each relative move of :func:`read_motion_rx` (same order)."""
    keys = []
    for line in wire_log.read_text().splitlines():
        parts = line.split(maxsplit=2)
        if len(parts) == 3 and parts[1] == "RX":
            fields = parts[2].split()
            if len(fields) >= 2 and int(fields[1]) in MOTION_COMS:
                keys.append((int(fields[0]), int(fields[1])))
    return keys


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


def cycle_parts(trace: list[tuple[int, int, int]], rx: list[float], offset_ns: int,
                samples: list[tuple[int, ...]], netft: list[tuple[int, ...]],
                bridge: list[tuple[int, ...]], stages: dict[int, dict[str, int]] | None = None,
                gc_passes: list[tuple[int, ...]] | None = None,
                arrivals: list[float] | None = None) -> dict[str, np.ndarray]:
    """Per matched increment, the latency parts [s] (nan where a trace lacks the cycle).

    Args:
        trace: ff_control's increments (send monotonic ns, trigger stamp ns, kind).
        rx: monotonic times [s] of motion packets at the D71 (sorted).
        offset_ns: system clock minus monotonic clock [ns].
        samples: ff_control's sample trace rows (callback start monotonic ns, stamp ns, ...).
        netft: netft_node's rows (arrival ns, stamp ns, published ns; system clock).
        bridge: the bridge's rows (goal acceptance monotonic ns, kind, packet queued ns[,
            packet into the socket ns[, goal request at the goal callback ns]]; 0 when not
            known).
        stages: ff_control's stage stamps per increment (:func:`read_stages`).
        gc_passes: ff_control's collector passes (start ns, duration ns, generation, ...).
        arrivals: per packet of ``rx``, its kernel arrival at the D71's socket [monotonic s]
            (:func:`read_motion_arrivals`; nan: not known).

    Returns:
        Arrays of equal length, one entry per increment matched to a packet: ``total``
        (record read -> packet at the emulator), ``from_arrival`` (record arrival -> packet
        at the emulator), ``wire`` and ``wire_from_arrival`` (the same to the packet into
        the socket), ``d71`` and ``d71_from_arrival`` (the same to the kernel's arrival of
        the packet at the D71's socket) and one per :data:`PARTS`.
    """
    callback = {stamp: start for start, stamp, *_ in samples}
    published = {stamp: (arrival, pub) for arrival, stamp, pub in netft}
    queued = {row[0]: row[2] for row in bridge if len(row) > 2}
    written = {row[0]: row[3] for row in bridge if len(row) > 3 and row[3]}
    requested = {row[0]: row[4] for row in bridge if len(row) > 4 and row[4]}
    goal_starts = sorted(start for start, *_ in bridge)
    sends = [t for t, _, _ in trace]
    stages = stages or {}
    passes = sorted(gc_passes or [])
    out: dict[str, list[float]] = {k: [] for k in ("total", "from_arrival", "wire",
                                                   "wire_from_arrival", "d71",
                                                   "d71_from_arrival", "timed_out", *PARTS)}
    arrivals = arrivals if arrivals is not None and len(arrivals) == len(rx) else None
    nan = float("nan")
    for i, (t_send, stamp, _kind) in enumerate(trace):
        if not stamp:
            continue
        limit = sends[i + 1] if i + 1 < len(sends) else None
        j = bisect.bisect_left(rx, t_send * 1e-9)
        if j >= len(rx) or (limit is not None and rx[j] >= limit * 1e-9):
            continue
        rx_ns = rx[j] * 1e9
        stamp_mono = stamp - offset_ns
        arrival, pub = published.get(stamp, (0, 0))
        arrival_mono = arrival - offset_ns if arrival else nan
        cb = callback.get(stamp)
        k = bisect.bisect_left(goal_starts, t_send)
        goal = (goal_starts[k] if k < len(goal_starts) and goal_starts[k] <= rx_ns
                and (limit is None or goal_starts[k] < limit) else None)
        out["total"].append(rx_ns - stamp_mono)
        out["from_arrival"].append(rx_ns - arrival_mono)
        out["netft_node"].append(pub - arrival if arrival and pub else nan)
        out["sensor_node"].append(cb - arrival_mono if cb is not None else nan)
        out["decision"].append(t_send - cb if cb is not None else nan)
        st = stages.get(t_send, {})
        seen, woke, computed = st.get("sample_in"), st.get("woke"), st.get("computed")
        allowed = st.get("allowed")
        out["decision_pacing"].append(max(0, allowed - seen) if seen and allowed else nan)
        out["decision_sample"].append(seen - cb if seen and cb is not None else nan)
        out["decision_wake"].append(woke - seen if seen and woke else nan)
        out["decision_compute"].append(computed - woke if woke and computed else nan)
        out["decision_send"].append(t_send - computed if computed else nan)
        returned = st.get("returned")
        out["send_call"].append(returned - t_send if returned else nan)
        # 1e9 per timed-out wake-up: the part arrays are scaled by 1e-9 below.
        out["timed_out"].append(st["timed_out"] * 1e9 if st else nan)
        out["decision_gc"].append(gc_pause_ns(passes, cb, returned or t_send)
                                  if passes and cb is not None else nan)
        out["action"].append(goal - t_send if goal is not None else nan)
        request = requested.get(goal) if goal is not None else None
        out["action_request"].append(request - t_send if request else nan)
        out["action_accept"].append(goal - request if request else nan)
        out["bridge"].append(rx_ns - goal if goal is not None else nan)
        out["bridge_check"].append(queued[goal] - goal if goal in queued else nan)
        sent = written.get(goal) if goal is not None else None
        out["bridge_socket"].append(sent - goal if sent else nan)
        out["emulator_read"].append(rx_ns - sent if sent else nan)
        at = arrivals[j] * 1e9 if arrivals is not None else nan
        out["d71"].append(at - stamp_mono)
        out["d71_from_arrival"].append(at - arrival_mono)
        out["bridge_d71"].append(at - goal if goal is not None else nan)
        out["loopback"].append(at - sent if sent else nan)
        out["arrival_read"].append(rx_ns - at)
        out["wire"].append(sent - stamp_mono if sent else nan)
        out["wire_from_arrival"].append(sent - arrival_mono if sent else nan)
    return {k: np.array(v) * 1e-9 for k, v in out.items()}


def summarize(parts: dict[str, np.ndarray]) -> dict:
    """p50/p99 [ms] of each part, and which part dominates the slowest 1 % of cycles.

    ``tail_ms``: the mean of each part over the slowest 1 % of cycles (at least one: what a
    p99 cycle is made of); ``dominant``: the largest of those (sensor_node's
    netft_node share is inside sensor_node, so it is not a candidate of its own).
    """
    def pct(values: np.ndarray, q: float) -> float:
        values = values[np.isfinite(values)]
        return float(np.percentile(values, q)) * 1e3 if len(values) else float("nan")

    # The headline: the kernel's arrival of the packet at the D71's socket where sim_cell
    # logged it (what a capture on the wire shows; a real D71 is not on the PC, so its
    # wake-up to read is not the PC's), else the emulator's read (an upper bound).
    d71 = parts.get("d71")
    on_wire = d71 is not None and len(d71) > 0 and bool(np.isfinite(d71).all())
    # It starts at the record's arrival at netft_node (the definition), over the
    # cycles whose arrival netft_node traced (the headline row counts them); at the read
    # only when none was traced: a few cycles without it never switch the start point to
    # the later, kinder one.
    arrived = parts.get("d71_from_arrival")
    from_arrival = on_wire and arrived is not None and bool(np.isfinite(arrived).any())
    total = arrived if from_arrival else d71 if on_wire else parts["total"]
    out = {"headline": "d71_arrival" if on_wire else "emulator_read",
           "headline_from": "record_arrival" if from_arrival else "record_read",
           "from_arrival_p50_ms": pct(parts["from_arrival"], 50),
           "from_arrival_p99_ms": pct(parts["from_arrival"], 99)}
    for key in ("wire", "wire_from_arrival", "d71", "d71_from_arrival"):
        if key in parts:
            out[f"{key}_p50_ms"] = pct(parts[key], 50)
            out[f"{key}_p99_ms"] = pct(parts[key], 99)
            out[f"{key}_cycles"] = int(np.isfinite(parts[key]).sum())
    for name in PARTS:
        out[f"{name}_p50_ms"] = pct(parts[name], 50)
        out[f"{name}_p99_ms"] = pct(parts[name], 99)
        out[f"{name}_cycles"] = int(np.isfinite(parts[name]).sum())
    tail: dict[str, float] = {}
    timed_total = int(np.isfinite(total).sum())
    if timed_total:
        # the slowest 1 % of the cycles the headline times (an untimed one is never "slow")
        order = np.argsort(np.where(np.isfinite(total), total, -np.inf), kind="stable")
        slow = order[-max(1, int(np.ceil(0.01 * timed_total))):]
        for name in PARTS:
            values = parts[name][slow]
            values = values[np.isfinite(values)]
            tail[name] = float(values.mean()) * 1e3 if len(values) else float("nan")
    out["tail_ms"] = tail
    if "timed_out" in parts:
        # The share of cycles whose goal-thread wake-up was a timeout (the cycle came due by
        # time, on a sample that had waited), overall and in the slowest 1 %.
        timed = parts["timed_out"]
        known = np.isfinite(timed)
        out["timed_out_share"] = float(timed[known].mean()) if known.any() else float("nan")
        if timed_total:
            slow_t = timed[slow][np.isfinite(timed[slow])]
            out["timed_out_share_tail"] = (float(slow_t.mean()) if len(slow_t)
                                           else float("nan"))
    pacing = parts.get("decision_pacing")
    if pacing is not None and np.isfinite(pacing).any() and timed_total:
        # The PC's own latency: the headline less the time the sample waited for the loop's
        # cycle period or for room in the D71's queue (brief: that wait is not the PC's);
        # and the headline over the cycles whose sample waited for neither.
        known = np.isfinite(pacing)
        own = total[known] - pacing[known]
        out["pc_own_p50_ms"], out["pc_own_p99_ms"] = pct(own, 50), pct(own, 99)
        unpaced = total[known & (pacing <= 0)]
        out["unpaced_cycles"] = int(len(unpaced))
        out["unpaced_p50_ms"], out["unpaced_p99_ms"] = pct(unpaced, 50), pct(unpaced, 99)
    gc_part = parts.get("decision_gc")
    if gc_part is not None and np.isfinite(gc_part).any():
        known = gc_part[np.isfinite(gc_part)]
        out["gc_cycles_share"] = float((known > 0).mean())
    heads = HEADLINE_PARTS if on_wire else (*HEADLINE_PARTS[:-1], "bridge")
    candidates = {k: v for k, v in tail.items() if k in heads and np.isfinite(v)}
    out["dominant"] = max(candidates, key=candidates.get) if candidates else ""
    return out


def run(cycles: int = 10000, sensor_rate: float = 1000.0, timeout_per_cycle: float = 0.5,
        idle_s: float = 10.0, executor: str | None = None, priority: str = "fifo",
        sim_priority: str = "off", profile: str | None = None, capture: bool = True
        ) -> dict:
    """Run the cell until ``cycles`` increments were traced; return the latency figures.

    Before the goal, the cell idles ``idle_s`` seconds (no goal, sensor streaming): each
    node's CPU then, and during the goal, is reported (``node_cpu_idle_share_of_one_core``,
    ``node_cpu_share_of_one_core``), and per message handled (``cpu_per_message_us``).
    ``executor``: ff_control's (its parameter ``executor``; None: config/cell.yaml's).
    ``priority``: the PC nodes' scheduling priority, as bringup gives it
    (:mod:`ff_tools.priority`: ``fifo[:N]``, ``nice[:N]``, ``off``); what each node's
    threads ran at, read back from the kernel at the goal's end, is in ``priority_used``,
    and each node's run-queue wait (runnable without a CPU) in ``runqueue_wait``.
    ``sim_priority``: sim_cell's, the same way (``off``: as started). It stands in for the
    D71 and the Net F/T box, hardware that never waits for the PC's CPU; starved by the
    raised PC nodes it sends records late (gaps at netft_node) and reads packets late.
    ``profile``: the D71 timing profile (``ideal`` | ``d71_conservative``, the files of
    :data:`ff_tools.bench.loops.PROFILE_FILES`); None: command latency 0 and the rest of
    config/cell.yaml's sim_cell block (what ``ideal`` holds too).
    ``capture``: capture the D71 link on ``lo`` (:mod:`.wire_capture`, needs CAP_NET_RAW)
    and end the headline at each motion packet's own segment arrival, where sim_cell's
    socket stamp (KA) is late when a later segment merged into the packet's before its
    read; without the capture (not permitted, or a packet it missed) the KA stamps.
    """
    setting = prio.parse(priority)
    sim_setting = prio.parse(sim_priority)
    use_own_domain()
    # The trace files' folder exists before the cell: a fresh temp folder for them.
    folder = Path(tempfile.mkdtemp(prefix="bench_latency_trace_"))
    paths = {name: folder / f"{name}.trace" for name in TRACE_ENV}
    trace_path = paths["increments"]
    sim_params: dict = {"sensor_rate": sensor_rate, "command_latency": 0.0}
    if profile is not None:
        from .loops import profile_file

        sim_params["d71_timing_file"] = str(profile_file(profile))
    captures: list[WireCapture] = []

    def capture_link(cell) -> None:
        # From the bridge's first segment on (its SYN): each motion packet's own arrival.
        found = WireCapture.open(cell.ports.d71) if capture else None
        if found is not None:
            captures.append(found.start())

    try:
        cell, op = start_cell("bench_latency_", sim_params=sim_params,
                              ff_params={"executor": executor} if executor else None,
                              env={env: str(paths[name]) for name, env in TRACE_ENV.items()},
                              before_start=capture_link)
    except BaseException:
        for c in captures:
            c.stop()
        raise
    pids = cell_pids(cell)
    applied = {name: prio.apply(pid, setting).describe() for name, pid in pids.items()
               if name in prio.PC_NODES}
    if "sim_cell" in pids and str(sim_setting) != "off":
        applied["sim_cell"] = prio.apply(pids["sim_cell"], sim_setting).describe()
    pusher = PushingOperator(op)
    load = [load_average()[0]]
    used: dict[str, str] = {}
    try:
        skip = len(read_trace(trace_path))            # the moves of start_cell (none: Move)
        idle0, t_idle = process_cpu(pids), time.monotonic()
        threads0 = thread_cpu_of(pids, "ff_control")
        time.sleep(idle_s)
        idle_elapsed = time.monotonic() - t_idle
        windows = {"idle": (t_idle, t_idle + idle_elapsed)}
        idle = {name: (c - idle0.get(name, 0.0)) / idle_elapsed
                for name, c in process_cpu(pids).items()}
        threads_idle = (threads0, thread_cpu_of(pids, "ff_control"))
        pusher.start()
        t0 = time.monotonic()
        cpu0 = process_cpu(pids)
        threads1 = thread_cpu_of(pids, "ff_control")
        sched0 = {name: prio.schedstat(pid) for name, pid in pids.items()}
        deadline = t0 + 60.0 + cycles * timeout_per_cycle
        while time.monotonic() < deadline:
            n = len(read_trace(trace_path)) - skip
            if n >= cycles:
                break
            time.sleep(1.0)
            if int(time.monotonic() - t0) % 30 == 0:
                load.append(load_average()[0])
        elapsed = time.monotonic() - t0
        windows["goal"] = (t0, t0 + elapsed)
        cpu = {name: (c - cpu0.get(name, 0.0)) / elapsed
               for name, c in process_cpu(pids).items()} if elapsed else {}
        threads_goal = (threads1, thread_cpu_of(pids, "ff_control"))
        sched = {name: [b - a for a, b in zip(sched0[name], prio.schedstat(pid), strict=True)]
                 for name, pid in pids.items()}
        used = {name: prio.observed(pid) for name, pid in pids.items()}
    finally:
        pusher.stop()
        op.close()
        cell.stop()
        for c in captures:
            c.stop()
    offset = clock_offset_ns()
    trace = read_trace(trace_path)[skip:skip + cycles]
    rx = read_motion_rx(cell.wire_log)
    lat = correlate(trace, rx, offset)
    load.append(load_average()[0])
    samples, netft = read_columns(paths["samples"], 3), read_columns(paths["netft"], 3)
    bridge = [row for n in (5, 4, 3) for row in read_columns(paths["bridge"], n)]
    gc_passes = read_columns(paths["gc"], 4)
    arrivals, merged = read_motion_arrivals(cell.wire_log)
    socket_arrivals = arrivals
    agreement: dict[str, int] = {}
    source = "socket"
    if captures:
        captured = match_motion(captures[0].packets(), read_motion_keys(cell.wire_log),
                                offset)
        agreement = capture_agreement(captured, arrivals)
        if len(captured) == len(rx) and np.isfinite(captured).all():
            arrivals, source = captured, "capture"
    stages = read_stages(trace_path)
    parts = cycle_parts(trace, rx, offset, samples, netft, bridge, stages, gc_passes, arrivals)
    summary = summarize(parts)
    if source == "capture":
        # The same headline from sim_cell's socket stamps, beside it (merged: late).
        on_socket = cycle_parts(trace, rx, offset, samples, netft, bridge, stages, gc_passes,
                                socket_arrivals)["d71_from_arrival"]
        known = on_socket[np.isfinite(on_socket)] * 1e3
        if len(known):
            summary["socket_d71_from_arrival_p50_ms"] = float(np.percentile(known, 50))
            summary["socket_d71_from_arrival_p99_ms"] = float(np.percentile(known, 99))
    per_sample = cpu_per_message(
        {"idle": idle, "goal": cpu}, windows,
        {"ff_control": [row[0] for row in samples],
         "netft_node": [row[2] - offset for row in netft]})

    def pct(key: str, q: float) -> float:
        values = lat[key]
        return float(np.percentile(values, q)) * 1e3 if len(values) else float("nan")

    return {"cycles_requested": cycles, "cycles_traced": len(trace),
            "cycles_matched": int(len(lat["total"])), "unmatched": lat["unmatched"],
            "elapsed_s": round(elapsed, 1), "sensor_rate_hz": sensor_rate,
            "cycles_per_s": round(len(trace) / elapsed, 1) if elapsed else 0.0,
            "p50_ms": pct("total", 50), "p90_ms": pct("total", 90), "p99_ms": pct("total", 99),
            "max_ms": pct("total", 100),
            "decide_p50_ms": pct("decide", 50), "decide_p99_ms": pct("decide", 99),
            "transit_p50_ms": pct("transit", 50), "transit_p99_ms": pct("transit", 99),
            "goal_restarts": pusher.restarts, "goal_ends": pusher.ends[:5],
            **summary,
            "node_cpu_share_of_one_core": {k: round(v, 3) for k, v in cpu.items()},
            "node_cpu_idle_share_of_one_core": {k: round(v, 3) for k, v in idle.items()},
            "cpu_per_message_us": per_sample,
            "ff_control_threads_share_of_one_core": {
                "idle": thread_groups(pids.get("ff_control"), *threads_idle, idle_elapsed,
                                      idle.get("ff_control")),
                "goal": thread_groups(pids.get("ff_control"), *threads_goal, elapsed,
                                      cpu.get("ff_control"))},
            "ff_control_thread_wakes_per_s": {
                "idle": thread_wakes(pids.get("ff_control"), *threads_idle, idle_elapsed),
                "goal": thread_wakes(pids.get("ff_control"), *threads_goal, elapsed)},
            "load_average_1min": load, "logs": str(cell.log_dir), "trace": str(folder),
            "ff_control_executor": executor or "config/cell.yaml",
            "priority_asked": str(setting), "priority_applied": applied,
            "sim_priority_asked": str(sim_setting),
            "timing_profile": profile or "none (command latency 0)",
            "arrival_source": source, "capture_agreement": agreement,
            "priority_used": used,
            "runqueue_wait": runqueue_wait(sched, elapsed, len(trace)),
            "gc_passes": gc_summary(gc_passes, windows["goal"]),
            "motion_packets": len(rx), "arrival_stamps": int(np.isfinite(arrivals).sum()),
            "arrival_stamps_merged": merged}


def gc_summary(passes: list[tuple[int, ...]], window: tuple[float, float]
               ) -> dict[str, dict[str, float]]:
    """ff_control's collector passes in the goal window, per generation: count, per second,
    the longest and the total pause [ms]."""
    start, end = int(window[0] * 1e9), int(window[1] * 1e9)
    out: dict[str, dict[str, float]] = {}
    seconds = (end - start) * 1e-9
    for begin, duration, generation, _collected in passes:
        if start <= begin < end:
            g = out.setdefault(str(generation), {"count": 0, "max_ms": 0.0, "total_ms": 0.0})
            g["count"] += 1
            g["max_ms"] = max(g["max_ms"], duration * 1e-6)
            g["total_ms"] += duration * 1e-6
    for g in out.values():
        g["per_s"] = round(g["count"] / seconds, 1) if seconds else 0.0
        g["max_ms"], g["total_ms"] = round(g["max_ms"], 3), round(g["total_ms"], 1)
    return out


def runqueue_wait(sched: dict[str, list[int]], elapsed: float, cycles: int
                  ) -> dict[str, dict[str, float]]:
    """Per node, its threads' run-queue wait (runnable, no CPU) over the goal window.

    ``ms_per_s``: summed over threads, per second of the window; ``us_per_wake``: per time
    slice (a wake-up that got a CPU); ``us_per_cycle``: per traced increment. The
    scheduling share of the latency, apart from the work: a node whose threads wait for a
    CPU adds that wait to every hop they serve.
    """
    out = {}
    for name, (_run_ns, wait_ns, slices) in sched.items():
        out[name] = {"ms_per_s": round(wait_ns / 1e6 / elapsed, 2) if elapsed else 0.0,
                     "us_per_wake": round(wait_ns / 1e3 / slices, 1) if slices else 0.0,
                     "us_per_cycle": round(wait_ns / 1e3 / cycles, 1) if cycles else 0.0}
    return out


def cpu_per_message(shares: dict[str, dict[str, float]],
                    windows: dict[str, tuple[float, float]],
                    times_ns: dict[str, list[int]]) -> dict[str, dict[str, float]]:
    """CPU per message handled [µs] of each traced node, per window (idle, goal).

    A share of a core falls when a loaded machine drops best-effort samples; CPU per
    sample does not. ff_control's messages are its sample callbacks, netft_node's its
    /netft/wrench publishes (both traced, monotonic ns).

    Args:
        shares: per window, each node's CPU share of one core in it.
        windows: per window, its (start, end) monotonic times [s].
        times_ns: per node, the monotonic times [ns] of its messages.
    """
    out: dict[str, dict[str, float]] = {}
    for node, stamps in times_ns.items():
        ordered = sorted(stamps)
        for window, (start, end) in windows.items():
            share = shares.get(window, {}).get(node)
            n = (bisect.bisect_left(ordered, int(end * 1e9))
                 - bisect.bisect_left(ordered, int(start * 1e9)))
            if share is None or n == 0:
                continue
            out.setdefault(node, {})[window] = round(share * (end - start) / n * 1e6, 1)
            out[node][f"{window}_per_s"] = round(n / (end - start), 1)
    return out


def thread_cpu_of(pids: dict[str, int], name: str) -> dict:
    """Per thread of the named process (``netft_ingest.thread_cpu``); {} if it is gone."""
    from .netft_ingest import thread_cpu

    with contextlib.suppress(FileNotFoundError, ProcessLookupError, KeyError):
        return thread_cpu(pids[name])
    return {}


def thread_groups(pid: int | None, before: dict, after: dict, elapsed: float,
                  process_share: float | None) -> dict[str, float]:
    """A node's CPU by thread group between two :func:`thread_cpu_of` snapshots [share of
    one core]: ``executor`` (the main thread, which spins the executor), ``fast_dds`` (the
    ``dds.*`` threads) and ``other`` (the process's share less those two: the goal thread,
    the rest, and threads that ended in the window). Empty without the process."""
    if pid is None or not after or not elapsed or process_share is None:
        return {}

    def used(pick) -> float:
        return sum(cpu - before.get(tid, (name, 0.0, 0))[1]
                   for tid, (name, cpu, _) in after.items() if pick(tid, name)) / elapsed

    executor = used(lambda tid, _name: tid == pid)
    fast_dds = used(lambda tid, name: tid != pid and name.startswith("dds."))
    return {"executor": round(executor, 3), "fast_dds": round(fast_dds, 3),
            "other": round(max(0.0, process_share - executor - fast_dds), 3)}


def thread_wakes(pid: int | None, before: dict, after: dict, elapsed: float
                 ) -> dict[str, float]:
    """A node's wake-ups per second by thread group between two :func:`thread_cpu_of`
    snapshots (voluntary context switches: each one a sleep, then a wake-up that starts
    cold): ``executor``, ``fast_dds`` and ``other`` as :func:`thread_groups` (``other`` of the
    threads alive at both snapshots: the goal thread starts with its goal, so threads new
    in the window count from zero). Empty without the process."""
    if pid is None or not after or not elapsed:
        return {}

    def woke(pick) -> float:
        return sum(switches - before.get(tid, (name, 0.0, 0))[2]
                   for tid, (name, _, switches) in after.items() if pick(tid, name)) / elapsed

    return {"executor": round(woke(lambda tid, _name: tid == pid), 1),
            "fast_dds": round(woke(lambda tid, name: tid != pid and name.startswith("dds.")), 1),
            "other": round(woke(lambda tid, name: tid != pid and not name.startswith("dds.")),
                           1)}


def cell_pids(cell) -> dict[str, int]:
    """The pids of the cell's node processes by name (sim_cell, netft_node, ...)."""
    return {name: child.proc.pid for name, child in cell.procs.items()}


def process_cpu(pids: dict[str, int]) -> dict[str, float]:
    """utime + stime [s] per named process (ones that ended are left out)."""
    from .common import cpu_seconds

    out = {}
    for name, pid in pids.items():
        with contextlib.suppress(FileNotFoundError, ProcessLookupError):
            out[name] = cpu_seconds(pid)
    return out


def capture_rows(result: dict) -> list[Row]:
    """The headline from sim_cell's socket stamps beside the captured one, and how the two
    stamps agree per packet (none without a capture)."""
    agree = result.get("capture_agreement") or {}
    if not agree:
        return []
    out = [Row("latency", "  capture of the D71 link on lo: motion packets whose socket stamp "
               "(KA) equals their segment's capture stamp (within 20 µs)", agree["equal"],
               f"of {agree['both']}; socket stamp later (a later segment merged into the "
               f"packet's) {agree['socket_later']}, earlier {agree['socket_earlier']}",
               fmt=".0f")]
    if "socket_d71_from_arrival_p99_ms" in result:
        out.append(Row("latency", "  the headline from sim_cell's socket stamps (KA: a merged "
                       "packet carries the later segment's), p50/p99 [ms]",
                       result["socket_d71_from_arrival_p50_ms"],
                       f"p99 {result['socket_d71_from_arrival_p99_ms']:.2f}", fmt=".2f"))
    return out


def rows(result: dict) -> list[Row]:
    n = result["cycles_matched"]
    if result["cycles_requested"] > n:
        n = f"{n} of {result['cycles_requested']}"
    on_wire = result.get("headline") == "d71_arrival"
    from_arrival = on_wire and result.get("headline_from") == "record_arrival"
    head = "d71_from_arrival" if from_arrival else "d71"
    p99 = result[f"{head}_p99_ms"] if on_wire else result["p99_ms"]
    ok = p99 <= TARGET_P99_MS
    target = f"<= {TARGET_P99_MS:g} ms"
    if not ok and np.isfinite(p99):
        dominant = result.get("dominant", "")
        target += (f"; missed by {p99 - TARGET_P99_MS:.2f} ms, "
                   f"p99 cycles dominated by {dominant or '(parts not traced)'}")
    read = [
        Row("latency", f"record read by netft_node -> move read by the D71 emulator, p50 [ms] "
            f"({n} cycles)", result["p50_ms"], fmt=".2f"),
        Row("latency", f"record read by netft_node -> move read by the D71 emulator, p99 [ms] "
            f"({n} cycles)", p99 if not on_wire else result["p99_ms"],
            target if not on_wire else "sim_cell's own wake-up added: an upper bound, not "
            "the headline", ok if not on_wire else None, fmt=".2f"),
        Row("latency", "record arrival at netft_node -> move read by the D71 emulator, "
            "p50/p99 [ms]", result.get("from_arrival_p50_ms", float("nan")),
            f"p99 {result.get('from_arrival_p99_ms', float('nan')):.2f}", fmt=".2f"),
    ]
    out = read
    if on_wire:
        # The headline: the packet's arrival at the D71's socket as the kernel stamped it
        # (SO_TIMESTAMPNS; what a capture of the wire shows). A real D71 is hardware of its
        # own: sim_cell's wake-up to read the packet is not the PC's latency.
        # It starts at the record's arrival at netft_node (the definition).
        m = result[f"{head}_cycles"]
        start = "record arrival at netft_node" if from_arrival else "record read by netft_node"
        how = ("its segment captured on lo" if result.get("arrival_source") == "capture"
               else "sim_cell's socket stamp")
        other, other_key = (("record read by netft_node", "d71") if from_arrival else
                            ("record arrival at netft_node", "d71_from_arrival"))
        out = [
            Row("latency", f"{start} -> motion packet at the D71's socket (kernel arrival, "
                f"{how}, the headline), p50 [ms] ({m} cycles)", result[f"{head}_p50_ms"],
                fmt=".2f"),
            Row("latency", f"{start} -> motion packet at the D71's socket (kernel arrival, "
                f"{how}, the headline), p99 [ms] ({m} cycles; D71 timing "
                f"{result.get('timing_profile', 'none (command latency 0)')})", p99, target,
                ok, fmt=".2f"),
            Row("latency", f"{other} -> motion packet at the D71's socket (kernel arrival), "
                f"p50/p99 [ms]", result[f"{other_key}_p50_ms"],
                f"p99 {result[f'{other_key}_p99_ms']:.2f}", fmt=".2f"),
            *read,
            *capture_rows(result),
            Row("latency", "  motion packets with bytes queued behind them at the read "
                "(their kernel stamp may be a later segment's: late, never early)",
                result.get("arrival_stamps_merged", 0), f"of {result.get('arrival_stamps', 0)}"
                f" stamped, {result.get('motion_packets', 0)} motion packets", fmt=".0f")]
    if result.get("wire_cycles"):
        # The PC side alone: up to the packet's last byte into the D71 socket (the D71 is
        # not on a real cell's PC; the rows above add sim_cell's wake-up to read it).
        wire = result["wire_p99_ms"]
        wire_ok = wire <= TARGET_P99_MS
        wire_target = f"<= {TARGET_P99_MS:g} ms" + (
            "" if wire_ok else f"; missed by {wire - TARGET_P99_MS:.2f} ms")
        if on_wire:     # the headline above has the target (this plus the loopback hop)
            wire_ok, wire_target = None, "the bridge's write returned (the headline adds " \
                "the loopback delivery)"
        m = result["wire_cycles"]
        out += [
            Row("latency", f"record read by netft_node -> packet into the D71 socket, p50 [ms] "
                f"({m} cycles)", result["wire_p50_ms"], fmt=".2f"),
            Row("latency", f"record read by netft_node -> packet into the D71 socket, p99 [ms] "
                f"({m} cycles)", wire, wire_target, wire_ok, fmt=".2f"),
            Row("latency", "record arrival at netft_node -> packet into the D71 socket, "
                "p50/p99 [ms]", result["wire_from_arrival_p50_ms"],
                f"p99 {result['wire_from_arrival_p99_ms']:.2f}", fmt=".2f"),
        ]
    tail = result.get("tail_ms", {})
    for name in PARTS:
        key = f"{name}_p50_ms"
        if key not in result:
            continue
        out.append(Row("latency", f"  {PART_NAMES[name]}, p50/p99 [ms]", result[key],
                       f"p99 {result[f'{name}_p99_ms']:.2f}; in p99 cycles "
                       f"{tail.get(name, float('nan')):.2f}", fmt=".2f"))
    if np.isfinite(result.get("pc_own_p99_ms", float("nan"))):
        what = "motion packet at the D71's socket" if on_wire else "move read by the emulator"
        out += [
            Row("latency", f"  the headline less the sample's wait until ff_control saw the "
                f"cycle allowed (period, queue room: that wait holds the move result's hop, so "
                f"a lower bound of the PC's part; -> {what}), p50/p99 [ms]",
                result["pc_own_p50_ms"], f"p99 {result['pc_own_p99_ms']:.2f}", fmt=".2f"),
            Row("latency", "  the headline over the cycles whose sample waited for neither, "
                f"p50/p99 [ms] ({result['unpaced_cycles']} cycles)", result["unpaced_p50_ms"],
                f"p99 {result['unpaced_p99_ms']:.2f}", fmt=".2f")]
    if np.isfinite(result.get("timed_out_share", float("nan"))):
        out.append(Row("latency", "  cycles started by a timed-out wake-up (due by time, on "
                       "a sample that waited) [%]", 100 * result["timed_out_share"],
                       f"in p99 cycles {100 * result.get('timed_out_share_tail', math.nan):.0f}"
                       " %", fmt=".0f"))
    if "gc_cycles_share" in result:
        passes = result.get("gc_passes", {})
        out.append(Row("latency", "  cycles with a collector pass inside the decision [%]",
                       100 * result["gc_cycles_share"], "; ".join(
                           f"gen {g}: {v['count']} in the goal, longest {v['max_ms']:.2f} ms"
                           for g, v in sorted(passes.items())) or "none in the goal",
                       fmt=".1f"))
    out += [
        Row("latency", "  record -> increment sent by ff_control, p50/p99 [ms]",
            result["decide_p50_ms"], f"p99 {result['decide_p99_ms']:.2f}", fmt=".2f"),
        Row("latency", "  ff_control -> bridge -> D71, p50/p99 [ms]",
            result["transit_p50_ms"], f"p99 {result['transit_p99_ms']:.2f}", fmt=".2f"),
    ]
    used = result.get("priority_used", {})
    if used:
        pc = {k: v for k, v in sorted(used.items()) if k in prio.PC_NODES}
        raised = sum(1 for v in pc.values() if "normal" not in v and v != "ended")
        out.append(Row("latency", "PC nodes raised, of 3 (asked "
                       f"{result.get('priority_asked', '?')}; read back at the goal's end)",
                       raised, "; ".join(f"{k}: {v}" for k, v in pc.items()), fmt=".0f"))
        if "sim_cell" in used:
            out.append(Row("latency", "sim_cell (the D71 and Net F/T stand-in) ran at (asked "
                           f"{result.get('sim_priority_asked', 'off')})",
                           float("normal" not in used["sim_cell"]), used["sim_cell"],
                           fmt=".0f"))
    for name, wait in sorted(result.get("runqueue_wait", {}).items()):
        out.append(Row("latency", f"{name} run-queue wait in the goal [ms per s]",
                       wait["ms_per_s"], f"{wait['us_per_wake']:.0f} µs per wake-up, "
                       f"{wait['us_per_cycle']:.0f} µs per cycle", fmt=".2f"))
    idle = result.get("node_cpu_idle_share_of_one_core", {})
    for name, share in sorted(result.get("node_cpu_share_of_one_core", {}).items()):
        out.append(Row("latency", f"{name} CPU during the goal / idle [% of one core]",
                       100 * share, f"idle {100 * idle.get(name, float('nan')):.1f}",
                       fmt=".1f"))
    groups = result.get("ff_control_threads_share_of_one_core", {})
    goal, idle_groups = groups.get("goal", {}), groups.get("idle", {})
    if goal:
        def text(g: dict) -> str:
            return (f"goal thread + other {100 * g.get('other', float('nan')):.1f}, Fast DDS "
                    f"{100 * g.get('fast_dds', float('nan')):.1f}")
        out.append(Row("latency", "  ff_control's executor thread during the goal [% of one "
                                  "core]", 100 * goal.get("executor", float("nan")),
                       f"{text(goal)}; idle: executor "
                       f"{100 * idle_groups.get('executor', float('nan')):.1f}, "
                       f"{text(idle_groups)}", fmt=".1f"))
    wakes = result.get("ff_control_thread_wakes_per_s", {})
    goal_wakes, idle_wakes = wakes.get("goal", {}), wakes.get("idle", {})
    if goal_wakes:
        cycles = result.get("cycles_per_s") or float("nan")
        out.append(Row("latency", "  ff_control's goal thread + other wake-ups during the goal "
                                  "[per s]", goal_wakes.get("other", float("nan")),
                       f"{goal_wakes.get('other', float('nan')) / cycles:.1f} per increment; "
                       f"executor {goal_wakes.get('executor', float('nan')):.0f}, Fast DDS "
                       f"{goal_wakes.get('fast_dds', float('nan')):.0f} per s; idle: executor "
                       f"{idle_wakes.get('executor', float('nan')):.0f}, Fast DDS "
                       f"{idle_wakes.get('fast_dds', float('nan')):.0f}", fmt=".0f"))
    for name, per in sorted(result.get("cpu_per_message_us", {}).items()):
        what = "sample" if name == "ff_control" else "publish"
        out.append(Row("latency", f"{name} CPU per {what} during the goal / idle [µs]",
                       per.get("goal", float("nan")),
                       f"idle {per.get('idle', float('nan')):.0f} ({per.get('goal_per_s', 0):.0f}"
                       f" / {per.get('idle_per_s', 0):.0f} per s)", fmt=".0f"))
    return out
