"""The release time line of issue 16's hand-guiding pushes: where the release travel goes.

Per held push (:func:`ff_tools.bench.loops.hand_guiding` on the default loop), from the
cell's own records, each on the monotonic clock:

- **push end**: sim_cell's ``EV operator`` line with an all-zero wrench (the moment the hand's
  wrench changed at the simulated tool);
- **let-go record sent**: sim_cell's Net F/T send trace (``SIM_NETFT_TRACE``): the first burst
  of records generated after the push end (the first to carry the release) left the
  emulator; a real box streams evenly, so more than a record period here is the emulator's;
- **published**: netft_node's trace (``NETFT_NODE_TRACE``) of the let-go sample;
- **let-go sample**: the stamp (netft_node's read of the record batch; the older averages of
  a batch are stamped a publish period apart before it, so this split is indicative) of the
  sample whose callback sent the hold, or without ff_control's trace the first
  /ff_control/wrench_base sample after the push end that the release watch acts on: inside
  the deadband, or fallen from the push by more than ``let_go_drop`` (ff_control.loop);
- **callback**: ff_control's sample callback for that stamp (``FF_CONTROL_SAMPLE_TRACE``);
- **hold sent**: ff_control's log line ``release hold sent at monotonic ...``;
- **Com 9**: the hold packet in the D71 wire log (when the emulator took it off its socket);
- **taken**: the controller's next PC scan after it (``scan_period`` of the profile; at once
  when 0);
- **stopped**: the first state packet after which the flange moves no more than the pose
  resolution.

With the flange speed ``v`` at the push end (``loop_metrics.velocity_before`` the last
state before it) and the profile's ``hold_decel`` ``a``, the release travel is bounded below by
``v * (taken - push end) + v**2 / (2 a)`` (the second term 0 for an instant brake): the
flange goes on at ``v`` until the hold takes effect, then brakes.

:func:`timeline` is the pure part (tests feed it text and arrays); :func:`run` starts a
cell and pushes; ``scripts/bench_release.py`` prints the table.
"""

from __future__ import annotations

import bisect
import math
import re
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from .. import loop_metrics as lm
from .common import load_average, median

HOLD_COM = 9
#: [m] the D71's pose resolution (0.1 mm): a flange that moves no more has stopped.
POSE_RESOLUTION = 1e-4
#: [s] a sample stamp converted to monotonic time twice (two clock offsets) matches within
STAMP_MATCH = 5e-5
#: sim_cell's Net F/T sender at SCHED_FIFO above bringup's PC nodes (10): the box never
#: waits for the PC (sim_cell.scheduling.run_at_fifo)
NETFT_FIFO = 11
#: sim_cell's D71 receive task likewise: a real D71 reads its socket on its own CPU
D71_FIFO = 11
#: [s] a netft_node batch's older averages are stamped at most this long before its newest
BATCH_SPAN = 0.1
_HOLD_LOG = re.compile(r"release hold sent at monotonic ([0-9.]+) s")
#: The bridge's log line after it wrote a hold of /kawasaki/hold (its ROS stamp: system clock).
_BRIDGE_HOLD_LOG = re.compile(r"\[INFO\] \[([0-9.]+)\] \[kawasaki_bridge\]: hold sent: "
                              r"/kawasaki/hold")
#: The times the bridge's hold log line carries (kawasaki_bridge.node._hold_times).
_BRIDGE_HOLD_TIMES = re.compile(r"hold sent: /kawasaki/hold \(source ([0-9]+) received "
                                r"([0-9]+) system ns; taken ([0-9]+) written ([0-9]+) "
                                r"monotonic ns\)")
#: The hold's way through the bridge, split by its log line's times: (key, from, to).
HOLD_PARTS = (("hold_call", "hold_sent", "hold_source"),    # ff_control's call -> DDS write
              ("hold_wake", "hold_source", "hold_taken"),    # -> the bridge's thread took it
              ("hold_write", "hold_taken", "hold_written"),  # -> Com 9 into the socket
              ("hold_wire", "hold_written", "arrival"))      # -> the D71's socket (kernel)
