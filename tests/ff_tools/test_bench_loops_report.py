"""ff_tools.bench.loops_report: the README's table from a loops-bench result."""

from __future__ import annotations

import json
import math

from ff_tools.bench import loops_report


def figures(**over) -> dict:
    f = {"reaction": 40.0, "stepping": 2.0, "admittance": 6.0, "peak_speed": 150.0,
         "ripple": 12.0, "release": 0.4, "zero_packets": 0, "contact_settle": 0.8,
         "contact_overshoot": 0.3, "contact_rms": 0.1, "latency_p50": 2.0,
         "latency_p99": 4.0, "decide_p99": 1.0, "transit_p99": 3.0, "packets": 40.0,
         "packets_after_release": 1.0, "latency_cycles": 120, "ended_early": []}
    f.update(over)
    return f


def result() -> dict:
    def profile(name, latency, reaction, loads):
        return {"profile": name, "command_latency_s": latency, "runs": 2,
                "load_average_1min": loads, "default_mode": "streaming",
                "modes": {"waiting": figures(reaction=reaction, release=2.0),
                          "seed-style": figures(stepping=55.0, contact_settle=math.inf,
                                                ended_early=["sensor stale"]),
                          "streaming": figures(reaction=reaction),
                          "controller": figures(latency_p50=math.nan, latency_p99=math.nan,
                                                decide_p99=math.nan, transit_p99=math.nan,
                                                latency_cycles=0)}}
    # reaction 100 ms: misses ideal's 60 ms, meets the conservative 2 x 50 + 20 = 120 ms
    return {"profiles": [profile("ideal", 0.0, 100.0, [1.5, 2.25]),
                         profile("d71_conservative", 0.05, 100.0, [3.0, 4.0])]}


def _row(text: str, start: str) -> list[str]:
    line = next(li for li in text.splitlines() if li.startswith(f"| {start}"))
    return [c.strip() for c in line.strip("|").split(" | ")]


def test_columns_default_first_seed_last_cells_per_profile():
    text = loops_report.markdown(result())
    assert _row(text, "figure") == ["figure [target]; ideal \\| d71_conservative",
                                    "streaming (default)", "waiting", "controller",
                                    "seed-style"]
    assert text.splitlines()[1] == "|---|---|---|---|---|"
    reaction = _row(text, "reaction")
    assert reaction[0] == "reaction, push -> 0.1 mm [<= 60 ms / <= 120 ms]"
    assert reaction[1] == "100 ✗ \\| 100"              # per profile's own target
    assert _row(text, "release")[1:3] == ["0.4 \\| 0.4", "2 ✗ \\| 2 ✗"]
    assert _row(text, "stepping")[4] == "55 ✗ \\| 55 ✗"
    assert _row(text, "contact: within")[4] == "never ✗ \\| never ✗"
    assert _row(text, "motion packets")[1] == "40 (1) \\| 40 (1)"


def test_a_figure_that_could_not_be_taken_is_a_dash_not_a_miss():
    text = loops_report.markdown(result())
    assert _row(text, "PC latency")[3] == "- / - \\| - / -"
    assert _row(text, "PC latency")[1] == "2 / 4 \\| 2 / 4"
    assert _row(text, "PC latency")[0].endswith("[<= 5 ms]")


def test_runs_loads_and_early_ends_are_said_under_the_table():
    text = loops_report.markdown(result())
    assert ("- ideal (command latency 0 ms): medians of 2 held 20 N push(es) per loop, "
            "load average 1 min 1.5-2.2; goals that ended early: {'seed-style': "
            "['sensor stale']}") in text
    assert "(120, 120 in the first column)" in text


def test_a_result_read_back_from_its_json_gives_the_same_table():
    res = result()
    again = json.loads(json.dumps(res))               # inf and NaN as --json writes them
    assert loops_report.markdown(again) == loops_report.markdown(res)
