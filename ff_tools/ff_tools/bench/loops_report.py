"""The README's table of the loops bench (issue 16, "measured and reported"), from its result.

:func:`markdown` turns a :func:`ff_tools.bench.loops.run` result (or the JSON that
``scripts/compare_loops.py --json`` wrote) into one Markdown table: a row per figure of
issue 16 section 3 with its target, a column per loop (the default one first, the
seed-style loop last), each cell ``ideal | d71_conservative`` (the profiles in the order
they ran) and a figure that misses its target marked ✗; the lines under it say the runs,
the load and the default loop. The numbers are the result's, never re-rounded by hand.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from .. import loop_metrics as lm

MISS = " ✗"


def _num(value: float, digits: int = 3) -> str:
    if isinstance(value, float) and math.isnan(value):
        return "-"
    if isinstance(value, float) and math.isinf(value):
        return "never"
    if isinstance(value, float):
        if value == 0.0:
            return "0"
        text = f"{value:.{digits}g}"
        return text if "e" not in text else f"{value:.0f}"
    return str(value)


#: (row heading, figure key of the target or None, how to print a mode's figures).
Row = tuple[str, str | None, Callable[[dict], str]]


def _rows() -> list[Row]:
    def one(key: str, digits: int = 3) -> Callable[[dict], str]:
        return lambda f: _num(f[key], digits)

    return [
        ("reaction, push -> 0.1 mm [ms]", "reaction", one("reaction", 2)),
        ("stepping, last 1.5 s of the push [%]", "stepping", one("stepping", 2)),
        ("admittance [mm/s per N]", "admittance", one("admittance")),
        ("peak 10 ms speed [mm/s]", "peak_speed", one("peak_speed")),
        ("ripple, std/mean [%]", "ripple", one("ripple")),
        ("release travel [mm]", "release", one("release")),
        ("zero-increment packets, all pushes", "zero_packets", one("zero_packets")),
        ("motion packets per push (after the release)", None,
         lambda f: f"{_num(f['packets'], 3)} ({_num(f['packets_after_release'], 2)})"),
        ("contact: within ±0.5 N [s]", "contact_settle", one("contact_settle", 2)),
        ("contact: overshoot [N]", "contact_overshoot", one("contact_overshoot", 2)),
        ("PC latency p50 / p99, the target on p99 [ms]", "latency_p99",
         lambda f: f"{_num(f['latency_p50'], 2)} / {_num(f['latency_p99'], 2)}"),
        ("of which decide p99 / transit p99 [ms]", None,
         lambda f: f"{_num(f['decide_p99'], 2)} / {_num(f['transit_p99'], 2)}"),
    ]


def mode_order(result: dict) -> list[str]:
    """The loops as columns: the default one first, the seed-style loop last."""
    modes: list[str] = []
    for profile in result["profiles"]:
        modes += [m for m in profile["modes"] if m not in modes]
    default = next((p.get("default_mode") for p in result["profiles"]
                    if p.get("default_mode")), "")
    seed = [m for m in modes if m.startswith("seed")]
    rest = [m for m in modes if m != default and m not in seed]
    return ([default] if default in modes else []) + rest + seed


def _target_text(result: dict, key: str) -> str:
    texts = []
    for profile in result["profiles"]:
        t = lm.targets(profile["profile"], profile["command_latency_s"]).get(key)
        if t is not None and t.text().strip() not in texts:
            texts.append(t.text().strip())
    return " / ".join(texts)


def markdown(result: dict) -> str:
    """The Markdown table of a loops-bench result, with its run conditions under it."""
    profiles = result["profiles"]
    modes = mode_order(result)
    default = next((p.get("default_mode") for p in profiles if p.get("default_mode")), "")
    names = " \\| ".join(p["profile"] for p in profiles)
    head = [f"{m} (default)" if m == default else m for m in modes]
    lines = [f"| figure [target]; {names} | " + " | ".join(head) + " |",
             "|---" * (len(modes) + 1) + "|"]
    for heading, key, show in _rows():
        target = _target_text(result, key) if key else ""
        cells = []
        for mode in modes:
            parts = []
            for profile in profiles:
                f = profile["modes"].get(mode)
                if f is None:
                    parts.append("-")
                    continue
                text = show(f)
                tg = lm.targets(profile["profile"], profile["command_latency_s"]).get(key or "")
                value = float(f[key]) if key else math.nan
                if tg is not None and not math.isnan(value) and not lm.judge(tg, value).ok:
                    text += MISS
                parts.append(text)
            cells.append(" \\| ".join(parts))
        # The target replaces the unit (it carries it): "stepping, ... [<= 5 %]".
        label = f"{heading.rsplit(' [', 1)[0]} [{target}]" if target else heading
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("")
    for profile in profiles:
        loads = profile["load_average_1min"]
        ended = {m: f["ended_early"] for m, f in profile["modes"].items() if f["ended_early"]}
        lines.append(f"- {profile['profile']} (command latency "
                     f"{profile['command_latency_s'] * 1e3:g} ms): medians of {profile['runs']} "
                     f"held 20 N push(es) per loop, load average 1 min "
                     f"{min(loads):.1f}-{max(loads):.1f}"
                     + (f"; goals that ended early: {ended}" if ended else ""))
    cycles = ", ".join(str(p["modes"][modes[0]]["latency_cycles"]) for p in profiles
                       if modes and modes[0] in p["modes"])
    lines.append(f"- ✗: misses its target. Latency over the bench's own increments ({cycles} "
                 f"in the first column); the >= 2000-cycle figure is `bench --only latency`.")
    return "\n".join(lines) + "\n"