#: Parts of the time line, in order: (key, from, to).
PARTS = (("sense", "push_end", "sample"),          # record + netft_node's batch
         ("delivery", "sample", "callback"),        # netft_node publish -> DDS -> ff_control
         ("decide", "callback", "hold_sent"),       # compensation, publishes, the watch
         ("transit", "hold_sent", "com9"),          # service -> bridge -> D71 socket
         ("scan", "com9", "taken"),                 # the D71's PC task
         ("brake", "taken", "stopped"))             # hold_decel (0: instant)
#: The sense + delivery split by the Net F/T and netft_node traces: (key, from, to).
SENSOR_PARTS = (("emit", "push_end", "emitted"),       # the emulated box's record out
                ("netft", "emitted", "published"),     # netft_node: read, average, publish
                ("dds", "published", "callback"))      # DDS -> ff_control's callback
FIGURES = ("release_mm", "v_mm_s", "push_end_to_taken_ms", "bound_mm", "to_taken_mm",
           "v_taken_mm_s", "brake_taken_mm", "service_ms", "to_socket_ms", "d71_read_ms",
           "emit_ms", "netft_ms", "dds_ms") + tuple(
    f"{p[0]}_ms" for p in PARTS + HOLD_PARTS)


def profile_timing(path: Path) -> dict:
    """The ``d71_timing`` block of a timing profile file."""
    return yaml.safe_load(Path(path).read_text())["d71_timing"]


def hold_log_times(text: str) -> list[float]:
    """Monotonic times [s] of ff_control's release holds in its log."""
    return [float(m.group(1)) for m in _HOLD_LOG.finditer(text)]


def bridge_hold_times(text: str, offset_ns: int) -> list[float]:
    """Monotonic times [s] of the bridge's holds of /kawasaki/hold in its log: the log's
    system-clock stamp less ``offset_ns`` (system minus monotonic), taken just after the
    hold went into the socket (indicative: a thread preempted before the log call logs
    late)."""
    return [float(m.group(1)) - offset_ns * 1e-9 for m in _BRIDGE_HOLD_LOG.finditer(text)]


def bridge_hold_marks(text: str, offset_ns: int) -> list[tuple[float, float, float]]:
    """(source, taken, written) [s, monotonic] of each hold of /kawasaki/hold whose bridge
    log line carries its times: the request's DDS source stamp (ff_control's write; its
    system-clock stamp less ``offset_ns``; NaN when the middleware gave none), when the
    bridge's thread took it and when its Com 9 went into the socket (NaN: queued for the
    I/O thread). The line's reception stamp is not used: Fast DDS (rmw_fastrtps, Jazzy)
    gives the source stamp there too (equal in every hold of every run)."""
    out = []
    for m in _BRIDGE_HOLD_TIMES.finditer(text):
        source, taken, written = int(m.group(1)), int(m.group(3)), int(m.group(4))
        out.append(((source - offset_ns) * 1e-9 if source else math.nan, taken * 1e-9,
                    written * 1e-9 if written else math.nan))
    return out


def sample_callbacks(text: str) -> dict[int, float]:
    """ff_control's sample trace: stamp [ns, system clock] -> callback start [s, monotonic]."""
    out = {}
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 3:
            out[int(parts[1])] = int(parts[0]) * 1e-9
    return out


def emulator_bursts(text: str, offset_ns: int = 0) -> np.ndarray:
    """sim_cell's Net F/T send trace (``SIM_NETFT_TRACE``, :mod:`sim_cell.netft_server`) as
    rows (generated, first record due, last record due [s], first RDT sequence, records,
    sent [s]); times on the monotonic clock less ``offset_ns`` (0: the emulator's own, also
    monotonic). Torn lines are skipped."""
    rows = []
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 6 and all(p.isdigit() for p in parts):
            v = [int(p) for p in parts]
            rows.append([(v[0] - offset_ns) * 1e-9, (v[1] - offset_ns) * 1e-9,
                         (v[2] - offset_ns) * 1e-9, v[3], v[4], (v[5] - offset_ns) * 1e-9])
    return np.array(rows, dtype=float).reshape(-1, 6)


