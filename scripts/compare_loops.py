#!/usr/bin/env python3
"""Compare the force-feedback loop with the seed-style loop on the simulated cell.

By default: the metrics of issue 16 that can fail (ff_tools.bench.loops, ff_tools.
loop_metrics), for each loop mode on each controller timing profile (config/
d71_timing_ideal.yaml, config/d71_timing_conservative.yaml) with the seed-style loop beside
it in the same cell: reaction, stepping, admittance, ripple, release travel, zero-increment
packets, contact settling, PC-side latency; each against its target, pass/FAIL and by how
much it misses, then every held push's figures per mode with their median and the worst.
``--json FILE`` also writes the figures. ``--runs N`` (``--pushes N``) held pushes per mode
(default 2); ``--mode M`` (repeatable) only those modes, ``--no-seed`` without the
seed-style loop (for tracing one mode over many pushes; the issue's table wants both).

``python scripts/compare_loops.py [--profile ideal|d71_conservative ...] [--runs N]
[--mode M ...] [--no-seed] [--json FILE] [--bag DIR] [--plot DIR [--all-modes]]
[--markdown FILE]``
``python scripts/compare_loops.py --from-json FILE [--plot DIR] [--markdown FILE]``
``python scripts/compare_loops.py --contact [--profile P ...] [--stiffness N/m ...]
[--mode M ...] [--runs N] [--no-seed] [--set NAME=VALUE ...] [--json FILE]``

``--contact`` runs only the contact scenario (set point Fz = -10 N, a table 5 mm below the
tool tip), for each loop (``--mode``, repeatable; default every mode) and the seed-style one,
on tables of each ``--stiffness`` [N/m] (repeatable; default 5000, the issue's table), ``--runs``
goals each: settling into +-0.5 N, overshoot, steady RMS error, peak force, motion packets
and holds on the D71 wire.

Each profile's run is recorded into an MCAP bag (the cell's recorder: /flange_pose,
/joint_states, /kawasaki/status, /ff_control/wrench_base, /sim_cell/apply_wrench, the
/force_feedback action's status and feedback) with ``push_marks.json`` (loop, onset, release
of every push) in the bag folder: ``--bag DIR`` puts them at ``DIR/loops_<profile>`` (else
in the run's log folder). ``--plot DIR`` draws ``flange_speed_<profile>.png`` from each bag:
a panel per loop (seed-style and the default; ``--all-modes``: every loop), the flange
speed over 10 ms from the push onset, the push shaded, the admittance target and the
250 mm/s cap; ``python scripts/plot_bag.py BAG`` draws it from a bag afterwards.
``--markdown FILE`` writes the README's table (ff_tools.bench.loops_report: a row per figure
with its target, a column per loop, ``ideal | d71_conservative`` in each cell, misses
marked); ``--from-json FILE`` takes an earlier run's ``--json`` output instead of running the
cell (repeatable: one run per profile gives one table; the bags must still be where they
were recorded for ``--plot``).

With ``--settling``, the earlier comparison (settling after the release) instead: it
starts the whole simulated cell (sim_cell, bridge, Net F/T node, ff_control) once and runs
the closed-loop scenarios of issue 5 for each loop variant in the same run:

- (a) hand guiding: position mode, set point 0, 20 N along +X for 2 s, then released;
  signal: flange X after the release (settling to rest, drift past the rest position) and
  |Fx| at rest;
- (b) contact: set point Fz = -10 N, table 5 mm below the tool tip (5 kN/m); signal: F*z
  from the goal start (band ±1 N around +10 N);
- (c) orientation: 2 N·m about the tool axis for 2 s, then released; signal: JT6 after the
  release (settling to rest, overshoot past it) and the reduced moments at rest.

Variants: ``ours`` (config/cell.yaml: clamp, anti-windup), ``seed-style`` (the same gains,
no clamp, no anti-windup, waiting for each step) and ``seed-style, seed-era gains`` (the
first gains of cell.yaml with a 10x larger integral share). Prints one table.

``python scripts/compare_loops.py --settling [--log-dir DIR]``
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import yaml

from ff_tools.bench import loops, loops_report
from ff_tools.bench.loop_variants import NOTES, VARIANTS, scenario_a, scenario_b, scenario_c
from ff_tools.cell import cell_env
from ff_tools.domain import claim_domain_id
from ff_tools.processes import stop_on_signals


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument("--profile", action="append", choices=loops.PROFILES,
                        help="timing profile (repeatable; default: all)")
    parser.add_argument("--runs", "--pushes", type=int, default=2,
                        help="held pushes per mode (each push's figures are printed)")
    parser.add_argument("--json", type=Path, help="also write the figures to this file")
    parser.add_argument("--bag", type=Path, help="folder of the bags (loops_<profile>)")
    parser.add_argument("--plot", type=Path,
                        help="folder for PNGs of the flange speed, drawn from the bags")
    parser.add_argument("--all-modes", action="store_true",
                        help="--plot: a panel for every loop, not only seed-style + default")
    parser.add_argument("--markdown", type=Path, help="write the README's table to this file")
    parser.add_argument("--from-json", type=Path, metavar="FILE", action="append",
                        help="report on an earlier run's --json output instead of running "
                             "(repeatable: the profiles of several runs in one table)")
    parser.add_argument("--contact", action="store_true",
                        help="only the contact scenario, per loop and table stiffness")
    parser.add_argument("--stiffness", type=float, action="append",
                        help="--contact: table stiffness [N/m] (repeatable; default 5000)")
    parser.add_argument("--mode", action="append", choices=tuple(loops.MODES),
                        help="loop mode (repeatable; default every mode)")
    parser.add_argument("--set", action="append", metavar="NAME=VALUE", default=[],
                        help="--contact: an ff_control parameter of the cell (repeatable)")
    parser.add_argument("--no-seed", action="store_true",
                        help="without the seed-style loop (the default: beside the modes)")
    parser.add_argument("--settling", action="store_true",
                        help="the earlier settling comparison instead")
    parser.add_argument("--log-dir", type=Path, help="--settling: node logs")
    args = parser.parse_args()
    if args.contact:
        return contact(args)
    if not args.settling:
        if args.from_json:
            result = {"profiles": [p for path in args.from_json
                                   for p in _load_result(path)["profiles"]]}
        else:
            if args.runs < 1:
                raise SystemExit(f"compare_loops: --runs {args.runs} must be >= 1")
            modes = None if not args.mode else {m: loops.MODES[m] for m in args.mode}
            result = loops.run(args.runs, tuple(args.profile or loops.PROFILES), modes,
                               bag_dir=args.bag, seed=not args.no_seed)
        print(loops.table(result))
        if args.json:
            args.json.write_text(json.dumps(result, indent=2, default=str) + "\n")
        if args.markdown:
            args.markdown.write_text(loops_report.markdown(result))
            print(f"markdown: {args.markdown}")
        for profile in result["profiles"]:
            print(f"bag: {profile['bag']}")
        if args.plot:
            for path in loops.plot(result, args.plot, args.all_modes):
                print(f"plot: {path}")
        return 0
    return settling(args)


def contact(args: argparse.Namespace) -> int:
    from ff_tools.bench.cellrun import use_own_domain

    use_own_domain()
    modes = {m: loops.MODES[m] for m in (args.mode or loops.MODES)}
    stiffnesses = tuple(args.stiffness or (loops.TABLE_STIFFNESS,))
    if any(not 0.0 < k <= 1e7 for k in stiffnesses):
        raise SystemExit(f"compare_loops: --stiffness {stiffnesses} must be in (0, 1e7] N/m")
    ff_params = {}
    for item in args.set:
        name, sep, value = item.partition("=")
        if not sep or not name:
            raise SystemExit(f"compare_loops: --set {item!r} is not NAME=VALUE")
        ff_params[name] = yaml.safe_load(value)
    result = {"profiles": [loops.run_contact(p, stiffnesses, args.runs, modes,
                                             seed=not args.no_seed, ff_params=ff_params)
                           for p in (args.profile or loops.PROFILES)]}
    print(loops.contact_table(result))
    if args.json:
        args.json.write_text(json.dumps(result, indent=2, default=str) + "\n")
    return 0


def _load_result(path: Path) -> dict:
    """An earlier run's --json output (inf and NaN as json writes them)."""
    try:
        result = json.loads(path.read_text())
        result["profiles"][0]["modes"]
    except (OSError, ValueError, KeyError, IndexError, TypeError) as err:
        raise SystemExit(f"compare_loops: {path} is not a --json output: {err}") from err
    return result


