"""Benchmark 5: hand-guiding and contact metrics that can fail, per loop mode x timing profile
(issue 16, section 3), with the seed-style loop beside each mode in the same run.

For each timing profile (``config/d71_timing_<name>.yaml``, given to sim_cell as
``d71_timing_file``) one simulated cell is started; on it each loop mode and the seed-style
loop (waits for each step, no clamp, no anti-windup) run, interleaved:

- hand guiding: position mode, set point 0, 0.5 s at rest, a held 20 N push along ±X for
  ``PUSH_S``, released, ``AFTER_S`` at rest. From the simulated D71's own state packets (its
  wire log: no DDS delay): reaction (push onset -> flange moved 0.1 mm), stepping and
  tracking over the last 1.5 s of the push, release travel (from when the zero wrench reached
  the simulated tool: sim_cell's operator event in the wire log); from its received packets the
  relative moves whose increment is all zero;
- contact: set point Fz = -10 N, a 5 kN/m table 5 mm below the tool tip: settling into
  ±0.5 N of the reaction, overshoot, steady RMS error (the compensated base wrench);
- PC-side latency over every increment of the mode's goals: ff_control's trace
  (``FF_CONTROL_TRACE``: the triggering record's stamp at netft_node, the send time) against
  the move's arrival in the wire log; parts "decide" (record -> increment sent) and
  "transit" (ff_control -> bridge -> D71).

Figures are judged by :func:`ff_tools.loop_metrics.targets`; a miss says by how much.
"""

from __future__ import annotations

import math
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from .. import loop_metrics as lm
from .. import push_plot
from .cellrun import use_own_domain
from .common import ROOT, Row, load_average, median

PROFILES = ("ideal", "d71_conservative")
PROFILE_FILES = {"ideal": "d71_timing_ideal.yaml",
                 "d71_conservative": "d71_timing_conservative.yaml"}
#: Loop modes of ff_control (parameter changes from config/cell.yaml) and the seed-style loop.
#: ``auto`` is config/cell.yaml's default: hand guiding streams (the admittance law), a
#: force set point (contact) runs the contact law, under ``streaming`` too (``waiting``
#: keeps the PI).
MODES: dict[str, dict] = {"waiting": {"loop_mode": "waiting"},
                          "streaming": {"loop_mode": "streaming"},
                          "auto": {"loop_mode": "auto"},
                          "controller": {"loop_location": "controller"}}
#: The seed's loop: waits for each step, no clamp, no anti-windup, its integral kept after a
#: release, no release check.
SEED = ("seed-style", {"clamp_steps": False, "anti_windup": False, "integral_reset": False,
                       "release_check": False, "loop_mode": "waiting"})
PUSH_N = 20.0
PUSH_S = 2.5
REST_S = 0.5
AFTER_S = 2.0
STEADY_WINDOW_S = 1.5
CONTACT_S = 6.0
HOLD_COM = 9                # Com 9 hold: the loop's release holds (and the goal's end)
CONTACT_TARGET_N = 10.0     # the table's reaction at Fz = -10 N, as the base wrench reads it
TABLE_STIFFNESS = 5000.0    # [N/m] the table (sim_cell's default table_stiffness)
TABLE_GAP = 0.005           # [m] from the tool tip down to the table at the goal start
METRICS = ("reaction", "stepping", "admittance", "peak_speed", "ripple", "release",
           "zero_packets", "contact_settle", "contact_overshoot", "contact_rms",
           "latency_p50", "latency_p99", "decide_p99", "transit_p99")
UNITS = {"reaction": "ms", "stepping": "%", "admittance": "mm/s/N", "peak_speed": "mm/s",
         "ripple": "%", "release": "mm", "zero_packets": "all pushes", "contact_settle": "s",
         "contact_overshoot": "N", "contact_rms": "N", "latency_p50": "ms",
         "latency_p99": "ms", "decide_p99": "ms", "transit_p99": "ms"}


def shipped_values(variants: dict[str, dict]) -> dict:
    """Return config/cell.yaml's ff_control value of every parameter a variant changes."""
    block = yaml.safe_load((ROOT / "config" / "cell.yaml").read_text())
    shipped = block["ff_control"]["ros__parameters"]
    return {name: shipped[name] for name in {k for v in variants.values() for k in v}}


