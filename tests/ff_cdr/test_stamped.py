"""ff_cdr's packers and readers against ROS 2's serializer, rosbags' and a real DDS hop."""

from __future__ import annotations

import struct
import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message

from ff_cdr import CdrError, JointMomentsPacker, WrenchStampedPacker, WrenchStampedReader
from ff_interfaces.msg import JointMoments

FRAMES = ["", "a", "ft_sensor", "tool0", "abcdefgh", "x" * 17, "capteur_é"]  # every padding


def wrench_message(frame: str, stamp_ns: int, wrench) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    f, t = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z, t.x, t.y, t.z = wrench
    return msg


def moments_message(frame: str, stamp_ns: int, moments, projection: int) -> JointMoments:
    msg = JointMoments()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.moments = list(moments)
    msg.projection = projection
    return msg


def cases(seed: int = 7, n: int = 40):
    rng = np.random.default_rng(seed)
    for i in range(n):
        frame = FRAMES[i % len(FRAMES)]
        stamp = int(rng.integers(0, 2 ** 31 - 1)) * 1_000_000_000 + int(rng.integers(0, 10 ** 9))
        values = (rng.normal(size=6) * 10.0 ** rng.integers(-6, 4)).tolist()
        yield frame, stamp, values


def padding_offsets(frame: str) -> set[int]:
    name = len(frame.encode()) + 1
    start = 4 + 12 + name
    return set(range(start, start + (-(12 + name) % 8)))


def assert_same_bytes(ours: bytes, ros: bytes, frame: str) -> None:
    assert len(ours) == len(ros), frame
    # Fast CDR leaves its alignment padding uninitialised: compare everything else.
    pad = padding_offsets(frame)
    assert bytes(b for i, b in enumerate(ours) if i not in pad) == \
        bytes(b for i, b in enumerate(ros) if i not in pad), frame
    assert all(ours[i] == 0 for i in pad)


def test_wrench_bytes_are_ros2s_serialization():
    for frame, stamp, wrench in cases():
        assert_same_bytes(WrenchStampedPacker(frame).pack(stamp, wrench),
                          serialize_message(wrench_message(frame, stamp, wrench)), frame)


def test_joint_moments_bytes_are_ros2s_serialization():
    for i, (frame, stamp, moments) in enumerate(cases(seed=5)):
        projection = (JointMoments.PROJECTION_SEED, JointMoments.PROJECTION_JACOBIAN)[i % 2]
        assert_same_bytes(JointMomentsPacker(frame).pack(stamp, moments, projection),
                          serialize_message(moments_message(frame, stamp, moments, projection)),
                          frame)


def test_ros2_decodes_what_we_pack():
    for i, (frame, stamp, values) in enumerate(cases(seed=11)):
        msg = deserialize_message(WrenchStampedPacker(frame).pack(stamp, values), WrenchStamped)
        assert msg == wrench_message(frame, stamp, values)
        msg = deserialize_message(JointMomentsPacker(frame).pack(stamp, values, i % 2),
                                  JointMoments)
        assert msg == moments_message(frame, stamp, values, i % 2)


def test_rosbags_decodes_what_we_pack():
    # An implementation of CDR that is not ROS 2's C++ typesupport.
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    for frame, stamp, wrench in cases(seed=13):
        msg = store.deserialize_cdr(WrenchStampedPacker(frame).pack(stamp, wrench),
                                    "geometry_msgs/msg/WrenchStamped")
        assert msg.header.frame_id == frame
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == stamp
        w = msg.wrench
        assert [w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z] == wrench


def test_reader_reads_ros2s_serialization():
    reader = WrenchStampedReader()
    for frame, stamp, wrench in cases(seed=19):
        assert reader.read(serialize_message(wrench_message(frame, stamp, wrench))) == \
            (stamp, tuple(wrench))


def test_reader_reads_big_endian_cdr():
    # rosbags writes big-endian CDR too: a publisher on a big-endian machine sends that.
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    reader = WrenchStampedReader()
    for frame, stamp, wrench in cases(seed=23, n=14):
        ours = WrenchStampedPacker(frame).pack(stamp, wrench)
        msg = store.deserialize_cdr(ours, "geometry_msgs/msg/WrenchStamped")
        big = store.serialize_cdr(msg, "geometry_msgs/msg/WrenchStamped", little_endian=False)
        assert big[:2] == b"\x00\x00"
        assert reader.read(big) == (stamp, tuple(wrench))


