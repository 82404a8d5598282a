#!/usr/bin/env python3
"""The cell's benchmark suite: each benchmark against its target, side by side.

``./run bench [--quick] [--only NAME ...] [--cycles N] [--memory-minutes M] [--runs N]``

Runs the benchmarks below, each in a child process of its own (own ROS domain, a crash
stays one failed row), prints one table (benchmark, figure, target, measured, ratio against
the same run's baseline, pass/fail) and merges the figures into ``bench/results.json``
(per benchmark, with the time and the load average of its run). ``--table`` prints the table
of ``bench/results.json`` without running anything.

- ``rdt``: Net F/T emulator at 7000 Hz into the real netft_node process (scripts/bench_netft.py):
  records lost at the node, CPU share of one core, published rate; baseline 1000 Hz.
- ``compensation``: per-sample cost of ff_control.compensation (scripts/bench_compensation.py)
  against a plain per-sample numpy product of the seven DH matrices.
- ``latency``: RDT record read by netft_node -> relative move arriving at the simulated D71,
  over a running force-feedback goal (ff_tools.bench.latency).
- ``codec``: D71 packets encoded + decoded per second (scripts/bench_d71.py); baseline: a
  plain ``struct``-free ``str.split`` decode of the same packet.
- ``loops``: the hand-guiding and contact metrics of issue 16 (reaction, stepping, admittance,
  ripple, release travel, zero-increment packets, contact, PC latency) per loop mode on each
  timing profile with the seed-style loop beside it (ff_tools.bench.loops; compare_loops.py).
- ``memory``: RSS of every node after 1 and after ``--memory-minutes`` at 7000 Hz.
- ``live``: loop latency p50/p99 without the live view, with it idle, and with a Foxglove
  client subscribed to every topic, and the live view's CPU (ff_tools.bench.live).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ff_tools.bench.common import ROOT, Row, load_average
from ff_tools.processes import StopRequested, stop_on_signals, wait_until

RESULTS = ROOT / "bench" / "results.json"
CHILD_STOP_TIMEOUT = 120.0  # [s] a benchmark stopping its cell after a signal
ORDER = ("codec", "compensation", "rdt", "latency", "loops", "memory", "live")


def run_benchmark(name: str, args: argparse.Namespace) -> dict:
    """Run one benchmark in this process; return its figures and table rows."""
    if name == "codec":
        from ff_tools.bench import codec

        result = codec.run(args.quick)
        return {"result": result, "rows": [r.as_dict() for r in codec.rows(result)]}
    if name == "compensation":
        from ff_tools.bench import compensation

        result = compensation.run(args.quick, args.runs)
        return {"result": result, "rows": [r.as_dict() for r in compensation.rows(result)]}
    if name == "rdt":
        from ff_tools.bench import rdt

        result = rdt.run(5.0 if args.quick else args.rdt_duration)
        return {"result": result, "rows": [r.as_dict() for r in rdt.rows(result)]}
    if name == "latency":
        from ff_tools.bench import latency

        result = latency.run(200 if args.quick else args.cycles, executor=args.executor,
                             priority=args.priority, sim_priority=args.sim_priority,
                             profile=args.profile)
        return {"result": result, "rows": [r.as_dict() for r in latency.rows(result)]}
    if name == "loops":
        from ff_tools.bench import loops

        result = loops.run(1 if args.quick else args.runs)
        return {"result": result, "rows": [r.as_dict() for r in loops.rows(result)]}
    if name == "memory":
        from ff_tools.bench import memory

        minutes = 1.5 if args.quick else args.memory_minutes
        result = memory.run(minutes=minutes)
        return {"result": result, "rows": [r.as_dict() for r in memory.rows(result)]}
    if name == "live":
        from ff_tools.bench import live

        result = live.run(cycles=150 if args.quick else args.live_cycles,
                          rounds=1 if args.quick else 2)
        return {"result": result, "rows": [r.as_dict() for r in live.rows(result)]}
    raise SystemExit(f"unknown benchmark {name!r}; known: {', '.join(ORDER)}")


def run_child(name: str, args: argparse.Namespace, argv: list[str]) -> dict:
    """Run one benchmark as ``bench.py --child NAME`` and read its JSON.

    On SIGINT or SIGTERM the child is told (SIGTERM; a terminal's Ctrl-C reaches it too) and
    waited for, so that it stops the cell it started before this process exits.
    """
    with tempfile.TemporaryDirectory(prefix="bench_") as tmp:
        out = Path(tmp) / "out.json"
        log = Path(tmp) / "out.log"
        cmd = [sys.executable, __file__, "--child", name, "--child-out", str(out), *argv]
        t0 = time.monotonic()
        with open(log, "wb") as sink:
            proc = subprocess.Popen(cmd, cwd=ROOT, stdout=sink, stderr=subprocess.STDOUT)
            try:    # a polled wait: the deferred stop is raised here, not inside Popen's lock
                wait_until(lambda: proc.poll() is not None, math.inf, 0.05)
            except StopRequested:
                print(f"\nbench: stopping {name} (pid {proc.pid}) and its cell", flush=True)
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(CHILD_STOP_TIMEOUT)
                except subprocess.TimeoutExpired:
                    proc.kill()     # its children get SIGTERM from the kernel (PDEATHSIG)
                    proc.wait()
                raise
        elapsed = time.monotonic() - t0
        output = log.read_text(errors="replace")
        if proc.returncode != 0 or not out.exists():
            tail = output[-2000:]
            return {"error": f"exit {proc.returncode}: {tail}", "elapsed_s": round(elapsed, 1),
                    "rows": [Row(name, "benchmark failed (see results.json)", float("nan"),
                                 ok=False).as_dict()]}
        data = json.loads(out.read_text())
        data["elapsed_s"] = round(elapsed, 1)
        return data


def format_table(rows: list[Row]) -> str:
    header = ("benchmark", "figure", "target", "measured", "ratio vs baseline", "result")
    lines = []
    for r in rows:
        measured = format(r.measured, r.fmt) if r.measured == r.measured else "n/a"
        ratio = "" if r.ratio is None else f"{r.ratio:.2f}x {r.baseline}".strip()
        result = {True: "pass", False: "FAIL", None: ""}[r.ok]
        lines.append((r.benchmark, r.figure, r.target, measured, ratio, result))
    widths = [max(len(h), *(len(line[i]) for line in lines)) if lines else len(h)
              for i, h in enumerate(header)]

    def fmt(cells):
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths, strict=True)) + " |"

    out = [fmt(header), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += [fmt(line) for line in lines]
    return "\n".join(out)


def load_results(path: Path = RESULTS) -> dict:
    if path.exists():
        try:
            return json.loads(path.read_text())
        except json.JSONDecodeError:
            return {}
    return {}


def table_of(results: dict, names) -> str:
    rows = []
    for name in names:
        if name in results:
            rows += [Row.from_dict(r) for r in results[name].get("rows", [])]
    return format_table(rows)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short smoke version")
    parser.add_argument("--only", action="append", choices=ORDER, metavar="NAME",
                        help=f"run only this benchmark (repeatable): {', '.join(ORDER)}")
    parser.add_argument("--skip", action="append", choices=ORDER, default=[], metavar="NAME")
    parser.add_argument("--runs", type=int, default=3, help="median of N runs (noisy ones)")
    parser.add_argument("--cycles", type=int, default=10000, help="latency: loop cycles")
    parser.add_argument("--executor", choices=("events", "single_threaded"),
                        help="latency: ff_control's executor (default: config/cell.yaml's)")
    parser.add_argument("--priority", default="fifo", metavar="fifo[:N]|nice[:N]|off",
                        help="latency: the PC nodes' scheduling priority, as bringup's "
                             "--priority (default %(default)s)")
    parser.add_argument("--sim-priority", default="off", metavar="fifo[:N]|nice[:N]|off",
                        help="latency: sim_cell's (the stand-in for the D71 and the Net F/T "
                             "box, which on a real cell never wait for the PC's CPU; "
                             "default %(default)s)")
    parser.add_argument("--profile", choices=("ideal", "d71_conservative"),
                        help="latency: sim_cell's D71 timing profile (default: command "
                             "latency 0, config/cell.yaml's sim_cell block)")
    parser.add_argument("--rdt-duration", type=float, default=60.0, help="[s] per rate")
    parser.add_argument("--memory-minutes", type=float, default=10.0)
    parser.add_argument("--live-cycles", type=int, default=800,
                        help="live: loop cycles per phase and round")
    parser.add_argument("--table", action="store_true", help="print bench/results.json")
    parser.add_argument("--results", type=Path, default=RESULTS,
                        help="results file to merge into (default bench/results.json)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--child-out", type=Path, help=argparse.SUPPRESS)
    args, _ = parser.parse_known_args()

    if args.child:
        # SIGTERM, like Ctrl-C, unwinds the benchmark through the finally that stops its cell.
        with stop_on_signals():
            print(f"bench child {args.child}: pid {os.getpid()}", flush=True)
            data = run_benchmark(args.child, args)
        args.child_out.write_text(json.dumps(data, indent=1, default=str) + "\n")
        return 0
    if args.table:
        print(table_of(load_results(args.results), ORDER))
        return 0
    names = [n for n in ORDER if (args.only is None or n in args.only) and n not in args.skip]
    argv = [a for a in sys.argv[1:] if not a.startswith("--only") and a not in ORDER]
    argv = [a for a in argv if a != "--skip"]
    results = load_results(args.results)
    print(f"load average at start: {load_average()}", flush=True)
    for name in names:
        print(f"running {name} ...", flush=True)
        try:
            with stop_on_signals(deferred=True):
                data = run_child(name, args, argv)
        except StopRequested as stop:
            print(f"bench: {stop}: stopped during {name}; results not written", flush=True)
            return 130
        data["finished_at"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        data["load_average_after"] = load_average()
        data["quick"] = args.quick
        results[name] = data
        print(table_of({name: data}, [name]).split("\n", 2)[2], flush=True)
        if "error" in data:
            print(data["error"], flush=True)
    args.results.parent.mkdir(parents=True, exist_ok=True)
    args.results.write_text(json.dumps(results, indent=1, default=str) + "\n")
    print()
    print(f"load average at end: {load_average()}")
    print(table_of(results, names))
    print(f"\nfigures: {args.results}")
    failed = [n for n in names if "error" in results[n]]
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
