"""The D71 wire log: every packet in and out and the link's events, one line each.

Both D71 backends (the Python emulator and ffcell.as under the AS interpreter) write it in
the same format, ``<monotonic s> <RX|TX|EV> <packet or event>``, so fault tests and a
person reading a run compare them line by line. The Python emulator adds a ``KA`` line after
each RX line: the packet's kernel arrival at its socket (``d71_server.kernel_arrival``).
"""

from __future__ import annotations

import threading
import time


class WireLog:
    """Append-only text log: ``<monotonic s> <RX|TX|EV> <packet or event>`` per line.

    Writing to a closed log (path ``""``) costs nothing; :meth:`open` switches files at run
    time (the ``wire_log`` knob).
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._file = None
        self._path = ""

    @property
    def path(self) -> str:
        """The file written ("" while off)."""
        return self._path

    def open(self, path: str) -> None:
        """Append to ``path`` from now on ("" closes the log)."""
        with self._lock:
            if path == self._path:
                return
            if self._file:
                self._file.close()
            self._file = open(path, "a", buffering=1) if path else None  # noqa: SIM115
            self._path = path

    def write(self, kind: str, text: str, at: float | None = None) -> None:
        """Append one line: ``kind`` is RX, TX, EV (or KA); ``at``: the event's monotonic time [s]
        when it was taken before the write (default: now)."""
        with self._lock:
            if self._file:
                when = time.monotonic() if at is None else at
                self._file.write(f"{when:.6f} {kind} {text}\n")

    def close(self) -> None:
        """Stop logging (the file is closed)."""
        self.open("")
