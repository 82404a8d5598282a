"""``ff_interfaces/ControllerStatus`` read from its CDR bytes (a ``raw=True`` subscription).

The bridge publishes its status at 50 Hz; rclpy's typed take builds a Python message with a
header and a str for every one (~150 µs paced here). :class:`ControllerStatusReader` reads
it with two ``struct`` calls, the layout built once per frame id length and byte order.

Layout (ROS 2's CDR; alignment counted from the end of the 4-byte encapsulation header):
the header (``stamp.sec`` int32, ``stamp.nanosec`` uint32, ``frame_id`` string), then the
fields in their order, each aligned to its size, then ``message`` (a uint32 length with its
NUL, aligned to 4, the UTF-8 bytes, the NUL).
"""

from __future__ import annotations

import struct
from typing import NamedTuple

from ff_cdr.stamped import NS_PER_S, CdrError, read_stamped_header

#: The fixed fields after the header: (name, struct code, alignment [bytes]).
FIELDS = (("connected", "?", 1), ("status_bits", "I", 4), ("moving", "?", 1),
          ("position_loop_on", "?", 1), ("orientation_loop_on", "?", 1),
          ("error_latched", "?", 1), ("motor_power_on", "?", 1),
          ("last_completed_id", "I", 4), ("state_age", "d", 8), ("connections", "I", 4))
_BODY = 4           # CDR offsets are counted from the end of the encapsulation header


class ControllerStatusFields(NamedTuple):
    """The values of one ControllerStatus (names as the message's; the stamp in [ns])."""

    stamp_ns: int
    connected: bool
    status_bits: int
    moving: bool
    position_loop_on: bool
    orientation_loop_on: bool
    error_latched: bool
    motor_power_on: bool
    last_completed_id: int
    state_age: float
    connections: int
    message: str


class ControllerStatusReader:
    """Reads serialized ``ff_interfaces/ControllerStatus`` messages."""

    def __init__(self) -> None:
        # (byte order, frame id length) -> (fixed fields' struct, the message's offset)
        self._layouts: dict[tuple[str, int], tuple[struct.Struct, int]] = {}

    def read(self, data: bytes) -> ControllerStatusFields:
        """Return the fields of one ControllerStatus.

        Raises:
            CdrError: the bytes are not a serialized ControllerStatus.
        """
        size = len(data)
        order, sec, nanosec, frame_length = read_stamped_header(data)
        layout = self._layouts.get((order, frame_length))
        if layout is None:
            layout = self._layouts[(order, frame_length)] = _layout(order, frame_length)
        fixed, message_at = layout
        if message_at + 4 > size:
            raise CdrError(f"{size} bytes, the fields need {message_at + 4}")
        values = fixed.unpack_from(data)
        (length,) = struct.unpack_from(order + "I", data, message_at)
        end = message_at + 4 + length
        if length < 1 or end > size or data[end - 1] != 0:
            raise CdrError(f"message length {length} at byte {message_at} of {size}")
        try:
            message = bytes(data[message_at + 4:end - 1]).decode("utf-8")
        except UnicodeDecodeError as err:
            raise CdrError(f"the status message is not UTF-8: {err}") from err
        return ControllerStatusFields(sec * NS_PER_S + nanosec, *values, message)


def _layout(order: str, frame_length: int) -> tuple[struct.Struct, int]:
    """The fixed fields' struct (from the message's start) and the message string's offset
    for a frame id of ``frame_length`` bytes (with its NUL)."""
    at = 16 + frame_length
    fmt = [order, f"{at}x"]
    for _name, code, alignment in FIELDS:
        pad = -(at - _BODY) % alignment
        fmt.append(f"{pad}x{code}")
        at += pad + struct.calcsize(code)
    return struct.Struct("".join(fmt)), at + (-(at - _BODY) % 4)
