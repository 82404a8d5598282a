"""A loops-bench bag of known motions (poses and push marks), written without a cell."""

from __future__ import annotations

from geometry_msgs.msg import PoseStamped
from rclpy.serialization import serialize_message

from ff_tools import push_plot
from ff_tools.bag import BagWriter, qos_profile

T0_NS = 1_765_000_000_000_000_000        # a wall-clock instant [ns]
RATE_HZ = 100.0
PUSH_S, REST_S, AFTER_S = 2.0, 0.5, 1.5
SMOOTH_MM_S = 120.0                       # the default loop: a steady 120 mm/s
SMOOTH_TAIL_S = 0.005                     # ... moving on 5 ms after the release (0.6 mm)
STEP_MM, STEP_MOVE_S, STEP_CYCLE_S = 2.0, 0.02, 0.07   # seed-style: 2 mm in 20 ms of 70 ms
SEED_AFTER_STEPS = 3                      # ... and 3 more steps after the release


def smooth(t: float) -> float:
    """Travel [mm] at ``t`` s from the onset: 50 ms reaction, then 120 mm/s until release."""
    moving = min(max(t - 0.05, 0.0), PUSH_S - 0.05 + SMOOTH_TAIL_S)
    return SMOOTH_MM_S * moving


def stairs(t: float) -> float:
    """Travel [mm]: 2 mm steps, each 20 ms of motion at 100 mm/s then 50 ms stopped."""
    s = max(t - 0.05, 0.0)
    n = int(s // STEP_CYCLE_S)
    steps_in_push = int((PUSH_S - 0.05) // STEP_CYCLE_S) + 1 + SEED_AFTER_STEPS
    if n >= steps_in_push:
        return STEP_MM * steps_in_push
    return STEP_MM * n + STEP_MM * min((s - n * STEP_CYCLE_S) / STEP_MOVE_S, 1.0)


PUSHES = [("waiting", 1, smooth, 1.0), ("seed-style", 1, stairs, 1.0),
          ("streaming", 1, smooth, 1.0), ("waiting", 2, smooth, -1.0),
          ("seed-style", 2, stairs, -1.0)]


def pose(stamp_ns: int, x_m: float) -> bytes:
    msg = PoseStamped()
    msg.header.frame_id = "base_link"
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.pose.position.x, msg.pose.position.z = x_m, 0.5
    msg.pose.orientation.w = 1.0
    return serialize_message(msg)


def write_bench_bag(folder, pushes=PUSHES, default="waiting"):
    """A bag as the bench records it: poses of the known motions and their marks."""
    writer = BagWriter(folder)
    writer.add_topic("/flange_pose", "geometry_msgs/msg/PoseStamped", [qos_profile()])
    marks = push_plot.Marks("d71_conservative", 0.05, ["waiting", "streaming", "seed-style"],
                            default, "seed-style")
    period_ns = int(1e9 / RATE_HZ)
    span_s = REST_S + PUSH_S + AFTER_S
    x, stamp = 0.3, T0_NS
    for mode, run, motion, sign in pushes:
        start = stamp
        onset, release = start + int(REST_S * 1e9), start + int((REST_S + PUSH_S) * 1e9)
        end = start + int(span_s * 1e9)
        base = x
        while stamp < end:
            t = (stamp - onset) * 1e-9
            x = base + sign * motion(t) * 1e-3
            # Delivery order is not stamp order: the reader sorts by header stamp.
            writer.write("/flange_pose", pose(stamp, x), stamp + (7_000_000 if stamp % 3 else 0))
            stamp += period_ns
        marks.pushes.append(push_plot.Push(mode, run, 20.0, start, onset, release, end))
    writer.close()
    push_plot.write_marks(folder, marks)
    return marks