def apply_variant(op, name: str, changes: dict, defaults: dict) -> None:
    """Set ff_control's parameters to ``defaults`` with the variant's ``changes`` over them.

    Every variant starts from the shipped values, so none inherits the one before it.

    Raises:
        RuntimeError: ff_control refused a value (the reasons named).
    """
    values = {**defaults, **changes}
    if not values:
        return
    results = op.set_parameters("ff_control", values)
    if not all(r.successful for r in results):
        raise RuntimeError(f"{name}: {[r.reason for r in results]}")


def profile_file(name: str) -> Path:
    return ROOT / "config" / PROFILE_FILES[name]


def command_latency(name: str) -> float:
    """The profile file's command latency [s]."""
    return float(yaml.safe_load(profile_file(name).read_text())["d71_timing"]
                 ["command_latency"])


def _wire_text(cell) -> str:
    return cell.wire_log.read_text(errors="replace") if cell.wire_log.exists() else ""


def _wire_rx(cell, t0: float, t1: float):
    return [p for p in lm.parse_wire_packets(_wire_text(cell)) if t0 <= p[0] <= t1]


def _end_goal(op, run) -> str:
    """Cancel the goal; return why it ended by itself ("" if it ran until cancelled)."""
    early = run.done.is_set()
    if not early:
        op.cancel(run)
    run.done.wait(10.0)
    if early or run.result is None:
        return run.result.message if run.result is not None else "no result"
    return ""


def hand_guiding(cell, op, sign: float) -> dict:
    """One held push; return its figures (``ended`` non-empty if the goal ended early)."""
    from ..simcell import WORK_JOINTS

    op.move_joints(WORK_JOINTS)
    run = op.start_goal(0)
    t_start, wall = time.monotonic(), {"start_ns": time.time_ns()}
    time.sleep(REST_S)
    t_onset, wall["onset_ns"] = time.monotonic(), time.time_ns()
    op.apply(force=(sign * PUSH_N, 0.0, 0.0))
    time.sleep(PUSH_S)
    t_release, wall["release_ns"] = time.monotonic(), time.time_ns()
    op.release()
    time.sleep(AFTER_S)
    ended = _end_goal(op, run)
    t_end, wall["end_ns"] = time.monotonic(), time.time_ns()
    time.sleep(0.2)                                   # the wire log's last lines
    t, p = cell.states(20, t_start - 0.5, t_end)
    p = p[:, :3]
    speeds = lm.interval_speeds(t, p, t_release - STEADY_WINDOW_S, t_release)
    tr = lm.tracking(speeds, PUSH_N)
    trace_t0 = max(t_onset - 0.3, float(t[0]))
    trace = lm.interval_speeds(t, p, trace_t0, min(t_release + 1.0, float(t[-1])))
    rx = _wire_rx(cell, t_start, t_end)
    motion = [(c, v) for _, c, v in rx if c in lm.MOTION_COMS]
    # The release counts from when the hand's zero wrench reached the simulated tool
    # (sim_cell's operator event), not from this process's publish: the DDS hop between
    # them is the rig's (a real hand acts on the tool). Both figures are kept.
    t_left = lm.push_ended(_wire_text(cell), t_release, t_end)
    return {"reaction": lm.reaction_time(t, p, t_onset) * 1e3,
            "stepping": lm.stepping_share(speeds),
            "admittance": tr.admittance_mm_s_per_n, "peak_speed": tr.peak_speed_mm_s,
            "ripple": tr.ripple_percent,
            "release": lm.release_travel(t, p, t_release if t_left is None else t_left,
                                         t_end),
            "release_from_command": lm.release_travel(t, p, t_release, t_end),
            "release_delivery_ms": math.nan if t_left is None else (t_left - t_release) * 1e3,
            "zero_packets": lm.zero_increment_packets(motion),
            "packets": len(motion),
            "holds": sum(1 for _, c, _ in rx if c == HOLD_COM),
            "busy": lm.busy_replies(_wire_text(cell), t_start, t_end),
            "packets_after_release": sum(1 for tt, c, _ in rx
                                         if tt > t_release and c in lm.MOTION_COMS),
            "ended": ended, "window": (t_start, t_end), "wall": wall,
            "speed_trace": {"t0_from_onset": trace_t0 - t_onset,
                            "release_from_onset": t_release - t_onset,
                            "mm_s": [round(v * 1e3, 2) for v in trace]}}


