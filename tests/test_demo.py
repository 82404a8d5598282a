"""The main job end to end: scripts/demo.py on the simulated cell, its bag, plots and replay."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader

from support import ROOT

pytestmark = [pytest.mark.integration, pytest.mark.slow]

#: Topics the experiment must have recorded, each with at least one message.
EXPECTED = {"/joint_states", "/flange_pose", "/kawasaki/status", "/netft/wrench",
            "/ff_control/wrench_compensated", "/ff_control/wrench_base",
            "/ff_control/reduced_moments", "/force_feedback/_action/status",
            "/force_feedback/_action/feedback", "/sim_cell/apply_wrench", "/diagnostics"}
FIGURES = {"axis_X.png", "axis_Y.png", "axis_Z.png", "joint_JT4.png", "joint_JT5.png",
           "joint_JT6.png"}


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "run"
    started = time.monotonic()
    proc = subprocess.run([sys.executable, str(ROOT / "scripts/demo.py"), "--out", str(out)],
                          cwd=ROOT, capture_output=True, text=True, timeout=280)
    return out, proc, time.monotonic() - started


def test_demo_passes_every_step_and_says_where_its_results_are(demo_run):
    out, proc, seconds = demo_run
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ok"] and all(step["ok"] for step in summary["steps"])
    # Issue 16: the demo runs on the conservative controller timing and says so.
    assert summary["timing_profile"] == "d71_conservative"
    assert "controller timing profile d71_conservative" in proc.stdout
    assert [s["name"].split(",")[0] for s in summary["steps"]] == [
        "bringup with recording", "bias", "hand guiding", "orientation mode",
        "contact with set point fz=-10 N", "stop", "shut down", "plots and metrics"]
    assert f"bag:     {out / 'bag'}" in proc.stdout
    assert f"figures: {out / 'plots'}" in proc.stdout
    print(f"demo took {seconds:.0f} s, bag {summary['bag_bytes'] / 1e6:.1f} MB")


def test_demo_bag_is_read_by_rosbags_with_the_expected_topics_and_counts(demo_run):
    out, proc, _ = demo_run
    summary = json.loads((out / "summary.json").read_text())
    with Reader(out / "bag") as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        # The index counts agree with the messages actually stored.
        stored = {}
        for conn, _, _ in reader.messages():
            stored[conn.topic] = stored.get(conn.topic, 0) + 1
    missing = EXPECTED - {t for t, n in counts.items() if n > 0}
    assert not missing, f"no messages on {sorted(missing)}; counts {counts}"
    assert stored == {t: n for t, n in counts.items() if n > 0}
    assert counts == summary["message_counts"]
    # The demo's operator: a zero wrench to prime the push channel, push and release in two
    # steps, one more release when stopping.
    assert counts["/sim_cell/apply_wrench"] == 6
    # Three goals: position, orientation, contact; each goes executing and then ends.
    assert counts["/force_feedback/_action/status"] >= 6
    # The state stream ran the whole time (100 Hz nominal; the machine may be loaded).
    assert counts["/joint_states"] > 10 * summary["steps"][2]["seconds"]


def test_demo_plots_exist_and_are_not_blank(demo_run):
    import matplotlib.image as mpimg

    out, _, _ = demo_run
    plots = out / "plots"
    assert {p.name for p in plots.glob("*.png")} >= FIGURES
    for name in sorted(FIGURES):
        pixels = mpimg.imread(plots / name)[..., :3]
        assert pixels.shape[0] > 300 and pixels.shape[1] > 500, name
        assert float(pixels.var()) > 0.005, f"{name} looks blank"
        # Lines in colour, not only black axes on white.
        colourful = np.abs(pixels[..., 0] - pixels[..., 2]) > 0.3
        assert colourful.sum() > 500, f"{name} has no plotted data"
    metrics = json.loads((plots / "metrics.json").read_text())
    fz = [r for r in metrics if r["goal"] == 3 and r["channel"] == "Fz"]
    assert fz and fz[0]["settled"] and abs(fz[0]["steady_state_error"]) < 2.0
    assert (plots / "metrics.csv").read_text().startswith("goal,mode,outcome")


def test_replay_of_the_demo_bag_republishes_the_same_message_count(demo_run, processes,
                                                                   rclpy_context):
    out, _, _ = demo_run
    topic = "/flange_pose"
    with Reader(out / "bag") as reader:
        recorded = next(c.msgcount for c in reader.connections if c.topic == topic)
    node = rclpy.create_node("replay_counter", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    executor.add_node(node)
    received = []
    node.create_subscription(PoseStamped, topic, received.append,
                             QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE))
    try:
        replay = processes([sys.executable, str(ROOT / "scripts/replay.py"), str(out / "bag"),
                            "--topics", topic, "--rate", "5", "--wait-subscribers", "1"],
                           name="replay")
        deadline = time.monotonic() + 90
        while replay.alive() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.01)
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
        assert replay.proc.returncode == 0, replay.output()
        assert len(received) == recorded, replay.output()
    finally:
        executor.shutdown()
        node.destroy_node()
