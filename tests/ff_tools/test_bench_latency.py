"""The latency benchmark's cycle parts, on traces written the nodes' way (no cell)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ff_tools.bench.latency import (
    PART_NAMES,
    PARTS,
    cycle_parts,
    read_columns,
    rows,
    summarize,
    thread_groups,
    thread_wakes,
)
from kawasaki_bridge import trace as bridge_trace
from netft_node import trace as netft_trace

MS = 1_000_000          # [ns]
OFFSET = 1_700_000_000 * 1_000_000_000   # system minus monotonic [ns]


def cycle(t0_mono: int, *, wait=0.3, publish=0.2, dds=0.5, decide=1.0, action=2.0,
          bridge=0.7, check=0.4, socket=0.1, accept=0.3):
    """The trace rows of one cycle starting with a record arriving at ``t0_mono`` [ns];
    the part durations in [ms]."""
    arrival = t0_mono
    stamp = arrival + int(wait * MS)
    published = stamp + int(publish * MS)
    callback = published + int(dds * MS)
    send = callback + int(decide * MS)
    goal = send + int(action * MS)
    rx = goal + int(bridge * MS)
    return {"netft": (arrival + OFFSET, stamp + OFFSET, published + OFFSET),
            "sample": (callback, stamp + OFFSET, 40_000),
            "increment": (send, stamp + OFFSET, 8),
            "bridge": (goal, 8, goal + int(check * MS), goal + int((check + socket) * MS),
                       goal - int(accept * MS)),
            "rx": rx * 1e-9}


def build(cycles):
    return ([c["increment"] for c in cycles], sorted(c["rx"] for c in cycles),
            [c["sample"] for c in cycles], [c["netft"] for c in cycles],
            [c["bridge"] for c in cycles])


def test_parts_of_each_cycle_add_up_to_the_total():
    cycles = [cycle(10**12 + i * 10 * MS, action=2.0 + i) for i in range(5)]
    parts = cycle_parts(*build(cycles)[:2], OFFSET, *build(cycles)[2:])
    np.testing.assert_allclose(parts["netft_node"] * 1e3, 0.5)
    np.testing.assert_allclose(parts["sensor_node"] * 1e3, 1.0)
    np.testing.assert_allclose(parts["decision"] * 1e3, 1.0)
    np.testing.assert_allclose(parts["action"] * 1e3, [2, 3, 4, 5, 6])
    np.testing.assert_allclose(parts["bridge"] * 1e3, 0.7)
    np.testing.assert_allclose(parts["bridge_check"] * 1e3, 0.4)
    np.testing.assert_allclose(parts["bridge_socket"] * 1e3, 0.5)
    np.testing.assert_allclose(parts["action_accept"] * 1e3, 0.3)
    np.testing.assert_allclose(parts["action_request"] + parts["action_accept"],
                               parts["action"])
    np.testing.assert_allclose(parts["emulator_read"] * 1e3, 0.2)
    np.testing.assert_allclose(parts["wire"] + parts["emulator_read"], parts["total"])
    np.testing.assert_allclose(parts["wire_from_arrival"] - parts["wire"], 0.3e-3)
    np.testing.assert_allclose(
        parts["from_arrival"], parts["sensor_node"] + parts["decision"] + parts["action"]
        + parts["bridge"])
    np.testing.assert_allclose(parts["total"] * 1e3, parts["from_arrival"] * 1e3 - 0.3)


def test_missing_traces_leave_their_parts_nan_and_unmatched_cycles_out():
    cycles = [cycle(10**12 + i * 10 * MS) for i in range(4)]
    increments, rx, samples, netft, bridge = build(cycles)
    rx = rx[:3]                                   # the last increment never reached the D71
    parts = cycle_parts(increments, rx, OFFSET, samples[1:], [], bridge)
    assert len(parts["total"]) == 3
    assert np.isnan(parts["netft_node"]).all() and np.isnan(parts["from_arrival"]).all()
    assert math.isnan(parts["decision"][0]) and not np.isnan(parts["decision"][1:]).any()
    np.testing.assert_allclose(parts["bridge"] * 1e3, 0.7)
    # A bridge goal that starts after the packet arrived is not this cycle's.
    late = [(g + 5 * MS, k, q + 5 * MS, w + 5 * MS, r) for g, k, q, w, r in bridge]
    assert np.isnan(cycle_parts(increments, rx, OFFSET, samples, netft, late)["action"]).all()


def test_the_slow_cycles_say_which_part_dominates():
    cycles = [cycle(10**12 + i * 20 * MS) for i in range(300)]
    cycles += [cycle(10**12 + (300 + i) * 20 * MS, action=12.0) for i in range(4)]
    parts = cycle_parts(*build(cycles)[:2], OFFSET, *build(cycles)[2:])
    summary = summarize(parts)
    assert summary["dominant"] == "action"
    assert summary["tail_ms"]["action"] == pytest.approx(12.0)
    result = {"cycles_requested": 304, "cycles_matched": 304, "p50_ms": 4.9,
              "p99_ms": float(np.percentile(parts["total"], 99)) * 1e3,
              "decide_p50_ms": 1.5, "decide_p99_ms": 2.0, "transit_p50_ms": 2.7,
              "transit_p99_ms": 12.7, **summary}
    table = rows(result)
    p99_row = next(r for r in table if "p99 [ms]" in r.figure and "read" in r.figure)
    assert p99_row.ok is False and "dominated by action" in p99_row.target
    assert "missed by" in p99_row.target
    wire_row = next(r for r in table if "p99 [ms]" in r.figure and "socket" in r.figure)
    assert wire_row.ok is False and wire_row.measured == pytest.approx(
        float(np.percentile(parts["wire"], 99)) * 1e3)
    assert {f"{name}_p50_ms" for name in PARTS} <= set(result)


def test_trace_files_written_by_the_nodes_are_read_back(tmp_path, monkeypatch):
    monkeypatch.setenv(bridge_trace.ENV, str(tmp_path / "bridge.trace"))
    monkeypatch.setenv(netft_trace.ENV, str(tmp_path / "netft.trace"))
    b, n = bridge_trace.from_env(), netft_trace.from_env()
    b.goal_sent(41, 8)
    goal = object()
    b.goal_request(goal)
    b.goal_sent(50, 8, 77, b.request_seen(goal))
    assert b.request_seen(goal) == 0 and b.request_seen(object()) == 0  # once, that goal
    n.published(1, 2, 3)
    b.close()
    n.close()
    (tmp_path / "bridge.trace").open("a").write("123")     # torn
    rows_b = read_columns(tmp_path / "bridge.trace", 5)
    assert len(rows_b) == 2 and rows_b[0][:2] == (41, 8) and rows_b[0][2] > 41
    assert rows_b[0][3:] == (0, 0) and rows_b[1][3] == 77 and rows_b[1][4] > 0
    assert read_columns(tmp_path / "netft.trace", 3) == [(1, 2, 3)]
    assert read_columns(tmp_path / "absent.trace", 3) == []
    monkeypatch.delenv(bridge_trace.ENV)
    assert bridge_trace.from_env() is None


def test_ff_controls_cpu_is_split_into_executor_fast_dds_and_the_rest():
    """The main thread spins the executor; dds.* are Fast DDS's; the rest (the goal thread,
    and threads that ended in the window) is the process's share less those two."""
    pid = 4000
    before = {4000: ("python", 10.0, 0), 4001: ("dds.udp.7411", 2.0, 0),
              4002: ("python", 1.0, 0), 4003: ("python", 0.5, 0)}      # 4003 ends
    after = {4000: ("python", 12.0, 0), 4001: ("dds.udp.7411", 2.5, 0),
             4002: ("python", 1.5, 0), 4005: ("dds.ev.0", 0.25, 0)}    # 4005 is new
    groups = thread_groups(pid, before, after, 10.0, 0.35)
    assert groups == pytest.approx({"executor": 0.2, "fast_dds": 0.075, "other": 0.075})
    assert thread_groups(None, before, after, 10.0, 0.35) == {}
    result = {"cycles_requested": 1, "cycles_matched": 1, "p50_ms": 1.0, "p99_ms": 1.0,
              "decide_p50_ms": 1.0, "decide_p99_ms": 1.0, "transit_p50_ms": 1.0,
              "transit_p99_ms": 1.0,
              "ff_control_threads_share_of_one_core": {"goal": groups, "idle": groups}}
    row = next(r for r in rows(result) if "executor thread" in r.figure)
    assert row.measured == pytest.approx(20.0) and "Fast DDS 7.5" in row.target


