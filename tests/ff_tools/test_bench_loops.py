"""ff_tools.bench.loops: the table, rows and plots from figures (no cell started here)."""

from __future__ import annotations

import math

import pytest
import yaml
from bench_bag import write_bench_bag

from ff_tools.bench import loops
from support import CELL_YAML


def figures(**over) -> dict:
    f = {"reaction": 40.0, "stepping": 2.0, "admittance": 6.0, "peak_speed": 150.0,
         "ripple": 12.0, "release": 0.4, "zero_packets": 0, "contact_settle": 0.8,
         "contact_overshoot": 0.3, "contact_rms": 0.1, "latency_p50": 2.0,
         "latency_p99": 4.0, "decide_p99": 1.0, "transit_p99": 3.0, "packets": 40.0,
         "packets_after_release": 1.0, "latency_cycles": 120, "ended_early": [],
         "per_run": [{"speed_trace": {"t0_from_onset": -0.3, "release_from_onset": 2.5,
                                      "mm_s": [0.0] * 30 + [120.0] * 250 + [0.0] * 100}}]}
    f.update(over)
    return f


def result() -> dict:
    good = figures()
    seed = figures(stepping=55.0, admittance=1.4, release=6.0, reaction=math.inf,
                   latency_p99=60.0, decide_p99=35.0, transit_p99=40.0)
    return {"profiles": [{"profile": "d71_conservative", "command_latency_s": 0.05, "runs": 1,
                          "load_average_1min": [1.0, 2.0], "logs": "/tmp/x",
                          "modes": {"waiting": good, "seed-style": seed}}]}


def test_table_says_pass_fail_and_by_how_much():
    text = loops.table(result())
    assert "profile d71_conservative (command latency 50 ms)" in text
    assert "<= 120 ms" in text                         # 2 x 50 ms + 20 ms
    stepping = next(line for line in text.splitlines() if line.strip().startswith("stepping"))
    assert "2 pass" in stepping and "55 FAIL +50" in stepping
    reaction = next(line for line in text.splitlines() if line.strip().startswith("reaction"))
    assert "inf FAIL" in reaction
    assert "seed-style: latency p99 dominated by transit" in text


def test_rows_judge_every_target_and_name_the_miss():
    rows = loops.rows(result())
    judged = [r for r in rows if r.ok is not None]
    assert len(judged) == 2 * len(loops.lm.targets("ideal", 0.0))
    assert all(r.ok for r in judged if r.figure.startswith("d71_conservative, waiting"))
    release = next(r for r in rows if r.figure.startswith("d71_conservative, seed-style: "
                                                          "release"))
    assert release.ok is False and "(missed by 5)" in release.figure


def test_plot_draws_each_profiles_bag_and_refuses_a_result_without_one(tmp_path):
    res = result()
    with pytest.raises(loops.push_plot.PushPlotError, match="d71_conservative: no bag"):
        loops.plot(res, tmp_path)
    res["profiles"][0]["bag"] = str(tmp_path / "loops_d71_conservative")
    write_bench_bag(tmp_path / "loops_d71_conservative")
    paths = loops.plot(res, tmp_path / "figures")
    assert [p.name for p in paths] == ["flange_speed_d71_conservative.png"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert loops.plot(res, tmp_path / "figures", all_modes=True)[0].name == \
        "flange_speed_d71_conservative_all_modes.png"


def test_the_default_mode_is_the_one_cell_yaml_selects():
    modes = {"waiting": {"loop_mode": "waiting"}, "streaming": {"loop_mode": "streaming"},
             "controller": {"loop_location": "controller"}, loops.SEED[0]: loops.SEED[1]}
    cell = {"loop_mode": "streaming", "loop_location": "pc", "clamp_steps": True,
            "anti_windup": True, "integral_reset": True, "release_check": True}
    assert loops.default_mode(modes, cell) == "streaming"
    assert loops.default_mode(modes, {**cell, "loop_mode": "waiting"}) == "waiting"
    assert loops.default_mode(modes, {**cell, "loop_location": "controller",
                                      "loop_mode": "x"}) == "controller"
    assert loops.default_mode({"a": {"loop_mode": "y"}}, cell) == ""


def test_the_cells_default_loop_is_a_compared_mode_and_the_seed_waits():
    block = yaml.safe_load(CELL_YAML.read_text())["ff_control"]["ros__parameters"]
    names = {k for changes in loops.MODES.values() for k in changes}
    assert loops.default_mode(loops.MODES, {n: block[n] for n in names}) == block["loop_mode"]
    assert loops.SEED[1]["loop_mode"] == "waiting"


def test_the_contact_table_has_a_line_per_loop_and_stiffness():
    row = {"contact_settle": 0.7, "contact_overshoot": 0.0, "contact_rms": 0.1,
           "peak_force": 10.6, "moves": 4, "holds": 2, "ended_early": [],
           "per_run": [{"contact_settle": 0.7}, {"contact_settle": 0.75}]}
    result = {"profiles": [{"profile": "d71_conservative", "command_latency_s": 0.05,
                            "runs": 2, "load_average_1min": [1.0, 2.0], "logs": "/x",
                            "default_mode": "auto", "ff_params": {"contact_stiffness": 2e4},
                            "contact": {"auto": {"5000": row, "20000": dict(row)},
                                        "seed-style": {"5000": dict(row, ended_early=["x"])}}}]}
    text = loops.contact_table(result)
    assert "contact, profile d71_conservative (command latency 50 ms)" in text
    assert "ff_control {'contact_stiffness': 20000.0}" in text
    lines = [line for line in text.splitlines() if line.startswith("  auto (default)")]
    assert [line.split()[2] for line in lines] == ["5000", "20000"]
    assert "0.70, 0.75" in lines[0]
    assert any(line.startswith("  seed-style") and "ended early: ['x']" in line
               for line in text.splitlines())


def test_the_table_lists_every_push_then_the_median_and_the_worst():
    res = result()
    pushes = [{"stepping": 0.0, "ripple": 9.0, "admittance": 5.4, "reaction": 90.0,
               "release": 2.0, "packets": 37.0, "busy": 0.0},
              {"stepping": 12.0, "ripple": 49.0, "admittance": 4.6, "reaction": 130.0,
               "release": 4.5, "packets": 30.0, "busy": 1.0, "ended": "aborted"},
              {"stepping": 2.0, "ripple": 10.0, "admittance": 5.3, "reaction": 100.0,
               "release": 3.0, "packets": 36.0, "busy": 0.0}]
    res["profiles"][0]["modes"]["waiting"]["per_run"] = pushes
    lines = loops.table(res).splitlines()
    at = lines.index("  waiting, per push: stepping [%], ripple [%], admittance [mm/s/N], "
                     "reaction [ms], release [mm], packets, busy")
    rows = [line.split() for line in lines[at + 1:at + 6]]
    assert [r[:3] for r in rows[:3]] == [["push", "1:", "0"], ["push", "2:", "12"],
                                         ["push", "3:", "2"]]
    assert "ended early: aborted" in lines[at + 2]
    assert rows[3] == ["median:", "2", "10", "5.3", "100", "3", "36", "0"]
    # the worst: highest stepping, ripple, reaction, release, busy; lowest admittance, packets
    assert rows[4] == ["worst:", "12", "49", "4.6", "130", "4.5", "30", "1"]
    # a mode without figures per push (the seed's, here: an older result) has no such lines
    assert not any(line.startswith("  seed-style, per push") for line in lines)
