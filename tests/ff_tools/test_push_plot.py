"""ff_tools.push_plot: flange speed of a loops-bench bag (a bag written here, no process)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from bench_bag import (
    PUSH_S,
    PUSHES,
    SEED_AFTER_STEPS,
    SMOOTH_MM_S,
    SMOOTH_TAIL_S,
    STEP_CYCLE_S,
    STEP_MM,
    STEP_MOVE_S,
    write_bench_bag,
)

from ff_tools import push_plot
from ff_tools.bag import BagWriter


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bench") / "loops_d71_conservative"
    write_bench_bag(folder)
    return folder


def test_speed_and_figures_come_from_the_bags_poses(bag):
    marks, by_mode = push_plot.traces(bag)
    assert marks.default_mode == "waiting" and len(by_mode["waiting"]) == 2
    for tr in by_mode["waiting"]:
        assert tr.stepping == 0.0
        assert tr.admittance == pytest.approx(SMOOTH_MM_S / 20.0, rel=1e-3)
        assert tr.ripple < 1.0
        assert tr.release_mm == pytest.approx(SMOOTH_MM_S * SMOOTH_TAIL_S, abs=0.05)
        assert tr.t[0] == pytest.approx(-push_plot.BEFORE_S, abs=1e-6)
        assert tr.release_s == pytest.approx(PUSH_S, abs=1e-6)
        assert np.max(tr.mm_s[tr.t < 0.04]) < 1e-6            # at rest before the reaction
        pushing = (tr.t > 0.1) & (tr.t < PUSH_S - 0.02)
        assert tr.mm_s[pushing] == pytest.approx(SMOOTH_MM_S, rel=1e-3)
        assert np.max(tr.mm_s[tr.t > PUSH_S + 0.02]) < 1e-6   # stopped after the release
    for tr in by_mode["seed-style"]:
        assert 65.0 <= tr.stepping <= 76.0                   # 5 of every 7 intervals stopped
        assert tr.admittance == pytest.approx(STEP_MM / STEP_CYCLE_S / 20.0, rel=0.05)
        assert tr.release_mm == pytest.approx(SEED_AFTER_STEPS * STEP_MM, abs=0.3)
        assert np.max(tr.mm_s) == pytest.approx(STEP_MM / STEP_MOVE_S, rel=0.01)


def test_the_figure_has_a_panel_per_loop_with_target_cap_and_push(bag):
    import matplotlib.pyplot as plt

    fig = push_plot.figure(bag)
    try:
        axes = fig.axes
        assert [ax.get_title(loc="left").split(":")[0] for ax in axes] == [
            "seed-style (the seed's loop)", "waiting (default)"]
        assert "stepping 0 %, admittance 6.00 mm/s/N" in axes[1].get_title(loc="left")
        assert "timing profile d71_conservative (command latency 50 ms)" in \
            fig._suptitle.get_text()
        for ax in axes:
            flat = {float(line.get_ydata()[0]) for line in ax.get_lines()
                    if len(set(line.get_ydata())) == 1 and len(line.get_ydata()) == 2}
            assert {100.0, 250.0} <= flat                     # 5 mm/s/N x 20 N; the cap
            (span,) = ax.patches
            x0, x1 = span.get_x(), span.get_x() + span.get_width()
            assert (x0, x1) == pytest.approx((0.0, PUSH_S), abs=1e-6)
            assert len(ax.get_lines()) == 4                   # 2 pushes + 2 lines
        assert axes[0].get_shared_x_axes().joined(axes[0], axes[1])
        assert axes[0].get_ylim()[1] > 250.0
        assert axes[-1].get_xlabel() == "time from push onset [s]"
        (legend,) = fig.legends
        assert [t.get_text() for t in legend.get_texts()] == [
            "other pushes", "first push", "push 20 N", "target 100 mm/s (5 mm/s/N)",
            "cap 250 mm/s"]
    finally:
        plt.close(fig)
    fig = push_plot.figure(bag, all_modes=True)
    try:
        assert [ax.get_title(loc="left").split(":")[0] for ax in fig.axes] == [
            "seed-style (the seed's loop)", "waiting (default)",
            "streaming"]
    finally:
        plt.close(fig)


def test_plot_bag_writes_a_small_png_named_by_profile(bag, tmp_path):
    path = push_plot.plot_bag(bag, tmp_path / "figures")
    assert path.name == "flange_speed_d71_conservative.png"
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) < 200_000
    assert push_plot.plot_bag(bag, tmp_path, all_modes=True).name == \
        "flange_speed_d71_conservative_all_modes.png"


def test_a_bag_without_marks_or_poses_is_a_clear_error(tmp_path, bag):
    empty = tmp_path / "plain"
    BagWriter(empty).close()
    with pytest.raises(push_plot.PushPlotError, match="no push_marks.json .* loops bench"):
        push_plot.traces(empty)
    push_plot.write_marks(empty, push_plot.read_marks(bag))
    with pytest.raises(push_plot.PushPlotError, match="no /flange_pose"):
        push_plot.traces(empty)
    data = json.loads((bag / push_plot.MARKS_FILE).read_text())
    data["version"] = 99
    (empty / push_plot.MARKS_FILE).write_text(json.dumps(data))
    with pytest.raises(push_plot.PushPlotError, match="version 99"):
        push_plot.read_marks(empty)
    del data["pushes"]
    data["version"] = push_plot.MARKS_VERSION
    (empty / push_plot.MARKS_FILE).write_text(json.dumps(data))
    with pytest.raises(push_plot.PushPlotError, match="not a marks file"):
        push_plot.read_marks(empty)


def test_poses_that_do_not_cover_a_push_name_it(tmp_path):
    folder = tmp_path / "short"
    marks = write_bench_bag(folder, PUSHES[:1])
    later = marks.pushes[0].end_ns + 10_000_000_000      # 10 s after the last pose
    marks.pushes.append(push_plot.Push("seed-style", 1, 20.0, later, later + 500_000_000,
                                       later + 2_500_000_000, later + 4_000_000_000))
    push_plot.write_marks(folder, marks)
    with pytest.raises(push_plot.PushPlotError,
                       match=r"seed-style run 1: the poses \(-1\d\.\d+\.\.-1\d\.\d+ s from "
                             r"its onset\) do not cover"):
        push_plot.traces(folder)


def test_default_and_seed_pick_the_panels():
    m = push_plot.Marks("ideal", 0.0, ["waiting", "streaming", "seed-style"], "streaming",
                        "seed-style")
    assert push_plot.shown_modes(m) == ["seed-style", "streaming"]
    assert push_plot.shown_modes(m, all_modes=True) == ["seed-style", "waiting", "streaming"]
    m.default_mode = ""
    assert push_plot.shown_modes(m) == ["seed-style"]