def contact(cell, op, stiffness: float = TABLE_STIFFNESS, seconds: float = CONTACT_S) -> dict:
    """One contact goal: set point Fz = -10 N, a table of ``stiffness`` [N/m] 5 mm below the
    tool tip; figures from the compensated base wrench (from the goal start), and the motion
    packets and holds on the D71 wire during the goal."""
    from ..simcell import WORK_JOINTS

    op.move_joints(WORK_JOINTS)
    op.set_parameters("sim_cell", {"table_stiffness": float(stiffness)}, check=True)
    _, poses = cell.states(20, time.monotonic() - 1.0)
    tip_z = poses[-1, 2] - 0.15
    try:
        with op.table(tip_z - TABLE_GAP):
            t0 = time.monotonic()
            run = op.start_goal(0, force=(0.0, 0.0, -CONTACT_TARGET_N))
            time.sleep(seconds)
            ended = _end_goal(op, run)
            t_end = time.monotonic()
    finally:
        op.set_parameters("sim_cell", {"table_stiffness": TABLE_STIFFNESS})
    op.wrench_base.wait_until(t0 + seconds)
    t, w = op.wrench_base.window(t0, t0 + seconds)
    order = np.argsort(t, kind="stable")     # stamps at the source: delivery may reorder
    t, w = t[order], w[order]
    c = lm.contact_metrics(t, w[:, 2], t0, CONTACT_TARGET_N)
    time.sleep(0.2)                                   # the wire log's last lines
    rx = _wire_rx(cell, t0, t_end)
    return {"contact_settle": c.settle_s, "contact_overshoot": c.overshoot_n,
            "contact_rms": c.steady_rms_n, "ended": ended, "window": (t0, t_end),
            "moves": sum(1 for _, com, _ in rx if com in lm.MOTION_COMS),
            "holds": sum(1 for _, com, _ in rx if com == HOLD_COM),
            "peak_force": float(np.max(w[:, 2])) if len(w) else math.nan}


def run_contact(profile: str, stiffnesses=(TABLE_STIFFNESS,), runs: int = 1,
                modes: dict | None = None, seconds: float = CONTACT_S,
                seed: bool = True, ff_params: dict | None = None) -> dict:
    """Only the contact scenario: per loop (``modes`` and, with ``seed``, the seed-style one)
    and table stiffness [N/m], ``runs`` goals on one cell on ``profile``; medians per loop
    x stiffness. ``ff_params``: ff_control parameters of the cell besides config/cell.yaml.
    """
    from ..operator import Operator
    from ..simcell import Cell

    modes = dict(MODES if modes is None else modes)
    if seed:
        modes[SEED[0]] = SEED[1]
    log_dir = Path(tempfile.mkdtemp(prefix=f"bench_contact_{profile}_"))
    extra = dict(ff_params or {})
    cell = Cell(log_dir, ff_params={"sensor_timeout": 0.6, **extra},
                sim_params={"d71_timing_file": str(profile_file(profile))}).start()
    op = None
    defaults = shipped_values(modes)
    figures: dict[str, dict[str, dict]] = {m: {} for m in modes}
    loads = [load_average()[0]]
    try:
        op = Operator()
        op.wait_ready(60.0)
        for mode, changes in modes.items():
            apply_variant(op, mode, changes, defaults)
            for k in stiffnesses:
                goals = [contact(cell, op, k, seconds) for _ in range(runs)]
                loads.append(load_average()[0])
                row = {key: median([g[key] for g in goals])
                       for key in ("contact_settle", "contact_overshoot", "contact_rms",
                                   "moves", "holds", "peak_force")}
                row["per_run"] = [{key: v for key, v in g.items() if key != "window"}
                                  for g in goals]
                row["ended_early"] = [g["ended"] for g in goals if g["ended"]]
                figures[mode][f"{k:g}"] = row
    finally:
        if op is not None:
            op.close()
        cell.stop()
    return {"profile": profile, "command_latency_s": command_latency(profile), "runs": runs,
            "load_average_1min": loads, "logs": str(log_dir),
            "default_mode": default_mode(modes, defaults), "stiffnesses": list(stiffnesses),
            "ff_params": extra, "contact": figures}


