"""The kernel's receive stamp of a TCP segment at the simulated D71's socket.

Both D71 backends (the Python emulator, ``d71_server``, and ffcell.as on the AS
interpreter, ``as_lang.tcp``) read their client with ``recvmsg`` on a socket with
``SO_TIMESTAMPNS``, and log each packet's ``KA`` line from it: what a packet capture on the
PC's loopback would show, independent of when the emulator's own receive task woke to read
it (on a real cell the D71 is hardware of its own, never starved by the PC's processes).
"""

from __future__ import annotations

import contextlib
import fcntl
import socket
import struct
import termios
import time

#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS; not in Python's socket module): recvmsg then
#: carries the kernel's receive time of the newest segment read (CLOCK_REALTIME timespec).
SO_TIMESTAMPNS = 35
_TIMESPEC = struct.Struct("@qq")
#: recvmsg's ancillary buffer size for one timespec.
ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size)


def enable(sock: socket.socket) -> None:
    """Ask the kernel to stamp what ``sock`` receives (a kernel without it: no stamps)."""
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)


def kernel_arrival(ancillary: list[tuple[int, int, bytes]]) -> float | None:
    """Return the kernel's receive time [monotonic s] in a recvmsg's ancillary data (the
    SCM_TIMESTAMPNS of the newest segment read), or None without one.

    The realtime stamp is moved onto the monotonic clock of the wire log with the clocks'
    present offset.
    """
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(data)
            offset_ns = time.time_ns() - time.monotonic_ns()
            return (sec * 1_000_000_000 + nsec - offset_ns) * 1e-9
    return None


def queued(sock: socket.socket) -> int:
    """Return the bytes received by the kernel and not yet read (SIOCINQ; 0 if it cannot
    say)."""
    try:
        return struct.unpack("i", fcntl.ioctl(sock.fileno(), termios.FIONREAD, b"\0" * 4))[0]
    except (OSError, ValueError):  # ValueError: closed meanwhile by another task (fd -1)
        return 0
