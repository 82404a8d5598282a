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
- kawasaki_bridge (``KAWASAKI_BRIDGE_TRACE``, kawasaki_bridge/trace.py): when its goal
  callback began each Move goal's check and send, and when its packet was queued to the I/O
  thread (monotonic);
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

import tempfile
import time
from pathlib import Path

import numpy as np

from .. import priority as prio
from .cellrun import PushingOperator, start_cell, use_own_domain
from .common import load_average
from .latency_cpu import (
    cell_pids,
    cpu_per_message,
    gc_summary,
    process_cpu,
    runqueue_wait,
    thread_cpu_of,
    thread_groups,
    thread_wakes,
)
from .latency_parts import HEADLINE_PARTS, PARTS, cycle_parts, summarize
from .latency_report import PART_NAMES, TARGET_P99_MS, capture_rows, rows
from .latency_traces import (
    MOTION_COMS,
    STAGES,
    TRACE_ENV,
    capture_agreement,
    clock_offset_ns,
    correlate,
    gc_pause_ns,
    read_columns,
    read_motion_arrivals,
    read_motion_keys,
    read_motion_rx,
    read_stages,
    read_trace,
)
from .wire_capture import WireCapture, match_motion

# The names of the modules split from this one, kept importable from here.
__all__ = ["HEADLINE_PARTS", "MOTION_COMS", "PARTS", "PART_NAMES", "STAGES", "TARGET_P99_MS",
           "TRACE_ENV", "capture_agreement", "capture_rows", "cell_pids", "clock_offset_ns",
           "correlate", "cpu_per_message", "cycle_parts", "gc_pause_ns", "gc_summary",
           "process_cpu", "read_columns", "read_motion_arrivals", "read_motion_keys",
           "read_motion_rx", "read_stages", "read_trace", "rows", "run", "runqueue_wait",
           "summarize", "thread_cpu_of", "thread_groups", "thread_wakes"]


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
