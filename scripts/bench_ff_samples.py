#!/usr/bin/env python3
"""Benchmark: gaps in ff_control's own sample path under CPU load (issue 17.4).

Starts the simulated cell with ff_control's sample trace (``FF_CONTROL_SAMPLE_TRACE``: one
line per wrench callback: its start [monotonic ns], the sample's stamp [ns], its duration),
adds ``--busy`` CPU-bound processes, runs position goals of 5 s under a push (or none with
``--no-goals``) for ``--seconds``, and prints: arrival gaps of the callbacks, the stamps'
own gaps (the sensor side), the part of each arrival gap the stamps do not explain (a stall
in ff_control itself), callback durations, stamp-to-callback delay, and how the goals ended.

    ./run py scripts/bench_ff_samples.py --busy 4 --seconds 60
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--busy", type=int, default=4, help="CPU-bound load processes")
    parser.add_argument("--seconds", type=float, default=60.0, help="measured time [s]")
    parser.add_argument("--no-goals", action="store_true", help="measure with no goal")
    parser.add_argument("--out", type=Path, default=None, help="folder for logs and trace")
    return parser.parse_args(argv)


def run(args) -> Path:
    from ff_tools.operator import Operator
    from ff_tools.processes import pause, wait_until
    from ff_tools.simcell import Cell

    out = args.out or Path(tempfile.mkdtemp(prefix="bench_ff_samples_"))
    out.mkdir(parents=True, exist_ok=True)
    trace = out / "samples.txt"
    trace.unlink(missing_ok=True)
    cell = Cell(out, env={"FF_CONTROL_SAMPLE_TRACE": str(trace)}).start()
    load: list[subprocess.Popen] = []
    ends: Counter = Counter()
    stale: list[str] = []
    op = None
    try:
        op = Operator()
        op.wait_ready()
        load = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
                for _ in range(args.busy)]
        pause(3.0)
        t_end = time.monotonic() + args.seconds
        while time.monotonic() < t_end:
            if args.no_goals:
                pause(0.5)
                continue
            goal = op.start_goal(0, duration=5.0)
            if not goal.handle.accepted:
                ends["rejected"] += 1
                pause(0.5)
                continue
            for _ in range(10):
                op.apply(force=(10.0, 0.0, 0.0))
                pause(0.05)
            wait_until(goal.done.is_set, 30.0)
            op.release()
            pause(0.3)
            if goal.result is not None:
                ends[goal.result.reason] += 1
                if goal.result.reason == goal.result.REASON_SENSOR_STALE:
                    stale.append(goal.result.message)
        print(f"load average {Path('/proc/loadavg').read_text().split()[:3]} with {args.busy} "
              f"busy processes; goal ends by reason {dict(ends)}")
        for message in stale:
            print(f"  SENSOR_STALE: {message}")
    finally:
        for proc in load:
            proc.kill()
            proc.wait()
        if op is not None:
            op.close()
        cell.stop()
    return trace


def report(trace: Path) -> None:
    data = np.loadtxt(trace, dtype=np.int64, ndmin=2)
    start, stamp, took = data[:, 0], data[:, 1], data[:, 2]
    offset = time.time_ns() - time.monotonic_ns()
    gap = np.diff(start) / 1e6
    progress = np.diff(stamp) / 1e6
    own = gap - np.clip(progress, 0.0, None)
    delay = (start + offset - stamp) / 1e6

    def stats(name: str, v: np.ndarray, unit: str = "ms") -> None:
        print(f"{name:34s} max {v.max():8.1f}  p99.9 {np.percentile(v, 99.9):8.1f}  "
              f"p99 {np.percentile(v, 99):7.2f}  median {np.median(v):7.3f} {unit}")

    print(f"{len(data)} samples")
    stats("arrival gap", gap)
    stats("stamp gap (sensor side)", np.diff(np.sort(stamp)) / 1e6)
    stats("own stall (gap not in the stamps)", own)
    stats("stamp -> callback delay", delay)
    stats("callback duration", took / 1e6)
    print(f"own stalls > 25 ms: {(own > 25).sum()}, > 50 ms: {(own > 50).sum()}; "
          f"callbacks > 10 ms: {(took > 10_000_000).sum()}")


def main(argv=None) -> int:
    from ff_tools.processes import StopRequested, stop_on_signals

    args = parse_args(argv)
    try:
        # Ctrl-C unwinds through run()'s clean-up, raised where it waits (pause, wait_until),
        # never inside a lock the operator's threads share.
        with stop_on_signals(deferred=True):
            trace = run(args)
    except StopRequested as stop:
        print(f"stopped by {stop}", file=sys.stderr)
        return 130
    report(trace)
    return 0


if __name__ == "__main__":
    sys.exit(main())
