"""The D71 link's socket rules, apart from the client's state: the abortive close of a
lost link and the controller's watchdog (when silence means it has ended the connection).
"""

from __future__ import annotations

import contextlib
import socket
import struct
import time


def abort(sock: socket.socket) -> None:
    """Close ``sock`` abortively: SO_LINGER on with 0 s, so the kernel sends a reset and
    discards whatever is still queued (an orderly close would deliver it later)."""
    with contextlib.suppress(OSError):
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    with contextlib.suppress(OSError):
        sock.close()


def stall(last_sent: float, watchdog: float, held_up: float = 0.0, unsent: int = 0) -> str:
    """Return why the link is lost if nothing was sent for longer than ``watchdog``, or "".

    Args:
        last_sent: monotonic time [s] bytes last went into the socket.
        watchdog: [s] the controller's watchdog.
        held_up: [s] longest the I/O loop was kept from its next pass since ``last_sent``.
        unsent: bytes waiting to go out.
    """
    silent = time.monotonic() - last_sent
    if silent <= watchdog:
        return ""
    if held_up > watchdog / 2.0:
        cause = f"this process stalled: its I/O loop was held up for {held_up:.3f} s"
    else:
        cause = f"the link blocked: {unsent} bytes could not be sent"
    return (f"nothing sent for {silent:.3f} s ({cause}), beyond the controller's "
            f"{watchdog:.3f} s watchdog: it has held and ended the connection")
