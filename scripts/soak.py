#!/usr/bin/env python3
"""Soak test of the simulated cell: repeated force-feedback goals with the sensor at 7000 Hz.

Starts the whole cell (``sim_cell`` with ``sensor_rate`` 7000 Hz, ``kawasaki_bridge``,
``netft_node``, ``ff_control``, each its own process) and, for ``--minutes``, runs
force-feedback goals one after the other (position and orientation mode alternately, each
``--goal-seconds`` long, a simulated operator pushing the tool and letting go during each),
moving back to the work pose after every few goals. Not part of the test suite.

It prints, at the end:

- errors seen: goals that ended for a reason other than their duration, goals not accepted,
  moves back that failed, nodes that died, ERROR lines in the nodes' logs, controller
  disconnections seen on /kawasaki/status;
- the RSS of each node after 1 minute and at the end, and the growth in %;
- goals run, cycles, the D71 commands seen on the wire log.

Usage: ``./run py scripts/soak.py [--minutes 30] [--goal-seconds 6] [--log-dir DIR]
[--json FILE]``. Exit code 1 if any error was seen or a node grew by more than
``--max-growth`` % (5).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ff_tools.cell import cell_env
from ff_tools.domain import claim_domain_id
from ff_tools.operator import Operator
from ff_tools.processes import pause, stop_on_signals, wait_until
from ff_tools.simcell import WORK_JOINTS, Cell

ROOT = Path(__file__).resolve().parent.parent

NODES = ("sim_cell", "kawasaki_bridge", "netft_node", "ff_control")


def rss_kib(pid: int) -> int:
    """Resident set size of a process [KiB] (VmRSS of /proc/<pid>/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for pid {pid}")


def error_lines(text: str) -> list[str]:
    """Lines of a node log that report an error (rclpy [ERROR], tracebacks)."""
    return [line for line in text.splitlines()
            if "[ERROR]" in line or line.startswith("Traceback")]


def run(args: argparse.Namespace) -> dict:
    from ff_interfaces.action import ForceFeedback

    reason_names = {getattr(ForceFeedback.Result, n): n[7:].lower()
                    for n in dir(ForceFeedback.Result) if n.startswith("REASON_")}
    log_dir = Path(args.log_dir or tempfile.mkdtemp(prefix="soak-"))
    log_dir.mkdir(parents=True, exist_ok=True)
    cell = Cell(log_dir, ff_params={"sensor_timeout": 0.25},
                sim_params={"sensor_rate": 7000.0})
    errors: list[str] = []
    figures: dict = {"log_dir": str(log_dir), "minutes": args.minutes}
    cell.start()
    op = None
    disconnects = 0
    logs: dict[str, str] = {}
    try:
        op = Operator()
        op.wait_ready(60.0)
        op.move_joints(WORK_JOINTS)
        pids = {name: cell.procs[name].pid for name in NODES}
        t_start = time.monotonic()
        t_end = t_start + args.minutes * 60.0
        rss_1min: dict[str, int] | None = None
        goals = cycles = 0
        reasons: dict[str, int] = {}
        rng = np.random.default_rng(1)
        was_connected = True
        while time.monotonic() < t_end:
            mode = goals % 2
            r = op.start_goal(mode, duration=args.goal_seconds)
            goals += 1
            # Push during the first half, let go for the second.
            pause(0.5)
            if mode == 0:
                op.apply(force=tuple(rng.uniform(-15.0, 15.0, 3) * (1, 1, 0.3)))
            else:
                op.apply(torque=(0.0, 0.0, float(rng.uniform(-1.5, 1.5))))
            pause(args.goal_seconds / 2)
            op.release()
            if not wait_until(r.done.is_set, args.goal_seconds + 15.0):
                errors.append(f"goal {goals}: no result")
                op.cancel(r)
                wait_until(r.done.is_set, 10.0)
            if r.result is None:
                errors.append(f"goal {goals}: not accepted")
            else:
                name = reason_names.get(r.result.reason, str(r.result.reason))
                reasons[name] = reasons.get(name, 0) + 1
                cycles += int(r.result.cycles)
                if r.result.reason != ForceFeedback.Result.REASON_DURATION:
                    errors.append(f"goal {goals} ({'position' if mode == 0 else 'orientation'})"
                                  f" ended: {name}: {r.result.message}")
            connected = op.connected
            if was_connected and not connected:
                disconnects += 1
            was_connected = connected
            if goals % 6 == 0:
                try:
                    op.move_joints(WORK_JOINTS)
                except RuntimeError as err:
                    errors.append(f"move back to the work pose: {err}")
            dead = [name for name in NODES if not cell.procs[name].alive()]
            for name in dead:
                errors.append(f"{name} died: {cell.procs[name].output()[-1500:]}")
            if dead:
                break
            now = time.monotonic()
            if rss_1min is None and now - t_start >= 60.0:
                rss_1min = {name: rss_kib(pid) for name, pid in pids.items()}
                print(f"RSS at 1 min [KiB]: {rss_1min}", flush=True)
            if goals % 10 == 0:
                print(f"{(now - t_start) / 60:.1f} min: {goals} goals, {len(errors)} errors",
                      flush=True)
        rss_end = {name: rss_kib(pid) for name, pid in pids.items()}
        if rss_1min is None:
            rss_1min = rss_end
        growth = {name: 100.0 * (rss_end[name] - rss_1min[name]) / rss_1min[name]
                  for name in NODES}
        figures.update(goals=goals, cycles=cycles, reasons=reasons,
                       elapsed_min=(time.monotonic() - t_start) / 60.0,
                       rss_1min_kib=rss_1min, rss_end_kib=rss_end, rss_growth_percent=growth,
                       d71_motion_commands=len(cell.commands()), disconnects=disconnects)
        # The logs up to here: what the nodes print while stopping is not the soak's.
        logs = {name: cell.procs[name].output() for name in NODES}
    finally:
        if op is not None:
            op.close()
        cell.stop()
    for name, text in logs.items():
        errors += [f"{name}: {line}" for line in error_lines(text)]
    figures["errors"] = errors
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--goal-seconds", type=float, default=6.0)
    parser.add_argument("--max-growth", type=float, default=5.0, help="[%%] RSS growth allowed")
    parser.add_argument("--log-dir", help="nodes' logs and the D71 wire log (default: tmp)")
    parser.add_argument("--json", help="write the figures to this file")
    args = parser.parse_args()
    if not (args.minutes > 0 and math.isfinite(args.minutes)):
        parser.error(f"--minutes {args.minutes} must be > 0")
    # Its own ROS domain, DDS on loopback (before rclpy is imported).
    os.environ.update(cell_env(claim_domain_id()))
    # Deferred: the stop is raised where the main thread waits (pause, wait_until: at most
    # 20 ms late; a move or goal call of the operator ends first, at most its timeout), never
    # inside a lock the operator's threads share.
    with stop_on_signals(deferred=True):
        figures = run(args)
    print(f"soak: {figures['elapsed_min']:.1f} min, {figures['goals']} goals, "
          f"{figures['cycles']} cycles, {figures['d71_motion_commands']} D71 motion commands, "
          f"end reasons {figures['reasons']}, disconnects {figures['disconnects']}")
    print(f"errors seen: {len(figures['errors'])}")
    for line in figures["errors"][:50]:
        print(f"  {line}")
    print(f"{'node':<16} {'RSS 1 min [MiB]':>16} {'RSS end [MiB]':>14} {'growth %':>9}")
    for name in NODES:
        print(f"{name:<16} {figures['rss_1min_kib'][name] / 1024:>16.1f} "
              f"{figures['rss_end_kib'][name] / 1024:>14.1f} "
              f"{figures['rss_growth_percent'][name]:>+9.2f}")
    print(f"logs: {figures['log_dir']}")
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=2))
    bad = figures["errors"] or max(figures["rss_growth_percent"].values()) > args.max_growth
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
