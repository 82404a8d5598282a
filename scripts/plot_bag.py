#!/usr/bin/env python3
"""Plot the flange speed under the held pushes of a loops-bench bag.

    python scripts/plot_bag.py BAG [BAG ...] [--out DIR] [--all-modes]

BAG is a bag folder the loops bench recorded (``scripts/compare_loops.py``, ``./run bench
--only loops``) with its ``push_marks.json``. Writes ``flange_speed_<profile>.png`` into DIR
(default: the bag's parent folder): a panel per loop (the seed-style loop and the default
one; ``--all-modes``: every loop of the run), the flange speed over 10 ms intervals from
/flange_pose on a shared time axis from the push onset, the push shaded, the admittance
target (5 mm/s per N) and the 250 mm/s cap as lines, each panel titled with its stepping,
admittance, ripple and release travel taken from the same poses. Needs no ROS.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ff_tools.bag import BagError
from ff_tools.push_plot import PushPlotError, plot_bag


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bags", type=Path, nargs="+", metavar="BAG")
    parser.add_argument("--out", type=Path, help="output folder (default: beside the bag)")
    parser.add_argument("--all-modes", action="store_true", help="a panel for every loop")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    status = 0
    for bag in args.bags:
        try:
            path = plot_bag(bag, args.out or bag.parent, args.all_modes)
        except (BagError, PushPlotError) as err:
            print(f"plot_bag: {err}", file=sys.stderr)
            status = 2
            continue
        print(f"plot: {path}")
    return status


if __name__ == "__main__":
    sys.exit(main())
