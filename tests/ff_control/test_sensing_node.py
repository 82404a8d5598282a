"""The sensing node over real DDS: raw CDR in, packed CDR out, no default QoS-event handlers."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.event_handler import EventHandler
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from ff_control.euler import rotation_angle
from ff_control.events import drop_default_handlers
from ff_control.kinematics import JOINT_NAMES
from ff_control.node import ControlNode
from ff_control.sensing import SENSOR_QOS, Pipeline, SensingNode
from ff_interfaces.msg import JointMoments

JOINTS = np.radians([10.0, 20.0, -80.0, 5.0, -70.0, 15.0])
WRENCH = (3.5, -12.25, 41.0, 0.125, -0.5, 0.75)          # N, N·m in ft_sensor


def _collect(node, msg_type, topic, into, lock):
    def keep(msg) -> None:
        with lock:
            into.append(msg)
    return node.create_subscription(msg_type, topic, keep, 10)


@pytest.fixture
def nodes(rclpy_context, ros_domain_id):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    control = ControlNode(context=rclpy_context)
    sensing = SensingNode(control.config, control.pipeline, control.averager, control.runner,
                          context=rclpy_context)
    control.attach(sensing)
    feeder = rclpy.create_node("sensing_feeder", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    for node in (control, sensing, feeder):
        executor.add_node(node)
    try:
        yield control, sensing, feeder, executor
    finally:
        executor.shutdown()
        for node in (sensing, control, feeder):
            node.destroy_node()     # destroys the pubs/subs whose handlers were dropped


def _spin_until(executor, done, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not done():
        executor.spin_once(timeout_sec=0.02)
    return done()


def test_a_sample_is_taken_raw_and_published_packed(nodes):
    control, sensing, feeder, executor = nodes
    lock = threading.Lock()
    comp, base, moments = [], [], []
    _collect(feeder, WrenchStamped, "/ff_control/wrench_compensated", comp, lock)
    _collect(feeder, WrenchStamped, "/ff_control/wrench_base", base, lock)
    _collect(feeder, JointMoments, "/ff_control/reduced_moments", moments, lock)
    jpub = feeder.create_publisher(JointState, "/joint_states", SENSOR_QOS)
    wpub = feeder.create_publisher(WrenchStamped, control.config.wrench_topic, SENSOR_QOS)
    joints = JointState(name=list(JOINT_NAMES), position=JOINTS.tolist())
    msg = WrenchStamped()
    msg.header.frame_id = "ft_sensor"
    f, t = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z, t.x, t.y, t.z = WRENCH
    stamps: list[int] = []

    def received() -> bool:
        jpub.publish(joints)
        if sensing.joints is not None:
            stamp_ns = time.time_ns()
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
            stamps.append(stamp_ns)
            wpub.publish(msg)
        with lock:
            return min(len(comp), len(base), len(moments)) >= 3

    assert _spin_until(executor, received), "no compensated sample came back"
    # The same compensation, computed here from the typed values.
    expected = Pipeline.build(control.config).compensator
    expected.set_joints(JOINTS)
    want = expected.process(WRENCH)
    assert control.averager.last_stamp_ns in stamps
    with lock:
        for out, frame, values in ((comp, "ft_sensor", want.wrench_in_sensor),
                                   (base, "base_link", want.wrench_in_base)):
            for m in out:
                assert m.header.frame_id == frame
                w = m.wrench
                got = [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z]
                np.testing.assert_allclose(got, values, rtol=0, atol=1e-12)
                assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec in stamps
        for m in moments:
            np.testing.assert_allclose(m.moments, want.reduced_moments, rtol=0, atol=1e-12)
            assert m.projection == sensing.pipeline.projection
            assert m.header.frame_id == "base_link"


def test_bytes_that_are_not_a_wrench_are_dropped(nodes):
    control, sensing, feeder, executor = nodes
    jpub = feeder.create_publisher(JointState, "/joint_states", SENSOR_QOS)
    wpub = feeder.create_publisher(WrenchStamped, control.config.wrench_topic, SENSOR_QOS)
    joints = JointState(name=list(JOINT_NAMES), position=JOINTS.tolist())
    assert _spin_until(executor, lambda: jpub.publish(joints) or sensing.joints is not None)
    for _ in range(20):
        wpub.publish(b"\x00\x01\x00\x00" + bytes(9))       # a truncated message
        executor.spin_once(timeout_sec=0.02)
    assert control.averager.samples == 0
    good = WrenchStamped()
    good.header.stamp.sec = 1
    assert _spin_until(executor, lambda: wpub.publish(good) or control.averager.samples > 0)


def test_the_flange_pose_is_taken_raw_and_checked_against_the_joints_at_rest(nodes):
    """/flange_pose is read from its CDR bytes: the rotation of its quaternion, and at rest
    its difference from the joints' kinematics; bytes that are no pose are dropped."""
    control, sensing, feeder, executor = nodes
    assert [s.raw for s in sensing.subscriptions if s.topic_name == "/flange_pose"] == [True]
    jpub = feeder.create_publisher(JointState, "/joint_states", SENSOR_QOS)
    ppub = feeder.create_publisher(PoseStamped, "/flange_pose", SENSOR_QOS)
    joints = JointState(name=list(JOINT_NAMES), position=JOINTS.tolist())
    assert _spin_until(executor, lambda: jpub.publish(joints) or sensing.joints is not None)
    model = sensing.pipeline.check_kinematics.copy().forward(JOINTS)
    offset = np.array([0.001, -0.002, 0.0005])          # the controller's pose 2.3 mm away
    turn = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(0.02), -math.sin(0.02)],
                     [0.0, math.sin(0.02), math.cos(0.02)]])     # turned 0.02 rad about x
    rotation = model.rotation @ turn
    msg = PoseStamped()
    msg.header.frame_id = "base_link"
    p, o = msg.pose.position, msg.pose.orientation
    p.x, p.y, p.z = (model.translation + offset).tolist()
    o.x, o.y, o.z, o.w = _quaternion(rotation)
    for _ in range(20):
        ppub.publish(b"\x00\x01\x00\x00" + bytes(9))      # a truncated message
        executor.spin_once(timeout_sec=0.02)
    assert sensing.flange_rotation is None and math.isnan(sensing.pose_error[0])
    assert _spin_until(executor, lambda: ppub.publish(msg) or sensing.flange_rotation is not None)
    np.testing.assert_allclose(sensing.flange_rotation, rotation, rtol=0, atol=1e-12)
    dist, angle = sensing.pose_error
    assert dist == pytest.approx(float(np.linalg.norm(offset)), abs=1e-12)
    assert angle == pytest.approx(0.02, abs=1e-9)
    assert angle == pytest.approx(rotation_angle(model.rotation, rotation), abs=1e-12)


