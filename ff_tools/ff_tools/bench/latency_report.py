"""The latency benchmark's report: the rows ``./run bench --only latency`` prints from
:func:`ff_tools.bench.latency.run`'s result.
"""

from __future__ import annotations

import math

import numpy as np

from .. import priority as prio
from .common import Row
from .latency_parts import PARTS

TARGET_P99_MS = 5.0        # issue 16, section 3: PC-side latency p99 on an idle machine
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
              "action": "action hop (increment sent -> the bridge's check begins)",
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