def contact_table(result: dict) -> str:
    """The text table of :func:`run_contact` runs: a line per loop x table stiffness."""
    lines = []
    for profile in result["profiles"]:
        loads = profile["load_average_1min"]
        lines.append(f"contact, profile {profile['profile']} (command latency "
                     f"{profile['command_latency_s'] * 1e3:g} ms), set point Fz = "
                     f"-{CONTACT_TARGET_N:g} N, table {TABLE_GAP * 1e3:g} mm below the tip, "
                     f"median of {profile['runs']}, load average 1 min "
                     f"{min(loads):.2f}..{max(loads):.2f}"
                     + (f", ff_control {profile['ff_params']}" if profile.get("ff_params")
                        else ""))
        lines.append(f"  {'loop':18s} {'k [N/m]':>8s} {'settle [s]':>11s} {'overshoot':>10s} "
                     f"{'rms [N]':>8s} {'peak [N]':>9s} {'moves':>6s} {'holds':>6s}  per run "
                     "settle [s]")
        for mode, per_k in profile["contact"].items():
            name = mode + (" (default)" if mode == profile["default_mode"] else "")
            for k, f in per_k.items():
                runs = ", ".join(f"{r['contact_settle']:.2f}" for r in f["per_run"])
                lines.append(f"  {name:18s} {k:>8s} {f['contact_settle']:11.2f} "
                             f"{f['contact_overshoot']:10.2f} {f['contact_rms']:8.2f} "
                             f"{f['peak_force']:9.1f} {f['moves']:6.0f} {f['holds']:6.0f}  "
                             f"{runs}" + (f"; ended early: {f['ended_early']}"
                                          if f["ended_early"] else ""))
        lines.append(f"  logs: {profile['logs']}")
        lines.append("")
    return "\n".join(lines)


def _latency(trace_path: Path, wire_log: Path, windows) -> dict:
    from .latency import clock_offset_ns, correlate, read_motion_rx, read_trace

    inside = [e for e in read_trace(trace_path)
              if any(a <= e[0] * 1e-9 <= b for a, b in windows)]
    lat = correlate(inside, read_motion_rx(wire_log), clock_offset_ns())
    out = {"latency_cycles": int(len(lat["total"]))}
    for key, name in (("total", "latency"), ("decide", "decide"), ("transit", "transit")):
        p50, p99 = lm.percentiles_ms(lat[key])
        out[f"{name}_p50"], out[f"{name}_p99"] = p50, p99
    return out


def default_mode(modes: dict[str, dict], defaults: dict) -> str:
    """The mode whose parameter changes are all config/cell.yaml's values ("" if none)."""
    return next((m for m, changes in modes.items() if m != SEED[0]
                 and all(defaults.get(k) == v for k, v in changes.items())), "")