def _quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (trace > 0 here)."""
    w = math.sqrt(1.0 + float(np.trace(rotation))) / 2.0
    return ((rotation[2, 1] - rotation[1, 2]) / (4 * w),
            (rotation[0, 2] - rotation[2, 0]) / (4 * w),
            (rotation[1, 0] - rotation[0, 1]) / (4 * w), w)


def test_only_the_wrench_subscription_keeps_a_qos_event_handler(nodes):
    control, sensing, _feeder, _executor = nodes
    assert not [w for w in control.waitables if isinstance(w, EventHandler)]
    kept = [w for w in sensing.waitables if isinstance(w, EventHandler)]
    assert len(kept) == 1
    assert list(sensing._wrench_sub.event_handlers) == kept


def test_drop_default_handlers_keeps_what_is_asked(rclpy_context):
    import rclpy

    node = rclpy.create_node("drop_handlers_check", context=rclpy_context)
    try:
        pub = node.create_publisher(WrenchStamped, "/drop_check", 10)
        sub = node.create_subscription(WrenchStamped, "/drop_check", lambda _m: None, 10)
        kept = len(sub.event_handlers)
        assert kept and pub.event_handlers
        removed = drop_default_handlers(node, keep=(sub,))
        assert removed >= 2      # the publisher's and /parameter_events'
        assert [w for w in node.waitables if isinstance(w, EventHandler)] == \
            list(sub.event_handlers)
        assert node.destroy_publisher(pub) and node.destroy_subscription(sub)
    finally:
        node.destroy_node()


def test_at_rest_repeated_joints_and_pose_reuse_the_last_update_with_the_same_values(nodes):
    """At rest the bridge repeats the same joints and flange pose at 100 Hz: the compensator
    is updated, and the pose checked, only when they change; the compensated sample and the
    pose difference are those of a fresh update, and after a diagnostics read
    (take_pose_error_max) the repeated pose still reports its difference."""
    control, sensing, feeder, executor = nodes
    compensator, check = sensing.pipeline.compensator, sensing.pipeline.check_kinematics
    updates, checks = [], []
    set_joints, forward = compensator.set_joints, check.forward
    compensator.set_joints = lambda *a: updates.append(a[0].copy()) or set_joints(*a)
    check.forward = lambda q: checks.append(q.copy()) or forward(q)
    reference = Pipeline.build(control.config).compensator

    def sample() -> np.ndarray:
        s = compensator.process(np.array(WRENCH))
        return np.concatenate((s.wrench_in_sensor, s.wrench_in_base, s.reduced_moments))

    def expected(joints: np.ndarray) -> np.ndarray:
        reference.set_joints(joints)
        s = reference.process(np.array(WRENCH))
        return np.concatenate((s.wrench_in_sensor, s.wrench_in_base, s.reduced_moments))

    moved = JOINTS + np.radians([0.0, 0.5, 0.0, 0.0, -0.25, 0.0])
    model = check.copy().forward(JOINTS)
    pose = PoseStamped()
    p, o = pose.pose.position, pose.pose.orientation
    p.x, p.y, p.z = (model.translation + [0.002, 0.0, 0.0]).tolist()
    o.x, o.y, o.z, o.w = _quaternion(model.rotation)
    raw = serialize_message(pose)
    for joints, calls in ((JOINTS, 1), (JOINTS, 1), (JOINTS, 1), (moved, 2), (moved, 2),
                          (JOINTS, 3)):
        sensing._on_joints(serialize_message(JointState(name=list(JOINT_NAMES),
                                                        position=joints.tolist())))
        assert len(updates) == calls
        np.testing.assert_array_equal(updates[-1], joints)
        np.testing.assert_array_equal(sample(), expected(joints))    # bit for bit
    for _ in range(3):
        sensing._on_flange_pose(raw)
        assert len(checks) == 1
        assert sensing.pose_error[0] == pytest.approx(0.002, abs=1e-12)
        assert sensing.take_pose_error_max() == sensing.pose_error      # each read, again
    first = sensing.pose_error
    sensing._on_joints(serialize_message(JointState(name=list(JOINT_NAMES),
                                                    position=moved.tolist())))
    sensing._on_flange_pose(raw)
    assert len(checks) == 2 and sensing.pose_error != first
    sensing.moving = True           # moving: never compared (different packets)
    sensing._on_flange_pose(raw)
    assert len(checks) == 2
