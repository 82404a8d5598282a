"""Header-stamped ROS 2 messages in their DDS wire form (CDR), packed and read with one
``struct`` call each.

The cell's high-rate topics carry small messages of a fixed shape: a ``std_msgs/Header``
(stamp and frame id) followed by fixed-size numbers. Filling the nested Python message and
letting rclpy convert it walks every field on every publish (and the reverse on every take);
the serialized form of such a message is fixed by its definition, so the nodes pack the bytes
here and hand them to ``Publisher.publish(bytes)``, or take them with a ``raw=True``
subscription and read them here. Other nodes see ordinary messages.

Layout (ROS 2's CDR, as Fast CDR writes it; alignment counted from the end of the 4-byte
encapsulation header):

- encapsulation: ``00 01 00 00`` little endian (``00 00 00 00``: big endian), no options;
- ``header.stamp.sec`` int32, ``header.stamp.nanosec`` uint32;
- ``header.frame_id``: uint32 length including the terminating NUL, the UTF-8 bytes, NUL;
- padding to the alignment of the first field after the header (8 for a float64);
- the fields (``geometry_msgs/WrenchStamped``: six float64; ``ff_interfaces/JointMoments``:
  six float64 and a uint8).

Tests check the bytes against ``rclpy.serialization.serialize_message``, their decoding with
``deserialize_message`` and rosbags (an implementation that is not ROS 2's typesupport), and
a real DDS hop.
"""

from __future__ import annotations

import struct

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"
ENCAPSULATION_CDR_BE = b"\x00\x00\x00\x00"
NS_PER_S = 1_000_000_000
_INT32_MIN, _INT32_MAX = -(2 ** 31), 2 ** 31 - 1
_HEADER = struct.Struct("<iiI")        # sec, nanosec, frame id length (with its NUL)
_STRING_START = 4 + _HEADER.size       # the frame id's first byte in the message


class CdrError(ValueError):
    """A message that cannot be packed, or bytes that are not the expected message."""


#: Plain CDR encapsulations (RTPS serialized payload header) -> struct byte order.
CDR_ORDERS = {b"\x00\x01": "<", b"\x00\x00": ">"}


def read_stamped_header(data: bytes) -> tuple[str, int, int, int]:
    """Return (struct byte order, stamp sec, stamp nanosec, frame id length incl. NUL) of a
    serialized message that starts with a std_msgs/Header.

    Raises:
        CdrError: shorter than a header, not plain CDR, or a frame id length that does not
            fit in the message.
    """
    size = len(data)
    if size < 16:
        raise CdrError(f"{size} bytes: shorter than a header")
    order = CDR_ORDERS.get(bytes(data[:2]))
    if order is None:
        raise CdrError(f"encapsulation {bytes(data[:2]).hex()}: not plain CDR")
    sec, nanosec, frame_length = struct.unpack_from(order + "iII", data, 4)
    if not 1 <= frame_length <= size - 16:
        raise CdrError(f"frame id length {frame_length} in a message of {size} bytes")
    return order, sec, nanosec, frame_length


class StampedPacker:
    """Packs messages of one type and one ``frame_id``: a header, then fixed fields.

    Args:
        frame_id: the header's frame (e.g. ``ft_sensor``); no NUL inside.
        fields: ``struct`` format of the fields after the header, no byte order
            (e.g. ``"6d"``).
        align: alignment [bytes] of the first field (8 for float64).
        count: number of values :meth:`pack` takes for the fields.

    Raises:
        CdrError: the frame id contains a NUL character.
    """

    def __init__(self, frame_id: str, fields: str, align: int, count: int) -> None:
        name = frame_id.encode("utf-8")
        if b"\x00" in name:
            raise CdrError(f"frame_id {frame_id!r} contains a NUL character")
        name += b"\x00"
        pad = -(_HEADER.size + len(name)) % align
        self.frame_id = frame_id
        self.count = count
        self._struct = struct.Struct(f"<4siII{len(name)}s{pad}x{fields}")
        self._name = name
        self.size = self._struct.size

    def pack(self, stamp_ns: int, *values) -> bytes:
        """Return the serialized message stamped ``stamp_ns`` [ns] with the field values.

        Raises:
            CdrError: the stamp does not fit ``builtin_interfaces/Time`` or the values do
                not fit the fields.
        """
        sec, nanosec = divmod(int(stamp_ns), NS_PER_S)
        if not _INT32_MIN <= sec <= _INT32_MAX:
            raise CdrError(f"stamp {stamp_ns} ns outside builtin_interfaces/Time")
        if len(values) != self.count:
            raise CdrError(f"{len(values)} values given, the message has {self.count}")
        try:
            return self._struct.pack(ENCAPSULATION_CDR_LE, sec, nanosec, len(self._name),
                                     self._name, *values)
        except struct.error as err:
            raise CdrError(f"values {values!r} do not fit the message: {err}") from err