def test_ff_controls_wake_ups_are_counted_per_thread_group_and_per_increment():
    """Voluntary switches per second: the main thread (executor), dds.* (Fast DDS) and the
    rest (the goal thread; one new in the window counts from zero); per increment in the
    row."""
    pid = 4000
    before = {4000: ("python", 10.0, 1000), 4001: ("dds.udp.7411", 2.0, 500),
              4002: ("python", 1.0, 40)}
    after = {4000: ("python", 12.0, 4600), 4001: ("dds.udp.7411", 2.5, 5000),
             4002: ("python", 1.5, 440), 4005: ("ff_control-goal", 0.2, 1100)}
    wakes = thread_wakes(pid, before, after, 10.0)
    assert wakes == {"executor": 360.0, "fast_dds": 450.0, "other": 150.0}
    assert thread_wakes(None, before, after, 10.0) == {}
    result = {"cycles_requested": 1, "cycles_matched": 1, "p50_ms": 1.0, "p99_ms": 1.0,
              "decide_p50_ms": 1.0, "decide_p99_ms": 1.0, "transit_p50_ms": 1.0,
              "transit_p99_ms": 1.0, "cycles_per_s": 20.0,
              "ff_control_thread_wakes_per_s": {"goal": wakes, "idle": wakes}}
    row = next(r for r in rows(result) if "wake-ups" in r.figure)
    assert row.measured == pytest.approx(150.0) and row.target.startswith("7.5 per increment")


