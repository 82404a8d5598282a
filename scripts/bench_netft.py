#!/usr/bin/env python3
"""Benchmark of the Net F/T path: 7000 Hz ingestion into the real node process, Kalman cost.

Runs the Net F/T emulator (the ROS-free core of sim_cell) in this process at ``--rate`` Hz,
starts ``python -m netft_node`` as its own process against it, and measures over
``--duration`` seconds (after a warm-up):

- records lost at the node (its /diagnostics ``lost`` counter: gaps in rdt_sequence) and
  records the node received against those the emulator sent, over the whole run (the
  emulator is paused at the end so both totals settle);
- the node's CPU use as a share of one core (utime + stime from /proc/<pid>/stat);
- the rate of /netft/wrench messages achieved (counted by a subscriber in this process);
- the Kalman filter's cost per sample (core, batch of 7 = one 1 ms drain at 7000 Hz, and
  filterpy's predict/update per axis for comparison).

Usage: ``./run py scripts/bench_netft.py [--rate 7000] [--duration 30] [--kalman]
[--publish-rate 500] [--subscriber reliable|sensor] [--trace] [--wake-margin-max S]
[--wake-lead S] [--json FILE]``. CPU is also given per 1000 records (load-independent),
with the busiest threads of the node and their voluntary context switches per second.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ff_tools.bench.netft_ingest import run


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rate", type=float, default=7000.0, help="[Hz] emulator rate")
    parser.add_argument("--duration", type=float, default=30.0, help="[s] measured window")
    parser.add_argument("--warmup", type=float, default=3.0, help="[s] before measuring")
    parser.add_argument("--publish-rate", type=float, default=500.0, help="[Hz] node param")
    parser.add_argument("--kalman", action="store_true", help="kalman.enabled on the node")
    parser.add_argument("--subscriber", choices=("reliable", "sensor"), default="reliable",
                        help="QoS of the counting subscriber (sensor: best effort)")
    parser.add_argument("--trace", action="store_true",
                        help="NETFT_NODE_TRACE on: record arrival -> published latency")
    parser.add_argument("--wake-margin-max", type=float, help="[s] node parameter")
    parser.add_argument("--wake-lead", type=float, help="[s] node parameter (0: off)")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    args = parser.parse_args()
    result = run(args)
    for key, value in result.items():
        print(f"{key:34s} {value}")
    if args.json:
        args.json.write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
