"""ff_cdr.JointStateReader against ROS 2's serializer and rosbags' big-endian CDR."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from ff_cdr import CdrError, JointStateReader

JOINTS = [f"joint_{i}" for i in range(1, 7)]
FRAMES = ["", "a", "base", "base_link", "abcdefg", "capteur_é"]    # every alignment


def joint_state(frame: str, stamp_ns: int, names, position, velocity=(), effort=()):
    msg = JointState()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
    msg.name = list(names)
    msg.position, msg.velocity, msg.effort = list(position), list(velocity), list(effort)
    return msg


def cases(seed: int, n: int = 60):
    rng = np.random.default_rng(seed)
    for i in range(n):
        names = list(JOINTS)
        if i % 3 == 1:
            names = [names[k] for k in rng.permutation(6)]
        if i % 5 == 2:
            names = names + ["gripper_finger_joint"[: int(rng.integers(1, 21))]]
        if i % 7 == 3:
            names = names[: int(rng.integers(0, 6))]
        count = len(names) if i % 4 else int(rng.integers(0, 9))   # positions may differ
        position = (rng.normal(size=count) * 10.0 ** rng.integers(-6, 3)).tolist()
        velocity = rng.normal(size=len(names)).tolist() if i % 2 else []
        effort = rng.normal(size=int(rng.integers(0, 4))).tolist()
        stamp = int(rng.integers(0, 2 ** 31 - 1)) * 1_000_000_000 + int(rng.integers(0, 10 ** 9))
        yield FRAMES[i % len(FRAMES)], stamp, names, position, velocity, effort


def test_reads_ros2s_serialization_names_positions_and_stamp():
    reader = JointStateReader()
    for frame, stamp, names, position, velocity, effort in cases(seed=41):
        data = serialize_message(joint_state(frame, stamp, names, position, velocity, effort))
        for _ in range(2):              # parsed, then the same names from the cache
            assert reader.read(data) == (stamp, tuple(names), tuple(position))


def test_other_names_at_the_same_place_are_parsed_again_not_taken_from_the_cache():
    reader = JointStateReader()
    first = serialize_message(joint_state("base", 5, JOINTS, range(6)))
    swapped = JOINTS[:4] + [JOINTS[5], JOINTS[4]]     # same lengths, same place
    second = serialize_message(joint_state("base", 6, swapped, range(6, 12)))
    assert reader.read(first)[1] == tuple(JOINTS)
    assert reader.read(second) == (6, tuple(swapped), tuple(float(v) for v in range(6, 12)))
    assert reader.read(first)[1] == tuple(JOINTS)


def test_reads_big_endian_cdr():
    # rosbags writes big-endian CDR too: a publisher on a big-endian machine sends that.
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    reader = JointStateReader()
    types = store.types
    for frame, stamp, names, position, velocity, effort in cases(seed=43, n=24):
        sec, nanosec = divmod(stamp, 1_000_000_000)
        header = types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
            frame_id=frame)
        msg = types["sensor_msgs/msg/JointState"](
            header=header, name=list(names), position=np.array(position, dtype=float),
            velocity=np.array(velocity, dtype=float), effort=np.array(effort, dtype=float))
        big = store.serialize_cdr(msg, "sensor_msgs/msg/JointState", little_endian=False)
        assert big[:2] == b"\x00\x00"
        assert reader.read(big) == (stamp, tuple(names), tuple(position))


def test_what_is_not_a_joint_state_is_refused_with_why():
    good = serialize_message(joint_state("base", 1_000_000_123, JOINTS, [0.5] * 6))
    names_at = 16 + 8           # "base" + NUL, aligned: the names' count
    bad_cases = (
        (good[:10], "shorter than a header"),
        (b"\x00\x07" + good[2:], "not plain CDR"),
        (good[:12] + struct.pack("<I", 10 ** 6) + good[16:], "frame id length"),
        (good[:12] + struct.pack("<I", 0) + good[16:], "frame id length"),
        (good[:names_at] + struct.pack("<I", 10 ** 6) + good[names_at + 4:], "do not fit"),
        (good[:names_at + 4] + struct.pack("<I", 10 ** 6) + good[names_at + 8:],
         "joint name length"),
        (good[:names_at + 4] + struct.pack("<I", 0) + good[names_at + 8:], "joint name length"),
        (good[:names_at + 8 + 7] + b"x" + good[names_at + 16:], "joint name length"),  # NUL
        (good[:names_at + 8] + b"\xff" + good[names_at + 9:], "not UTF-8"),
        (good[:78], "length is missing"),
        (good[:-60], "positions do not fit"),
    )
    for bad, why in bad_cases:
        with pytest.raises(CdrError, match=why):
            JointStateReader().read(bad)
    reader = JointStateReader()
    reader.read(good)                   # the names cached: a truncated copy still refused
    with pytest.raises(CdrError, match="positions do not fit"):
        reader.read(good[:-60])