def settling(args: argparse.Namespace) -> int:
    os.environ.update(cell_env(claim_domain_id()))
    from ff_tools.operator import Operator
    from ff_tools.simcell import Cell

    log_dir = args.log_dir or Path(tempfile.mkdtemp(prefix="compare_loops_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    # A comparison, not a safety test: a generous sensor_timeout so that pauses of a loaded
    # machine do not end the goals (aborted runs are shown as such).
    cell = Cell(log_dir, ff_params={"sensor_timeout": 0.6}).start()
    op = None
    rows = []
    try:
        op = Operator()
        op.wait_ready()
        defaults = loops.shipped_values(VARIANTS)
        for variant, changes in VARIANTS.items():
            loops.apply_variant(op, variant, changes, defaults)
            print(f"running {variant} ...", flush=True)
            NOTES.append(f"-- {variant}")
            rows.append((variant, *(run(cell, op) for run in (scenario_a, scenario_b,
                                                               scenario_c))))
    finally:
        if op is not None:
            op.close()
        cell.stop()
    print()
    print("Closed loop on the simulated cell (same run; settling after the release for (a), (c),"
          " from the goal start for (b))")
    header = (f"{'variant':27s}| {'(a) settle s':>12s} {'drift mm':>8s} {'over mm':>7s} "
              f"{'|Fx| N':>6s} | {'(b) settle s':>12s} {'over N':>6s} {'ss N':>5s} | "
              f"{'(c) settle s':>12s} {'drift °':>7s} {'over °':>6s} {'|m| N·m':>7s}")
    print(header)
    print("-" * len(header))
    def cells(values, widths, digits):
        if values is None:
            return " ".join(f"{'aborted':>{w}s}" if i == 0 else " " * w
                            for i, w in enumerate(widths))
        return " ".join(f"{v:{w}.{d}f}" for v, w, d in zip(values, widths, digits, strict=True))

    for variant, a, b, c in rows:
        print(f"{variant:27s}| {cells(a, (12, 8, 7, 6), (2, 2, 2, 2))} | "
              f"{cells(b, (12, 6, 5), (2, 2, 2))} | {cells(c, (12, 7, 6, 7), (2, 2, 2, 3))}")
    for note in NOTES:
        print("  " + note)
    print(f"\nlogs: {log_dir}")
    return 0


if __name__ == "__main__":
    with stop_on_signals():    # SIGTERM, like Ctrl-C, stops the cell it started
        sys.exit(main())
