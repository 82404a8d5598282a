"""The latency benchmark's cycle parts: per increment matched to its motion packet, the
latency split at each trace's stamps (:func:`cycle_parts`), and their percentiles and the
part that dominates the slowest cycles (:func:`summarize`).
"""

from __future__ import annotations

import bisect

import numpy as np

from .latency_traces import gc_pause_ns

PARTS = ("sensor_node", "netft_node", "decision", "decision_pacing", "decision_sample",
         "decision_wake",
         "decision_compute", "decision_send", "decision_gc", "action", "send_call",
         "action_request", "action_accept", "bridge", "bridge_check", "bridge_socket",
         "emulator_read", "bridge_d71", "loopback", "arrival_read")
#: The parts that add up to the headline (the kernel's arrival at the D71's socket), the
#: candidates for the part that dominates the slowest cycles; without arrival stamps
#: "bridge" (to the emulator's read) replaces "bridge_d71". The others are shares of these.
HEADLINE_PARTS = ("sensor_node", "decision", "action", "bridge_d71")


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
        bridge: the bridge's rows (check began monotonic ns, kind, packet queued ns[,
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
