"""``sensor_msgs/JointState`` read from its CDR bytes (a ``raw=True`` subscription).

rclpy's typed take builds a Python ``JointState`` from every message: a header, a str per
joint name and three ``array.array`` (paced every 10 ms, ~120 µs per message here, at the
bridge's 100 Hz). A cell's joint states repeat the same names in every message, so
:class:`JointStateReader` keeps the bytes of the last names it parsed and, when a message
carries the same ones (one bytes comparison), reads only the stamp and the positions.

Layout (ROS 2's CDR; alignment counted from the end of the 4-byte encapsulation header):
the header (``stamp.sec`` int32, ``stamp.nanosec`` uint32, ``frame_id`` string), then
``name`` (uint32 count, each a uint32 length with its NUL, the bytes, the NUL, strings
aligned to 4), then ``position``, ``velocity`` and ``effort`` (each a uint32 count aligned to
4, then the float64 values aligned to 8). Only the names and the positions are read.
"""

from __future__ import annotations

import struct

from ff_cdr.stamped import NS_PER_S, CdrError, read_stamped_header

_BODY = 4           # CDR offsets are counted from the end of the encapsulation header


class JointStateReader:
    """Reads the stamp, the joint names and the positions of serialized JointStates."""

    def __init__(self) -> None:
        # (byte order, names' first offset) -> (the names' bytes, names, the positions'
        # count offset): the last names parsed at that place.
        self._names: dict[tuple[str, int], tuple[bytes, tuple[str, ...], int]] = {}

    def read(self, data: bytes) -> tuple[int, tuple[str, ...], tuple[float, ...]]:
        """Return (stamp [ns], joint names, positions [rad or m]) of one JointState.

        Raises:
            CdrError: the bytes are not a serialized JointState (encapsulation, lengths).
        """
        size = len(data)
        order, sec, nanosec, frame_length = read_stamped_header(data)
        start = _align(16 + frame_length, 4)
        known = self._names.get((order, start))
        if known is not None and data[start:start + len(known[0])] == known[0]:
            names, position_at = known[1], known[2]
        else:
            names, position_at = self._parse_names(data, order, start)
        if position_at + 4 > size:
            raise CdrError(f"{size} bytes: the positions' count is missing")
        (count,) = struct.unpack_from(order + "I", data, position_at)
        values_at = _align(position_at + 4, 8)
        if values_at + 8 * count > size:
            raise CdrError(f"{count} positions do not fit a message of {size} bytes")
        positions = struct.unpack_from(f"{order}{count}d", data, values_at)
        return sec * NS_PER_S + nanosec, names, positions

    def _parse_names(self, data: bytes, order: str, start: int
                     ) -> tuple[tuple[str, ...], int]:
        size = len(data)
        if start + 4 > size:
            raise CdrError(f"{size} bytes: the names' count is missing")
        (count,) = struct.unpack_from(order + "I", data, start)
        if count > (size - start) // 8:     # each name takes at least 8 bytes (length, NUL)
            raise CdrError(f"{count} joint names do not fit a message of {size} bytes")
        at, names = start + 4, []
        for _ in range(count):
            at = _align(at, 4)
            if at + 4 > size:
                raise CdrError(f"{size} bytes: a joint name's length is missing")
            (length,) = struct.unpack_from(order + "I", data, at)
            end = at + 4 + length
            if length < 1 or end > size or data[end - 1] != 0:
                raise CdrError(f"joint name length {length} at byte {at} of {size}")
            try:
                names.append(bytes(data[at + 4:end - 1]).decode("utf-8"))
            except UnicodeDecodeError as err:
                raise CdrError(f"joint name at byte {at} is not UTF-8: {err}") from err
            at = end
        position_at = _align(at, 4)
        parsed = tuple(names)
        self._names[(order, start)] = (bytes(data[start:at]), parsed, position_at)
        return parsed, position_at


def _align(offset: int, alignment: int) -> int:
    """The first offset at or after ``offset`` (from the message's start) aligned in CDR."""
    return offset + (-(offset - _BODY) % alignment)