def run_profile(profile: str, runs: int = 2, modes: dict | None = None,
                bag: Path | None = None, seed: bool = True) -> dict:
    """Start a cell on ``profile``; run every mode (``modes``, default :data:`MODES`) and,
    with ``seed``, the seed-style loop, ``runs`` held pushes each; return figures.

    The run is recorded into the MCAP bag ``bag`` (default: ``bag`` in the run's log folder)
    with the phase marks of every push beside it (:mod:`ff_tools.push_plot`).
    """
    from ..operator import Operator
    from ..simcell import Cell

    modes = dict(MODES if modes is None else modes)
    if seed:
        modes[SEED[0]] = SEED[1]
    log_dir = Path(tempfile.mkdtemp(prefix=f"bench_loops_{profile}_"))
    bag = Path(bag) if bag is not None else log_dir / "bag"
    trace_path = log_dir / "increments.trace"
    cell = Cell(log_dir, env={"FF_CONTROL_TRACE": str(trace_path)},
                ff_params={"sensor_timeout": 0.6},
                sim_params={"d71_timing_file": str(profile_file(profile))},
                record=bag, topics=push_plot.BAG_TOPICS).start()
    op = None
    defaults = shipped_values(modes)
    marks = push_plot.Marks(profile, command_latency(profile), list(modes),
                            default_mode(modes, defaults), SEED[0])
    per_mode: dict[str, dict] = {m: {"hand": [], "contact": [], "windows": []} for m in modes}
    loads = [load_average()[0]]
    try:
        op = Operator()
        op.wait_ready(60.0)
        for i in range(runs):
            for mode, changes in modes.items():
                apply_variant(op, mode, changes, defaults)
                h = hand_guiding(cell, op, 1.0 if i % 2 == 0 else -1.0)
                per_mode[mode]["hand"].append(h)
                marks.pushes.append(push_plot.Push(mode, i + 1, PUSH_N, **h["wall"]))
                push_plot.write_marks(bag, marks)
                per_mode[mode]["windows"].append(h["window"])
                if i == 0:
                    c = contact(cell, op)
                    per_mode[mode]["contact"].append(c)
                    per_mode[mode]["windows"].append(c["window"])
                loads.append(load_average()[0])
    finally:
        if op is not None:
            op.close()
        cell.stop()
    out = {"profile": profile, "command_latency_s": command_latency(profile), "runs": runs,
           "load_average_1min": loads, "logs": str(log_dir), "bag": str(bag),
           "default_mode": marks.default_mode, "modes": {}}
    for mode, data in per_mode.items():
        figures: dict[str, float | str | list] = {}
        for key in ("reaction", "stepping", "admittance", "peak_speed", "ripple", "release",
                    "release_from_command", "release_delivery_ms", "packets",
                    "packets_after_release", "holds", "busy"):
            figures[key] = median([h[key] for h in data["hand"]])
        figures["zero_packets"] = sum(h["zero_packets"] for h in data["hand"])
        for key in ("contact_settle", "contact_overshoot", "contact_rms"):
            figures[key] = median([c[key] for c in data["contact"]])
        figures.update(_latency(trace_path, cell.wire_log, data["windows"]))
        figures["ended_early"] = [r["ended"] for r in data["hand"] + data["contact"]
                                  if r["ended"]]
        figures["per_run"] = [{k: v for k, v in h.items() if k not in ("window", "wall")}
                              for h in data["hand"]]
        out["modes"][mode] = figures
    return out


def run(runs: int = 2, profiles=PROFILES, modes: dict | None = None,
        bag_dir: Path | None = None, seed: bool = True) -> dict:
    """Run :func:`run_profile` for each profile (one cell after the other).

    Args:
        bag_dir: folder of the bags (``loops_<profile>``, must not exist yet); None: each in
            its run's log folder.
        seed: with the seed-style loop beside the modes (the issue's comparison).
    """
    use_own_domain()
    return {"profiles": [run_profile(p, runs, modes, None if bag_dir is None
                                     else Path(bag_dir) / f"loops_{p}", seed)
                         for p in profiles]}


def _verdicts(profile: dict) -> dict[str, dict[str, lm.Verdict | None]]:
    tg = lm.targets(profile["profile"], profile["command_latency_s"])
    out = {}
    for mode, f in profile["modes"].items():
        out[mode] = {key: (lm.judge(tg[key], f[key]) if key in tg else None)
                     for key in METRICS}
    return out


def table(result: dict) -> str:
    """The text table: per profile, a line per metric, a column per mode."""
    lines = []
    for profile in result["profiles"]:
        verdicts = _verdicts(profile)
        modes = list(profile["modes"])
        tg = lm.targets(profile["profile"], profile["command_latency_s"])
        loads = profile["load_average_1min"]
        lines.append(f"profile {profile['profile']} (command latency "
                     f"{profile['command_latency_s'] * 1e3:g} ms), {profile['runs']} push(es) "
                     f"per mode, load average 1 min {min(loads):.2f}..{max(loads):.2f}")
        head = f"  {'metric':24s} {'target':16s}" + "".join(f" {m:>24s}" for m in modes)
        lines += [head, "  " + "-" * (len(head) - 2)]
        for key in METRICS:
            target = tg[key].text() if key in tg else ""
            row = f"  {key + (' [' + UNITS[key] + ']' if UNITS[key] else ''):24s} {target:16s}"
            for mode in modes:
                value = profile["modes"][mode][key]
                v = verdicts[mode][key]
                text = f"{value:.3g}" if isinstance(value, float) else str(value)
                if v is not None:
                    text += " pass" if v.ok else (f" FAIL +{v.miss:.3g}"
                                                  if math.isfinite(v.miss) else " FAIL")
                row += f" {text:>24s}"
            lines.append(row)
        for mode in modes:
            f = profile["modes"][mode]
            lines.append(f"  {mode}: {f['packets']:.0f} motion packets per push, "
                         f"{f['packets_after_release']:.0f} after the release, "
                         f"{f.get('holds', 0):.0f} holds (Com 9) and {f.get('busy', 0):.0f} "
                         f"busy replies per push; latency over "
                         f"{f['latency_cycles']} increments (issue asks >= 2000: "
                         "bench --only latency)"
                         + (f"; ended early: {f['ended_early']}" if f["ended_early"] else ""))
            dominant = _dominant(f)
            if dominant:
                lines.append(f"  {mode}: latency p99 dominated by {dominant}")
        lines += push_lines(profile)
        lines.append(f"  logs: {profile['logs']}")
        lines.append("")
    return "\n".join(lines)