def test_the_decision_splits_into_its_stages_and_counts_the_collector_inside(tmp_path):
    """ff_control's stage stamps (sample in, woke, computed, returned, timed out) split the
    decision; a collector pass inside a cycle is counted, one outside is not."""
    from ff_control.trace import IncrementTrace
    from ff_tools.bench.latency import gc_pause_ns, read_stages, read_trace

    cycles = [cycle(10**12 + i * 20 * MS, decide=3.0) for i in range(4)]
    path = tmp_path / "inc.trace"
    t = IncrementTrace(str(path))
    for i, c in enumerate(cycles):
        sent, stamp, kind = c["increment"]
        callback = c["sample"][0]
        # Cycles 0 and 1 could start 1.5 ms after their sample came in (the cycle period
        # or the queue), 2 and 3 before it (the sample itself started them).
        allowed = callback + MS // 10 + (3 * MS // 2 if i < 2 else -MS)
        t.increment_sent(stamp, kind, sent, (callback + MS // 10, callback + 2 * MS,
                                             sent - MS // 2, sent + MS // 5, i % 2, allowed))
    t.close()
    increments = read_trace(path)
    assert increments == [c["increment"] for c in cycles]
    stages = read_stages(path)
    # A 0.25 ms pass inside cycle 1's decision, one between cycles 2 and 3.
    inside = cycles[1]["sample"][0] + MS
    passes = [(inside, MS // 4, 0, 10), (cycles[2]["increment"][0] + 5 * MS, MS, 2, 0)]
    parts = cycle_parts(increments, build(cycles)[1], OFFSET, *build(cycles)[2:], stages,
                        passes)
    np.testing.assert_allclose(parts["decision_sample"] * 1e3, 0.1)
    np.testing.assert_allclose(parts["decision_wake"] * 1e3, 1.9)
    np.testing.assert_allclose(parts["decision_compute"] * 1e3, 0.5)
    np.testing.assert_allclose(parts["decision_send"] * 1e3, 0.5)
    np.testing.assert_allclose(parts["send_call"] * 1e3, 0.2)
    np.testing.assert_allclose(parts["decision_gc"] * 1e3, [0, 0.25, 0, 0])
    np.testing.assert_allclose(parts["decision_sample"] + parts["decision_wake"]
                               + parts["decision_compute"] + parts["decision_send"],
                               parts["decision"])
    np.testing.assert_allclose(parts["decision_pacing"] * 1e3, [1.5, 1.5, 0, 0])
    summary = summarize(parts)
    assert summary["timed_out_share"] == pytest.approx(0.5)
    assert summary["unpaced_cycles"] == 2
    total_ms = parts["total"] * 1e3
    assert summary["pc_own_p50_ms"] == pytest.approx(float(np.median(total_ms)) - 0.75)
    assert summary["unpaced_p99_ms"] == pytest.approx(float(np.percentile(total_ms[2:], 99)))
    assert summary["gc_cycles_share"] == pytest.approx(0.25)
    assert gc_pause_ns(passes, inside + MS // 8, inside + MS) == MS // 8
    # Without stage columns (an older trace) the stages are nan, the rest still there.
    plain = cycle_parts(increments, build(cycles)[1], OFFSET, *build(cycles)[2:])
    assert np.isnan(plain["decision_wake"]).all() and np.isfinite(plain["decision"]).all()


def test_the_headline_is_the_kernels_arrival_at_the_d71_socket_when_sim_cell_logs_it(tmp_path):
    """sim_cell's KA lines (kernel arrival of each packet at the D71's socket) pair with
    their motion RX lines; the headline then ends there, and the emulator's read (its own
    wake-up) stays beside it as an upper bound."""
    from ff_tools.bench.latency import read_motion_arrivals, read_motion_rx

    cycles = [cycle(10**12 + i * 20 * MS) for i in range(200)]
    cycles += [cycle(10**12 + (200 + i) * 20 * MS, bridge=9.0) for i in range(3)]
    increments, rx, samples, netft, bridge = build(cycles)
    # Each packet left the bridge's socket at 0.5 ms after acceptance and arrived 10 µs
    # later; the emulator read it at rx (0.7 ms, or 9 ms in the three slow ones).
    lines = ["1.000000 RX 000001 000000 000000 000000 000000 000000 000000 000000 000000"]
    for c in cycles:
        goal = c["bridge"][0]
        at = (goal + int(0.51 * MS)) * 1e-9
        lines += [f"{c['rx']:.6f} RX 000005 000008 000000 000001 000000 000000 000000 "
                  "000000 000000", f"{c['rx']:.6f} KA {at:.6f} 000005 000008 0"]
    lines.append(f"{c['rx'] + 1:.6f} RX 000006 000003 000000 000001 000000 000000 000000 "
                 "000000 000000")                             # no KA line: nan
    log = tmp_path / "wire.log"
    log.write_text("\n".join(lines) + "\n")
    arrivals, merged = read_motion_arrivals(log)
    assert len(arrivals) == len(read_motion_rx(log)) == len(cycles) + 1 and merged == 0
    assert math.isnan(arrivals[-1])
    parts = cycle_parts(increments, rx, OFFSET, samples, netft, bridge, arrivals=arrivals[:-1])
    np.testing.assert_allclose(parts["bridge_d71"] * 1e3, 0.51, atol=2e-3)
    np.testing.assert_allclose(parts["loopback"] * 1e3, 0.01, atol=2e-3)
    np.testing.assert_allclose(parts["d71"] + parts["arrival_read"], parts["total"])
    summary = summarize(parts)
    assert summary["headline"] == "d71_arrival"
    # The slow cycles' time went to the emulator's read: not the headline's, whose slowest
    # cycles the action hop (2 ms) leads.
    assert summary["dominant"] == "action" and summary["d71_from_arrival_p99_ms"] < 5.0
    assert summary["headline_from"] == "record_arrival"
    result = {"cycles_requested": 203, "cycles_matched": 203, "p50_ms": 5.0,
              "p99_ms": float(np.percentile(parts["total"], 99)) * 1e3,
              "decide_p50_ms": 1.0, "decide_p99_ms": 1.0, "transit_p50_ms": 3.0,
              "transit_p99_ms": 11.0, **summary}
    table = rows(result)
    headline = next(r for r in table if "p99 [ms]" in r.figure and "kernel arrival" in r.figure)
    assert headline.ok is True and headline.figure.startswith("record arrival at netft_node")
    assert headline.measured == pytest.approx(summary["d71_from_arrival_p99_ms"])
    read = next(r for r in table if "p99 [ms]" in r.figure and "read by the D71" in r.figure)
    assert read.ok is None and read.measured > 8.0 and "not the headline" in read.target
    # Without KA lines the emulator's read is the headline, as before.
    assert summarize(cycle_parts(increments, rx, OFFSET, samples, netft, bridge))[
        "headline"] == "emulator_read"


def test_a_cycle_without_the_records_arrival_never_moves_the_headlines_start():
    """Review (session 6): one cycle whose netft arrival was not traced switched the whole
    headline to "record read", the later and kinder start; it stays at the arrival, over
    the cycles that have it."""
    cycles = [cycle(10**12 + i * 20 * MS) for i in range(100)]
    parts = cycle_parts(*build(cycles)[:2], OFFSET, *build(cycles)[2:])
    parts["d71"] = parts["total"].copy()
    parts["d71_from_arrival"] = parts["from_arrival"].copy()
    whole = summarize(parts)
    parts["d71_from_arrival"][[3, 50]] = np.nan
    summary = summarize(parts)
    assert whole["headline_from"] == summary["headline_from"] == "record_arrival"
    assert summary["d71_from_arrival_cycles"] == 98
    assert summary["d71_from_arrival_p99_ms"] == pytest.approx(
        float(np.percentile(np.delete(parts["from_arrival"], [3, 50]), 99)) * 1e3)
    assert summary["dominant"] and summary["dominant"] == whole["dominant"]


def test_sim_cells_priority_is_read_back_on_a_row_of_its_own():
    cycles = [cycle(10**12 + i * 20 * MS) for i in range(10)]
    summary = summarize(cycle_parts(*build(cycles)[:2], OFFSET, *build(cycles)[2:]))
    result = {"cycles_requested": 10, "cycles_matched": 10, "p50_ms": 4.9, "p99_ms": 5.5,
              "decide_p50_ms": 1.0, "decide_p99_ms": 1.0, "transit_p50_ms": 3.0,
              "transit_p99_ms": 3.5, **summary, "priority_asked": "fifo:10",
              "sim_priority_asked": "fifo:11",
              "priority_used": {"ff_control": "SCHED_FIFO 10 (20 of 20 threads)",
                                "sim_cell": "SCHED_FIFO 11 (20 of 20 threads)"}}
    row = next(r for r in rows(result) if r.figure.startswith("sim_cell (the D71"))
    assert row.measured == 1 and "asked fifo:11" in row.figure and "SCHED_FIFO 11" in row.target
    result["priority_used"]["sim_cell"] = "normal (20 of 20 threads)"
    row = next(r for r in rows(result) if r.figure.startswith("sim_cell (the D71"))
    assert row.measured == 0


def test_the_action_hop_ends_where_the_bridge_trace_stamps_the_check():
    """The bridge trace's first column is when the goal callback began the check and send
    (it sends before rclpy accepts the goal): the action hop's label ends there and the
    bridge's parts begin there; none of them says "accepted"."""
    assert "check and send began" in bridge_trace.__doc__
    assert PART_NAMES["action"].endswith("-> the bridge's check begins)")
    for name in ("bridge", "bridge_d71"):
        assert PART_NAMES[name].startswith("bridge (the check begins ->")
    for name in ("action", "bridge", "bridge_check", "bridge_socket", "bridge_d71"):
        assert "accept" not in PART_NAMES[name]


def test_the_motion_packets_times_and_keys_come_from_the_same_rx_lines(tmp_path):
    """Only RX lines of Com 3 and 8 count (heartbeats, holds, TX and KA lines, torn lines do
    not); times and (ID, Com) keys pair one to one, in the log's order."""
    from ff_tools.bench.latency import read_motion_keys, read_motion_rx

    rest = "000000 000000 000000 000000 000000 000000 000000"
    log = tmp_path / "wire.log"
    log.write_text("\n".join([
        f"1.000000 RX 000000 000000 {rest}",                  # heartbeat
        f"1.100000 RX 000007 000003 {rest}",
        "1.100000 KA 1.099990 000007 000003 0",
        f"1.200000 TX 000007 000022 {rest}",                  # the reply, sent
        f"1.300000 RX 000008 000009 {rest}",                  # hold
        f"1.400000 RX 000009 000008 {rest}",
        "1.500000 RX",                                        # torn
        f"1.600000 RX 099999 000003 {rest}"]) + "\n")
    assert read_motion_rx(log) == [1.1, 1.4, 1.6]
    assert read_motion_keys(log) == [(7, 3), (9, 8), (99999, 3)]