def test_reader_refuses_what_is_not_a_wrench():
    reader = WrenchStampedReader()
    good = WrenchStampedPacker("ft_sensor").pack(1_000_000_123, [1.0] * 6)
    for bad, why in ((good[:10], "shorter than a header"),
                     (good[:-1], "needs"),
                     (b"\x00\x07" + good[2:], "not plain CDR"),
                     (good[:12] + struct.pack("<I", 10 ** 6) + good[16:], "frame id length"),
                     (good[:12] + struct.pack("<I", 0) + good[16:], "frame id length")):
        with pytest.raises(CdrError, match=why):
            reader.read(bad)


def test_bad_input_is_refused():
    with pytest.raises(CdrError, match="NUL"):
        WrenchStampedPacker("ft\x00sensor")
    packer = WrenchStampedPacker("ft_sensor")
    with pytest.raises(CdrError, match="outside builtin_interfaces/Time"):
        packer.pack(2 ** 31 * 1_000_000_000, [0.0] * 6)
    with pytest.raises(CdrError, match="outside builtin_interfaces/Time"):
        packer.pack(-(2 ** 31 + 1) * 1_000_000_000, [0.0] * 6)
    with pytest.raises(CdrError, match="six numbers"):
        packer.pack(0, [0.0] * 5)
    with pytest.raises(CdrError, match="do not fit"):
        packer.pack(0, ["1"] * 6)
    moments = JointMomentsPacker("base_link")
    with pytest.raises(CdrError, match="six numbers"):
        moments.pack(0, [0.0] * 7, 0)
    with pytest.raises(CdrError, match="do not fit"):
        moments.pack(0, [0.0] * 6, 256)


def test_packed_bytes_cross_dds_to_typed_and_raw_subscribers(rclpy_context, ros_domain_id):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    node = rclpy.create_node("ff_cdr_check", context=rclpy_context)
    executor = SingleThreadedExecutor(context=rclpy_context)
    typed: list[WrenchStamped] = []
    raw: list[bytes] = []
    moments: list[JointMoments] = []
    lock = threading.Lock()

    def keep(into):
        def on_msg(msg) -> None:
            with lock:
                into.append(msg)
        return on_msg

    try:
        pub = node.create_publisher(WrenchStamped, "/ff_cdr_check", 10)
        mpub = node.create_publisher(JointMoments, "/ff_cdr_check_moments", 10)
        node.create_subscription(WrenchStamped, "/ff_cdr_check", keep(typed), 10)
        node.create_subscription(WrenchStamped, "/ff_cdr_check", keep(raw), 10, raw=True)
        node.create_subscription(JointMoments, "/ff_cdr_check_moments", keep(moments), 10)
        executor.add_node(node)
        packer, mpacker = WrenchStampedPacker("ft_sensor"), JointMomentsPacker("base_link")
        sent = list(cases(seed=17, n=5))
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            for _frame, stamp, values in sent:
                pub.publish(packer.pack(stamp, values))
                mpub.publish(mpacker.pack(stamp, values, JointMoments.PROJECTION_JACOBIAN))
            for _ in range(10):
                executor.spin_once(timeout_sec=0.05)
            with lock:
                if min(len(typed), len(raw), len(moments)) >= len(sent):
                    break
        want = {(s, tuple(v)) for _f, s, v in sent}
        with lock:
            assert typed and raw and moments, "nothing arrived"
            for msg in typed:
                st, w = msg.header.stamp, msg.wrench
                key = (st.sec * 1_000_000_000 + st.nanosec,
                       (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z))
                assert key in want and msg.header.frame_id == "ft_sensor"
            reader = WrenchStampedReader()
            assert all(reader.read(data) in want for data in raw)
            for msg in moments:
                st = msg.header.stamp
                assert (st.sec * 1_000_000_000 + st.nanosec, tuple(msg.moments)) in want
                assert msg.projection == JointMoments.PROJECTION_JACOBIAN
                assert msg.header.frame_id == "base_link"
    finally:
        executor.shutdown()
        node.destroy_node()
