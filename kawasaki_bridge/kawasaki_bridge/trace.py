"""Optional trace of the Move goals the bridge starts, for the latency benchmark.

Off by default. With the environment variable ``KAWASAKI_BRIDGE_TRACE`` set to a file path,
the bridge appends one line per Move goal it takes, once it has checked the goal and
queued its packet to the D71 I/O thread::

    <monotonic ns when its check and send began (in the goal callback)> <kind>
    <monotonic ns when the packet was queued>
    <monotonic ns when its last byte went into the socket (0: not yet, or nothing sent)>
    <monotonic ns when the goal request reached the goal callback (0: not seen)>

``ff_tools.bench.latency`` splits "increment sent by ff_control -> motion packet at the
D71" there: the action hop (ff_control's send to this line) and the bridge (this line to
the packet in the D71 emulator's wire log, of which the check of the target, up to the
third column), and the wire: the fourth column is when the packet left the PC (into the
loopback socket), apart from the emulator's own wake-up to read it. When the variable is
unset the node holds
``None`` and tests it once per goal.
"""

from __future__ import annotations

import os
import threading
import time

ENV = "KAWASAKI_BRIDGE_TRACE"


class MoveTrace:
    """Line-buffered append-only trace file (goals run on several executor threads)."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._lock = threading.Lock()
        self._seen: dict[int, tuple[object, int]] = {}
        self._file = open(path, "a", buffering=1, encoding="ascii")  # noqa: SIM115

    def goal_request(self, goal) -> None:
        """Note the arrival of a goal request (its goal message) at the goal callback."""
        with self._lock:
            self._seen[id(goal)] = (goal, time.monotonic_ns())

    def request_seen(self, goal) -> int:
        """When the request of ``goal`` reached the goal callback [monotonic ns], 0: never."""
        with self._lock:
            goal_seen = self._seen.pop(id(goal), None)
            if len(self._seen) > 64:     # requests that were never accepted
                self._seen.clear()
        return goal_seen[1] if goal_seen is not None and goal_seen[0] is goal else 0

    def goal_sent(self, accepted_ns: int, kind: int, written_ns: int = 0,
                  request_ns: int = 0) -> None:
        """Record a Move goal of ``kind`` (the Com number) accepted at ``accepted_ns``
        [monotonic ns] whose packet was queued (or refused) now and written into the socket
        at ``written_ns``, its request seen by the goal callback at ``request_ns`` (both
        [monotonic ns]; 0: not (yet))."""
        line = (f"{int(accepted_ns)} {int(kind)} {time.monotonic_ns()} {int(written_ns)} "
                f"{int(request_ns)}\n")
        with self._lock:
            self._file.write(line)

    def close(self) -> None:
        with self._lock:
            self._file.close()


def from_env() -> MoveTrace | None:
    """Return the trace named by ``KAWASAKI_BRIDGE_TRACE``, or None when unset or empty."""
    path = os.environ.get(ENV, "")
    return MoveTrace(path) if path else None