class WrenchStampedPacker(StampedPacker):
    """``geometry_msgs/WrenchStamped`` of one frame: ``pack(stamp_ns, wrench)``."""

    def __init__(self, frame_id: str) -> None:
        super().__init__(frame_id, "6d", 8, 6)

    def pack(self, stamp_ns: int, wrench) -> bytes:
        """Return the message: Fx, Fy, Fz [N], Tx, Ty, Tz [N·m] stamped ``stamp_ns`` [ns].

        Raises:
            CdrError: the stamp does not fit, or the wrench is not six numbers.
        """
        if len(wrench) != 6:
            raise CdrError(f"wrench {wrench!r} is not six numbers")
        return super().pack(stamp_ns, *wrench)


class JointMomentsPacker(StampedPacker):
    """``ff_interfaces/JointMoments``: ``pack(stamp_ns, moments, projection)``."""

    def __init__(self, frame_id: str) -> None:
        super().__init__(frame_id, "6dB", 8, 7)

    def pack(self, stamp_ns: int, moments, projection: int) -> bytes:
        """Return the message: m1 … m6 [N·m] and the projection (``PROJECTION_*``).

        Raises:
            CdrError: the stamp does not fit, the moments are not six numbers or the
                projection is not a uint8.
        """
        if len(moments) != 6:
            raise CdrError(f"moments {moments!r} are not six numbers")
        return super().pack(stamp_ns, *moments, projection)


class StampedReader:
    """Reads messages of one type: the header stamp and the fixed fields after it.

    One ``struct`` call per message; the formats are built once per frame id length and
    byte order seen.

    Args:
        fields: ``struct`` format of the fields after the header, no byte order.
        align: alignment [bytes] of the first field.
    """

    def __init__(self, fields: str, align: int) -> None:
        self._fields = fields
        self._align = align
        self._formats: dict[tuple[bytes, int], struct.Struct] = {}

    def read(self, data: bytes) -> tuple[int, tuple]:
        """Return (stamp [ns], field values) of one serialized message.

        Raises:
            CdrError: the bytes are not such a message (encapsulation, length, frame id).
        """
        size = len(data)
        if size < _STRING_START:
            raise CdrError(f"{size} bytes: shorter than a header")
        order = CDR_ORDERS.get(bytes(data[:2]))
        if order is None:
            raise CdrError(f"encapsulation {bytes(data[:2]).hex()}: not plain CDR")
        (length,) = struct.unpack_from(order + "I", data, 12)
        fmt = self._formats.get((order, length))
        if fmt is None:
            if not 1 <= length <= size:
                raise CdrError(f"frame id length {length} in a message of {size} bytes")
            pad = -(_HEADER.size + length) % self._align
            fmt = struct.Struct(f"{order}4xiI4x{length - 1}sx{pad}x{self._fields}")
            self._formats[(order, length)] = fmt
        if size < fmt.size:
            raise CdrError(f"{size} bytes, the message needs {fmt.size}")
        values = fmt.unpack_from(data)
        sec, nanosec = values[0], values[1]
        return sec * NS_PER_S + nanosec, values[3:]


class WrenchStampedReader(StampedReader):
    """``geometry_msgs/WrenchStamped``: ``read(data)`` gives (stamp [ns], six floats)."""

    def __init__(self) -> None:
        super().__init__("6d", 8)
