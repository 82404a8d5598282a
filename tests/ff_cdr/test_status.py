"""ff_cdr.ControllerStatusReader against ROS 2's serializer and rosbags' big-endian CDR."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import serialize_message

from ff_cdr import CdrError, ControllerStatusFields, ControllerStatusReader
from ff_interfaces.msg import ControllerStatus

MSG_FILE = Path(__file__).resolve().parents[2] / "ff_interfaces" / "msg" / "ControllerStatus.msg"
FRAMES = ["", "a", "d71", "base_link", "abcdefg", "contrôleur"]      # every alignment
TEXTS = ["", "connected", "controller lost: no state packet for 0.50 s", "connecting to é"]


def cases(seed: int, n: int = 48):
    rng = np.random.default_rng(seed)
    for i in range(n):
        flags = [bool(b) for b in rng.integers(0, 2, size=6)]
        stamp = int(rng.integers(0, 2 ** 31 - 1)) * 1_000_000_000 + int(rng.integers(0, 10 ** 9))
        yield FRAMES[i % len(FRAMES)], ControllerStatusFields(
            stamp, flags[0], int(rng.integers(0, 2 ** 32)), *flags[1:],
            int(rng.integers(0, 2 ** 32)), float(rng.normal() * 10.0 ** rng.integers(-6, 3)),
            int(rng.integers(0, 2 ** 32)), TEXTS[i % len(TEXTS)] * int(rng.integers(1, 3)))


def message(frame: str, fields: ControllerStatusFields) -> ControllerStatus:
    msg = ControllerStatus()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(fields.stamp_ns, 1_000_000_000)
    for name in ControllerStatusFields._fields[1:]:
        setattr(msg, name, getattr(fields, name))
    return msg


def test_reads_ros2s_serialization_every_field():
    reader = ControllerStatusReader()
    for frame, fields in cases(seed=51):
        assert reader.read(serialize_message(message(frame, fields))) == fields


def test_reads_big_endian_cdr():
    # rosbags writes big-endian CDR too (and is not ROS 2's typesupport).
    from rosbags.typesys import Stores, get_typestore
    from rosbags.typesys.msg import get_types_from_msg

    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg(MSG_FILE.read_text(), "ff_interfaces/msg/ControllerStatus"))
    types = store.types
    reader = ControllerStatusReader()
    for frame, fields in cases(seed=53, n=18):
        sec, nanosec = divmod(fields.stamp_ns, 1_000_000_000)
        header = types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
            frame_id=frame)
        msg = types["ff_interfaces/msg/ControllerStatus"](
            header=header, **{name: getattr(fields, name)
                              for name in ControllerStatusFields._fields[1:]})
        big = store.serialize_cdr(msg, "ff_interfaces/msg/ControllerStatus",
                                  little_endian=False)
        assert big[:2] == b"\x00\x00"
        assert reader.read(big) == fields


def test_what_is_not_a_status_is_refused_with_why():
    fields = ControllerStatusFields(5, True, 3, True, False, False, False, True, 7, 0.002, 1,
                                    "connected")
    good = serialize_message(message("d71", fields))
    message_at = len(good) - 4 - len("connected") - 1
    bad_cases = (
        (good[:10], "shorter than a header"),
        (b"\x00\x07" + good[2:], "not plain CDR"),
        (good[:12] + struct.pack("<I", 10 ** 6) + good[16:], "frame id length"),
        (good[:12] + struct.pack("<I", 0) + good[16:], "frame id length"),
        (good[:message_at], "the fields need"),
        (good[:message_at] + struct.pack("<I", 99) + good[message_at + 4:], "message length"),
        (good[:message_at] + struct.pack("<I", 0) + good[message_at + 4:], "message length"),
        (good[:-1] + b"x", "message length"),                  # no NUL
        (good[:message_at + 4] + b"\xff" + good[message_at + 5:], "not UTF-8"),
    )
    for bad, why in bad_cases:
        with pytest.raises(CdrError, match=why):
            ControllerStatusReader().read(bad)