#: The per-push figures :func:`push_lines` shows, with the worse end of each (max or min).
PUSH_FIGURES = (("stepping", "%", max), ("ripple", "%", max), ("admittance", "mm/s/N", min),
                ("reaction", "ms", max), ("release", "mm", max), ("packets", "", min),
                ("busy", "", max))


def push_lines(profile: dict) -> list[str]:
    """Every held push's figures per mode (a line each), then their median and the worst."""
    lines = []
    for mode, f in profile["modes"].items():
        pushes = [h for h in f.get("per_run") or []
                  if all(key in h for key, _, _ in PUSH_FIGURES)]
        if not pushes:
            continue        # (an older result: no figures per push)
        lines.append(f"  {mode}, per push: " + ", ".join(
            f"{key}{' [' + unit + ']' if unit else ''}" for key, unit, _ in PUSH_FIGURES))
        for i, h in enumerate(pushes, 1):
            lines.append(f"    push {i:2d}: " + " ".join(
                f"{float(h[key]):7.3g}" for key, _, _ in PUSH_FIGURES)
                + (f"  ended early: {h['ended']}" if h.get("ended") else ""))
        for name, pick in (("median", None), ("worst", True)):
            values = []
            for key, _, worse in PUSH_FIGURES:
                column = [float(h[key]) for h in pushes]
                values.append(median(column) if pick is None else worse(column))
            lines.append(f"    {name:>7s}: " + " ".join(f"{v:7.3g}" for v in values))
    return lines


def plot(result: dict, folder: Path, all_modes: bool = False) -> list[Path]:
    """Write a PNG per profile from its bag: flange speed under the held pushes, a panel per
    loop (the seed-style one and the default; every loop with ``all_modes``).

    Raises:
        push_plot.PushPlotError: a profile without a bag (a result of an older bench).
    """
    paths = []
    for profile in result["profiles"]:
        if not profile.get("bag"):
            raise push_plot.PushPlotError(f"profile {profile['profile']}: no bag recorded")
        paths.append(push_plot.plot_bag(Path(profile["bag"]), folder, all_modes))
    return paths


def _dominant(f: dict) -> str:
    parts = {"decide (record -> increment sent)": f["decide_p99"],
             "transit (ff_control -> bridge -> D71)": f["transit_p99"]}
    finite = {k: v for k, v in parts.items() if not math.isnan(v)}
    return max(finite, key=finite.get) if finite else ""


def rows(result: dict) -> list[Row]:
    """Rows of scripts/bench.py: every judged figure per profile x mode."""
    out = []
    for profile in result["profiles"]:
        verdicts = _verdicts(profile)
        for mode, f in profile["modes"].items():
            for key in METRICS:
                v = verdicts[mode][key]
                name = f"{profile['profile']}, {mode}: {key} [{UNITS[key]}]"
                value = float(f[key])
                if v is None:
                    out.append(Row("loops", name, value, fmt=".3g"))
                else:
                    if not v.ok and math.isfinite(v.miss):
                        name += f" (missed by {v.miss:.3g})"
                    out.append(Row("loops", name, value, v.target.text(), v.ok, fmt=".3g"))
    return out
