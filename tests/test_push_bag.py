"""The loops bench's bag path end to end: the cell's recorder (a process) records a DDS
publisher's known flange motion and operator pushes; ff_tools.push_plot reads the bag back,
finds the pushes by their marks and gets the speed of the motion that was published."""

from __future__ import annotations

import signal
import sys
import time

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader

from ff_tools import push_plot
from ff_tools.bag import BagReader
from support import wait_until

pytestmark = pytest.mark.integration

RATE_HZ = 100.0
PUSH_N = 20.0
SPEED_MM_S = 100.0           # the default loop: 5 mm/s per N, the target
STEP_MM, STEP_S = 2.0, 0.07  # the seed-style loop: a 2 mm step every 70 ms, 20 ms of motion
PUSH_S, REST_S = 1.6, 0.2


def travel_mm(mode: str, t: float) -> float:
    """Travel [mm] ``t`` s after the onset (clipped to the push)."""
    t = min(max(t, 0.0), PUSH_S)
    if mode == "waiting":
        return SPEED_MM_S * t
    n, frac = divmod(t, STEP_S)
    return STEP_MM * (n + min(frac / 0.02, 1.0))


def test_the_recorders_bag_gives_the_published_motions_speed(processes, rclpy_context,
                                                             tmp_path):
    bag = tmp_path / "loops_ideal"
    recorder = processes([sys.executable, "-m", "ff_tools.recorder", str(bag),
                          "--include-hidden-topics", *push_plot.BAG_TOPICS], name="recorder")
    assert recorder.wait_for_output("recorder ready", 30), recorder.output()
    node = rclpy.create_node("push_publisher", context=rclpy_context)
    try:
        poses = node.create_publisher(PoseStamped, "/flange_pose", 10)
        push = node.create_publisher(
            WrenchStamped, "/sim_cell/apply_wrench",
            QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        assert wait_until(lambda: poses.get_subscription_count() >= 1
                          and push.get_subscription_count() >= 1, 20.0), recorder.output()
        marks = push_plot.Marks("ideal", 0.0, ["waiting", "seed-style"], "waiting",
                                "seed-style")
        x = 0.4
        for run, mode in enumerate(("waiting", "seed-style"), 1):
            start = time.time_ns()
            onset, release = start + int(REST_S * 1e9), start + int((REST_S + PUSH_S) * 1e9)
            end = release + int(REST_S * 1e9)
            base, sent_push, sent_release = x, False, False
            while (now := time.time_ns()) < end:
                # A pose stamped at the very onset and release, so the travel after the
                # release is measured from where the motion stopped.
                if now >= onset and not sent_push:
                    push.publish(WrenchStamped(header=_header(now)))
                    poses.publish(_pose(onset, base))
                    sent_push = True
                if now >= release and not sent_release:
                    push.publish(WrenchStamped(header=_header(now)))
                    poses.publish(_pose(release, base + travel_mm(mode, PUSH_S) * 1e-3))
                    sent_release = True
                # The pose is the motion at its own stamp: the speed is exact whatever the
                # publisher's jitter.
                x = base + travel_mm(mode, (now - onset) * 1e-9) * 1e-3
                poses.publish(_pose(now, x))
                time.sleep(1.0 / RATE_HZ)
            marks.pushes.append(push_plot.Push(mode, run, PUSH_N, start, onset, release, end))
        time.sleep(0.3)
        recorder.signal(signal.SIGINT)
        assert recorder.proc.wait(20) == 0, recorder.output()
    finally:
        node.destroy_node()
    push_plot.write_marks(bag, marks)

    counts = BagReader(bag).counts()
    with Reader(bag) as reader:            # an outside reader: the marks file is no bag file
        assert {c.topic: c.msgcount for c in reader.connections} == counts
    assert counts["/sim_cell/apply_wrench"] == 4, recorder.output()
    assert counts["/flange_pose"] > 2 * (2 * REST_S + PUSH_S) * RATE_HZ * 0.5
    _, by_mode = push_plot.traces(bag)
    (smooth,), (seed,) = by_mode["waiting"], by_mode["seed-style"]
    assert smooth.admittance == pytest.approx(SPEED_MM_S / PUSH_N, rel=0.02)
    assert smooth.stepping == 0.0 and smooth.release_mm < 0.05
    assert np.max(smooth.mm_s[smooth.t < -0.02]) < 1.0          # at rest before the onset
    assert seed.admittance == pytest.approx(STEP_MM / STEP_S / PUSH_N, rel=0.1)
    # Stopped 50 ms of every 70 ms: 71 % of the 10 ms intervals at most; poses ~10 ms apart
    # spread each 20 ms step over up to 2 more intervals (as the D71's 100 Hz states do).
    assert 25.0 < seed.stepping <= 5 / 7 * 100 + 1.0

    import matplotlib.pyplot as plt

    fig = push_plot.figure(bag)
    try:
        titles = [ax.get_title(loc="left") for ax in fig.axes]
        assert titles[0].startswith("seed-style (the seed's loop): stepping ")
        assert titles[1].startswith("waiting (default): stepping 0 %, admittance ")
        assert "timing profile ideal" in fig._suptitle.get_text()
    finally:
        plt.close(fig)


def _pose(stamp_ns: int, x_m: float) -> PoseStamped:
    msg = PoseStamped(header=_header(stamp_ns))
    msg.pose.position.x, msg.pose.position.z = x_m, 0.5
    return msg


def _header(stamp_ns: int):
    from std_msgs.msg import Header

    h = Header(frame_id="base_link")
    h.stamp.sec, h.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    return h
