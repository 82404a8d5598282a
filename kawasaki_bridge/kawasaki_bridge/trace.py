"""Optional trace of the Move goals the bridge starts, for the latency benchmark.

Off by default. With the environment variable ``KAWASAKI_BRIDGE_TRACE`` set to a file path,
the bridge appends one line per Move goal it accepts, just before it checks and sends the
goal's packet::

    <monotonic ns at the goal's acceptance> <kind>

``ff_tools.bench.latency`` splits "increment sent by ff_control -> motion packet at the
D71" there: the action hop (ff_control's send to this line) and the bridge (this line to
the packet in the D71 emulator's wire log). When the variable is unset the node holds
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
        self._file = open(path, "a", buffering=1, encoding="ascii")  # noqa: SIM115

    def goal_started(self, kind: int) -> None:
        """Record that a Move goal of ``kind`` (the Com number) was accepted now."""
        line = f"{time.monotonic_ns()} {int(kind)}\n"
        with self._lock:
            self._file.write(line)

    def close(self) -> None:
        with self._lock:
            self._file.close()


def from_env() -> MoveTrace | None:
    """Return the trace named by ``KAWASAKI_BRIDGE_TRACE``, or None when unset or empty."""
    path = os.environ.get(ENV, "")
    return MoveTrace(path) if path else None