def stream_figures(bursts: np.ndarray) -> dict:
    """How evenly the emulated Net F/T streamed: each burst's first record's lateness
    (generated - due) p50 / p99 / max [ms], the longest gap between bursts [ms] and the
    records per burst (1.0: every record on its own schedule; a real box streams evenly)."""
    if len(bursts) < 2:
        return {}
    late = (bursts[:, 0] - bursts[:, 1]) * 1e3
    return {"record_late_p50_ms": float(np.percentile(late, 50)),
            "record_late_p99_ms": float(np.percentile(late, 99)),
            "record_late_max_ms": float(late.max()),
            "burst_gap_max_ms": float(np.diff(bursts[:, 0]).max() * 1e3),
            "records_per_burst": float(bursts[:, 4].mean()), "bursts": len(bursts)}


def published_samples(rows, offset_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """netft_node's trace rows (arrival, stamp, published [ns, system clock];
    :func:`netft_node.trace.read`) as (stamps, published) [s, monotonic], sorted by stamp."""
    pairs = sorted(((st - offset_ns) * 1e-9, (pub - offset_ns) * 1e-9) for _, st, pub in rows)
    return (np.array([p[0] for p in pairs], dtype=float),
            np.array([p[1] for p in pairs], dtype=float))


def timeline(wire_text: str, sample_t, sample_force, t0: float, t1: float, *,
             push_n: float, drop_n: float, deadband_n: float, scan_period: float,
             hold_decel: float, holds_sent=(), callbacks=None, bridge_holds=(),
             bursts=None, published=None, hold_marks=()) -> dict:
    """The release time line of the push whose end falls in (t0, t1].

    Args:
        wire_text: the D71 wire log (operator events, Com 9, state packets Com 20).
        sample_t: stamps of the compensated base wrench samples [s, monotonic].
        sample_force: their force along the push [N] (the push's sign: positive).
        push_n: the push [N]; ``drop_n``: the release watch's fall (ff_control's
            ``let_go_drop``); ``deadband_n``: ``deadband_force``.
        scan_period, hold_decel: the timing profile's [s], [m/s^2].
        holds_sent: ff_control's release hold times [s].
        bridge_holds: the bridge's hold log times [s] (:func:`bridge_hold_times`): they split
            "transit" into ``service_ms`` (ff_control's call -> the hold in the bridge's
            socket) and ``d71_read_ms`` (-> the emulator's read of it: its own wake-up).
        callbacks: (sample stamp [s], ff_control's callback start [s]) pairs sorted by
            stamp, or None. With them the let-go sample is the one whose callback sent the
            hold (the last begun after the push end and before the hold); else the first of
            ``sample_t`` that the watch acts on (matched to its callback within
            :data:`STAMP_MATCH`).
        bursts: the Net F/T emulator's sends (:func:`emulator_bursts`), or None: the first
            generated after the push end is the let-go record's (``emit_ms``).
        published: netft_node's (stamps, published) (:func:`published_samples`: a row per
            batch, its newest stamp), or None: when the batch of the let-go sample was
            published (``netft_ms``, ``dds_ms``).
        hold_marks: the bridge's (source, taken, written) of its holds
            (:func:`bridge_hold_marks`): they split the hold's way (:data:`HOLD_PARTS`).

    Returns:
        Times of each mark (NaN when it is not found), the parts [ms], v [mm/s], the release
        travel [mm] (ff_tools.loop_metrics.release_travel) and the bound [mm].

    Raises:
        ValueError: no push end in (t0, t1] or no state packet before it.
    """
    end = lm.push_ended(wire_text, t0, t1)
    if end is None:
        raise ValueError(f"no push end in ({t0:.3f}, {t1:.3f}]")
    t, p = _states(wire_text, t0 - 1.0, t1)
    i = int(np.searchsorted(t, end, side="right")) - 1
    if i < 1:
        raise ValueError(f"no state packets before the push end {end:.3f}")
    v = float(np.linalg.norm(lm.velocity_before(t, p, i)))
    marks = {"push_end": end}
    st, sf = np.asarray(sample_t, dtype=float), np.asarray(sample_force, dtype=float)
    order = np.argsort(st, kind="stable")
    st, sf = st[order], sf[order]
    sent = [h for h in holds_sent if end - 0.05 < h <= t1]
    marks["hold_sent"] = sent[0] if sent else math.nan
    acted = (st > end) & ((np.abs(sf) <= deadband_n) | (push_n - sf > drop_n))
    marks["sample"] = float(st[acted][0]) if acted.any() else math.nan
    marks["callback"] = math.nan
    if callbacks:
        # The hold goes out inside a sample's callback: the last one begun between the push
        # end and the hold (the subscriber here may miss that sample). Not by its stamp:
        # netft_node stamps a batch when it reads it and the older averages of the batch a
        # publish period apart before that, so a release's first block may carry a stamp
        # before the push end (seen: -0.9 ms); "sense" + "delivery" is the robust figure.
        inside = [c for c in callbacks if end < c[1] <= marks["hold_sent"]]
        if inside:
            marks["sample"], marks["callback"] = max(inside, key=lambda c: c[1])
        elif not math.isnan(marks["sample"]):
            stamps = [c[0] for c in callbacks]
            j = bisect.bisect_left(stamps, marks["sample"] - STAMP_MATCH)
            if j < len(stamps) and abs(stamps[j] - marks["sample"]) <= STAMP_MATCH:
                marks["callback"] = callbacks[j][1]
    marks["emitted"] = marks["published"] = math.nan
    if bursts is not None and len(bursts):
        k = int(np.searchsorted(bursts[:, 0], end, side="right"))
        if k < len(bursts):
            marks["emitted"] = float(bursts[k, 5])
    if published is not None and len(published[0]) and not math.isnan(marks["sample"]):
        # One trace row per batch, with its newest stamp: the batch's older averages are
        # stamped a publish period apart before it and published with it.
        j = int(np.searchsorted(published[0], marks["sample"] - STAMP_MATCH))
        if j < len(published[0]) and published[0][j] - marks["sample"] <= BATCH_SPAN:
            marks["published"] = float(published[1][j])
    marks["com9"], marks["arrival"] = _hold_at_d71(wire_text, end - 0.05, t1)
    bridge = [b for b in bridge_holds if marks["hold_sent"] - 5e-4 < b <= t1]
    marks["bridge"] = bridge[0] if bridge else math.nan
    taken = [h for h in hold_marks if marks["hold_sent"] - 5e-4 < h[1] <= t1]
    marks["hold_source"], marks["hold_taken"], marks["hold_written"] = (
        taken[0] if taken else (math.nan,) * 3)
    # The emulator takes a hold at the scan after its arrival at the socket when it knows
    # it (a KA line: SimRobot.hold(at=)), else after its own read.
    wire = marks["com9"] if math.isnan(marks["arrival"]) else marks["arrival"]
    marks["taken"] = (math.ceil(wire / scan_period - 1e-9) * scan_period
                      if scan_period > 0 and not math.isnan(wire) else wire)
    marks["stopped"] = _stopped(t, p, i)
    out = {f"t_{k}": v_ for k, v_ in marks.items()}
    for key, a, b in PARTS + SENSOR_PARTS + HOLD_PARTS:
        out[f"{key}_ms"] = (marks[b] - marks[a]) * 1e3
    taken = marks["taken"] - end
    out["push_end_to_taken_ms"] = taken * 1e3
    out["service_ms"] = (marks["bridge"] - marks["hold_sent"]) * 1e3
    read_from = marks["bridge"] if math.isnan(marks["arrival"]) else marks["arrival"]
    out["d71_read_ms"] = (marks["com9"] - read_from) * 1e3
    out["to_socket_ms"] = (marks["arrival"] - marks["hold_sent"]) * 1e3
    out["v_mm_s"] = v * 1e3
    out["release_mm"] = lm.release_travel(t, p, end, t1)
    brake = v * v / (2.0 * hold_decel) if hold_decel > 0 else 0.0
    out["brake_bound_mm"] = brake * 1e3
    out["bound_mm"] = (v * taken + brake) * 1e3
    out.update(_at_taken(t, p, end, marks["taken"], hold_decel))
    return out


def _at_taken(t: np.ndarray, p: np.ndarray, end: float, taken: float,
              hold_decel: float) -> dict:
    """Where the release travel goes: the flange's way from the push end to the hold taken
    (carried on from the last state before each, as the release travel's start) and its
    speed then, whose braking ``v_taken^2 / (2 a)`` follows.

    A blended stream's speed varies within a step (a step speeds the flange up after its
    blend point): a let-go then brakes from more than ``v`` at the push end, and the
    ``bound_mm`` from that ``v`` is no bound (seen: 100 -> ~120 mm/s, 6.0 mm). The speed is
    the one over the last state interval before the hold (``velocity_before``): on a flange
    still speeding up it lags by up to an interval's gain.
    """
    out = {"to_taken_mm": math.nan, "v_taken_mm_s": math.nan, "brake_taken_mm": math.nan}
    if math.isnan(taken) or not len(t) or taken > t[-1]:
        return out
    i = int(np.searchsorted(t, end, side="right")) - 1
    ref = p[i] + lm.velocity_before(t, p, i) * (end - t[i])
    j = int(np.searchsorted(t, taken, side="right")) - 1   # it brakes from taken on
    velocity = lm.velocity_before(t, p, j)
    at = p[j] + velocity * (taken - t[j])
    v_taken = float(np.linalg.norm(velocity))
    out["to_taken_mm"] = float(np.linalg.norm(at - ref)) * 1e3
    out["v_taken_mm_s"] = v_taken * 1e3
    out["brake_taken_mm"] = (v_taken * v_taken / (2.0 * hold_decel) * 1e3
                             if hold_decel > 0 else 0.0)
    return out


def _hold_at_d71(text: str, t0: float, t1: float) -> tuple[float, float]:
    """The first hold (Com 9) in (t0, t1] of the wire log: when the emulator read it, and
    when it reached the socket (its ``KA`` line: ``<t> KA <arrival> <id> <com> <bytes
    behind>``, the kernel's stamp; NaN without one)."""
    read, ident = math.nan, None
    lines = text.splitlines()
    for k, line in enumerate(lines):
        parts = line.split()
        if len(parts) != 11 or parts[1] != "RX":
            continue
        try:
            t, com = float(parts[0]), int(parts[3])
        except ValueError:
            continue
        if com == HOLD_COM and t0 < t <= t1:
            read, ident = t, parts[2]
            for after in lines[k + 1:k + 4]:   # written right after its RX line
                a = after.split()
                if len(a) == 6 and a[1] == "KA" and a[3] == ident and int(a[4]) == HOLD_COM:
                    return read, float(a[2])
            break
    return read, math.nan


def _states(text: str, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
    """The Com 20 state packets' flange positions [m] in [t0, t1] (0.1 mm on the wire)."""
    rows = [(tt, v[:3]) for tt, com, v in lm.parse_wire_packets(text, "TX")
            if com == 20 and t0 <= tt <= t1]
    if not rows:
        return np.zeros(0), np.zeros((0, 3))
    return np.array([r[0] for r in rows]), np.array([r[1] for r in rows]) * 1e-4


def _stopped(t: np.ndarray, p: np.ndarray, i: int) -> float:
    """The first state after index ``i`` from which the flange moves no more (NaN if it
    still moves at the last state)."""
    final = p[-1]
    moving = [k for k in range(i, len(t)) if np.linalg.norm(p[k] - final) > POSE_RESOLUTION / 2]
    if not moving:
        return float(t[i])
    k = moving[-1] + 1
    return float(t[k]) if k < len(t) else math.nan


def run(profile: str, pushes: int = 6, priority: str = "off",
        netft_fifo: int = NETFT_FIFO, d71_fifo: int = D71_FIFO) -> dict:
    """Start a cell on ``profile`` (with ff_control's sample trace), run ``pushes`` held
    pushes of the default loop (alternating +X, -X) and return each push's time line.

    ``priority``: the PC nodes' scheduling priority (:mod:`ff_tools.priority`; bringup
    gives ``fifo``; ``off``, the default, as compare_loops runs them). ``netft_fifo``:
    sim_cell's ``netft_sender_priority`` (SCHED_FIFO of the Net F/T emulator's sender; 0:
    normal, where it waits for a core behind the PC's processes as no real box does).
    ``d71_fifo``: sim_cell's ``d71_recv_priority`` (the D71 emulator's receive task; 0:
    normal, where a hold's Com 9 may wait in the socket for a core, as on no real D71).
    """
    from netft_node import trace as netft_node_trace

    from .. import priority as prio
    from ..operator import Operator
    from ..simcell import Cell
    from . import loops
    from .cellrun import use_own_domain
    from .latency import cell_pids, clock_offset_ns, process_cpu

    setting = prio.parse(priority)
    use_own_domain()
    timing = profile_timing(loops.profile_file(profile))
    log_dir = Path(tempfile.mkdtemp(prefix=f"bench_release_{profile}_"))
    trace = log_dir / "samples.trace"
    sent_trace, netft_trace = log_dir / "netft_emulator.trace", log_dir / "netft_node.trace"
    cell = Cell(log_dir, env={"FF_CONTROL_SAMPLE_TRACE": str(trace),
                              "SIM_NETFT_TRACE": str(sent_trace),
                              "NETFT_NODE_TRACE": str(netft_trace)},
                ff_params={"sensor_timeout": 0.6},
                sim_params={"d71_timing_file": str(loops.profile_file(profile)),
                            "netft_sender_priority": int(netft_fifo),
                            "d71_recv_priority": int(d71_fifo)}).start()
    op, windows, samples, loads = None, [], [], [load_average()[0]]
    cpu_share: dict[str, float] = {}
    applied = {}
    try:
        if setting.mode != "off":
            applied = {name: prio.apply(pid, setting).describe()
                       for name, pid in cell_pids(cell).items() if name in prio.PC_NODES}
        op = Operator()
        op.wait_ready(60.0)
        pids = cell_pids(cell)
        cpu0, wall0 = process_cpu(pids), time.monotonic()
        for k in range(pushes):
            sign = 1.0 if k % 2 == 0 else -1.0
            h = loops.hand_guiding(cell, op, sign)
            windows.append((h["window"], sign, h["ended"]))
            st, w = op.wrench_base.window(*h["window"])
            samples.append((st, sign * w[:, 0] if len(w) else np.zeros(0)))
            loads.append(load_average()[0])
        cpu1, wall1 = process_cpu(pids), time.monotonic()
        cpu_share = {name: (cpu1[name] - cpu0[name]) / (wall1 - wall0)
                     for name in cpu1 if name in cpu0}
    finally:
        if op is not None:
            op.close()
        cell.stop()          # the sample trace is complete once ff_control has stopped
    offset = clock_offset_ns()
    callbacks = sorted(((stamp - offset) * 1e-9, t_cb) for stamp, t_cb in
                       sample_callbacks(trace.read_text() if trace.exists() else "").items())
    wire = cell.wire_log.read_text(errors="replace")
    holds = hold_log_times((log_dir / "ff_control.log").read_text(errors="replace"))
    bridge_log = log_dir / "kawasaki_bridge.log"
    bridge_text = bridge_log.read_text(errors="replace") if bridge_log.exists() else ""
    bridge_holds = bridge_hold_times(bridge_text, offset)
    hold_marks = bridge_hold_marks(bridge_text, offset)
    bursts = emulator_bursts(sent_trace.read_text() if sent_trace.exists() else "")
    published = published_samples(
        netft_node_trace.read(netft_trace) if netft_trace.exists() else [], offset)
    drop = _let_go_drop()
    rows = []
    for ((t0, t1), _sign, ended), (st, sf) in zip(windows, samples, strict=True):
        try:
            row = timeline(wire, st, sf, t0, t1, push_n=loops.PUSH_N, drop_n=drop,
                           deadband_n=_deadband(), scan_period=float(timing["scan_period"]),
                           hold_decel=float(timing["hold_decel"]), holds_sent=holds,
                           callbacks=callbacks, bridge_holds=bridge_holds, bursts=bursts,
                           published=published, hold_marks=hold_marks)
        except ValueError as err:
            row = {"error": str(err)}
        row["ended"] = ended
        rows.append(row)
    return {"profile": profile, "pushes": pushes, "load_average_1min": loads,
            "priority": str(setting), "priority_applied": applied,
            "netft_sender_priority": int(netft_fifo), "d71_recv_priority": int(d71_fifo),
            "logs": str(log_dir), "scan_period": float(timing["scan_period"]),
            "hold_decel": float(timing["hold_decel"]), "let_go_drop_n": drop, "rows": rows,
            "netft_stream": stream_figures(bursts), "cpu_share_of_one_core": cpu_share,
            "medians": {k: median([r[k] for r in rows if k in r]) for k in FIGURES}}


def _let_go_drop() -> float:
    from ff_control.kinematics import Kinematics
    from ff_control.loop import MODE_POSITION, ForceFeedbackLoop, LoopSettings

    return ForceFeedbackLoop(Kinematics(), LoopSettings(), MODE_POSITION).let_go_drop()


def _deadband() -> float:
    from ff_control.loop import LoopSettings

    return float(LoopSettings().deadband_force)


def table(result: dict) -> str:
    """The text table of :func:`run`: a line per push, the medians last."""
    loads = result["load_average_1min"]
    head = (f"release time line, profile {result['profile']} (scan "
            f"{result['scan_period'] * 1e3:g} ms, hold_decel {result['hold_decel']:g} m/s^2), "
            f"{result['pushes']} pushes, priority {result.get('priority', 'off')}, Net F/T "
            f"sender SCHED_FIFO {result.get('netft_sender_priority', 0)}, D71 receive task "
            f"SCHED_FIFO {result.get('d71_recv_priority', 0)} (0: normal), load "
            f"average 1 min {min(loads):.2f}..{max(loads):.2f}; parts [ms] from the push end "
            "at the tool")
    cols = ("release_mm", "v_mm_s") + tuple(f"{p[0]}_ms" for p in PARTS + SENSOR_PARTS) + (
        "service_ms", "to_socket_ms", "d71_read_ms") + tuple(
        f"{p[0]}_ms" for p in HOLD_PARTS) + ("push_end_to_taken_ms", "bound_mm",
                                             "to_taken_mm", "v_taken_mm_s", "brake_taken_mm")
    lines = [head, "  " + " ".join(f"{c:>12s}" for c in cols)]
    for r in result["rows"]:
        if "error" in r:
            lines.append(f"  {r['error']}")
            continue
        lines.append("  " + " ".join(f"{r[c]:12.2f}" for c in cols))
    lines.append("  " + " ".join(f"{result['medians'][c]:12.2f}" for c in cols) + "  median")
    lines.append("  bound = v * (push end -> hold taken) + v^2 / (2 hold_decel); to_taken: the "
                 "way to the hold taken, v_taken: the speed then, brake_taken = v_taken^2 / "
                 "(2 hold_decel); transit = service (-> the bridge's hold log) + d71_read "
                 "(-> the emulator's read); to_socket: -> the hold's arrival at the D71's "
                 "socket (KA), d71_read then from it; the hold is taken at the scan after it")
    lines.append("  the hold's way (bridge log): hold_call (ff_control's call -> its DDS write, "
                 "the request's source stamp) + hold_wake (-> the bridge's thread took it: DDS, "
                 "wake-up, GIL) + hold_write (-> Com 9 into the socket) + hold_wire (-> its "
                 "arrival at the D71's socket; < 0: the write's stamp came late)")
    lines.append("  sense + delivery = emit (-> the let-go record left the Net F/T emulator) + "
                 "netft (-> netft_node published the let-go sample) + dds (-> ff_control's "
                 "callback)")
    stream = result.get("netft_stream") or {}
    if stream:
        lines.append("  Net F/T emulator's stream over the run: a burst's first record sent "
                     f"late by p50 {stream['record_late_p50_ms']:.2f} / p99 "
                     f"{stream['record_late_p99_ms']:.2f} / max "
                     f"{stream['record_late_max_ms']:.2f} ms, longest gap "
                     f"{stream['burst_gap_max_ms']:.1f} ms, {stream['records_per_burst']:.2f} "
                     f"records per burst ({stream['bursts']} bursts)")
    cpu = result.get("cpu_share_of_one_core") or {}
    if cpu:
        lines.append("  CPU over the pushes [% of one core]: " + ", ".join(
            f"{name} {share * 100:.1f}" for name, share in sorted(cpu.items())))
    lines.append(f"  logs: {result['logs']}")
    return "\n".join(lines)
