#!/usr/bin/env python3
"""Benchmark of the release (issue 16): the time line from the push end to the robot stopped.

Starts the simulated cell on each ``--profile`` (default: both), runs ``--pushes`` held 20 N
pushes of the default loop and prints, per push, the release travel, the flange speed at the
push end and the parts of the time line (ff_tools.bench.release): sense (push end at the
tool -> the let-go sample's stamp), delivery (-> ff_control's sample callback), decide
(-> release hold sent), transit (-> Com 9 in the D71 wire log), scan (-> the D71's next PC
scan), brake (-> the flange stopped), with the bound v * (push end -> hold taken) +
v^2 / (2 hold_decel) beside the measured travel.

Usage: ``./run py scripts/bench_release.py [--profile ideal|d71_conservative ...]
[--pushes N] [--priority fifo|off] [--netft-fifo N] [--d71-fifo N] [--json FILE]``
(under /work/coord/cellslot on a shared machine).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ff_tools.bench import loops, release
from ff_tools.processes import stop_on_signals


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--profile", action="append", choices=loops.PROFILES,
                        help="timing profile (repeatable; default: both)")
    parser.add_argument("--pushes", type=int, default=6, help="held pushes per profile")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    parser.add_argument("--priority", default="off", metavar="fifo[:N]|nice[:N]|off",
                        help="the PC nodes' scheduling priority (bringup's default: fifo; "
                             "default here %(default)s, as compare_loops)")
    parser.add_argument("--netft-fifo", type=int, default=release.NETFT_FIFO, metavar="N",
                        help="sim_cell's netft_sender_priority: the Net F/T emulator's sender "
                             "at SCHED_FIFO N (default %(default)s, above bringup's PC nodes; "
                             "0: normal)")
    parser.add_argument("--d71-fifo", type=int, default=release.D71_FIFO, metavar="N",
                        help="sim_cell's d71_recv_priority: the D71 emulator's receive task "
                             "at SCHED_FIFO N (default %(default)s; 0: normal)")
    args = parser.parse_args()
    if args.pushes < 1:
        parser.error("--pushes must be >= 1")
    results = []
    for profile in args.profile or loops.PROFILES:
        result = release.run(profile, args.pushes, args.priority, args.netft_fifo,
                             args.d71_fifo)
        print(release.table(result), flush=True)
        results.append(result)
    if args.json:
        args.json.write_text(json.dumps({"profiles": results}, indent=2, default=str) + "\n")
    return 0


if __name__ == "__main__":
    with stop_on_signals():
        sys.exit(main())
