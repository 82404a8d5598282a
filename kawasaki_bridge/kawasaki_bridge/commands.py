"""What the D71 client hands its callers: the controller's state as it last saw it
(:class:`ControllerState`) and a command on its way (:class:`CommandHandle`), with the rule
that completes or fails a motion command on a joint state (:func:`motion_progress`).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from kawasaki_bridge import protocol as p
from kawasaki_bridge.errors import ConnectionLostError

# Joint states in a row with the error bit after a motion command's OK reply that fail it
# (one could be a state built before the controller took the command and cleared the bit).
ERROR_STATES = 3


@dataclass(frozen=True)
class ControllerState:
    """Latest state of the controller as the client sees it.

    Attributes:
        connected: state packets arrive (none for ``timeout``: False).
        joints: JT1..JT6 [rad] of the last joint state, or None.
        pose: X, Y, Z [m], O, A, T [rad] of the last pose state, or None.
        status_bits: status bits of the last state packet.
        last_completed_id: completed-command ID of the last state packet.
        stamp: monotonic time [s] of the last state packet (0: none).
        connections: connections made since start.
        message: "connected", "controller lost: …", "connecting to …".
    """

    connected: bool = False
    joints: tuple[float, ...] | None = None
    pose: tuple[float, ...] | None = None
    status_bits: int = 0
    last_completed_id: int = 0
    stamp: float = 0.0
    connections: int = 0
    message: str = "not started"


class CommandHandle:
    """A command on its way: wait for it with :meth:`wait` (an Event, no polling)."""

    def __init__(self, packet: p.Packet) -> None:
        self.packet = packet
        self.id = packet.id
        self.motion = packet.COM in p.MOTION_COMS
        self.created = time.monotonic()
        self.reply_code: int | None = None
        self.replied_at: float | None = None
        self.written_ns = 0  # [ns] monotonic: its last byte went into the socket (0: not yet)
        self.completed_at: float | None = None
        self.error: str | None = None
        self.error_states = 0  # joint states in a row with the error bit since the OK reply
        self._done = threading.Event()
        self._cb_lock = threading.Lock()
        self._callbacks: list[Callable[[CommandHandle], None]] = []

    @property
    def done(self) -> bool:
        """True once the command completed or failed."""
        return self._done.is_set()

    @property
    def ok(self) -> bool:
        """True if the command completed."""
        return self._done.is_set() and self.error is None

    def wait(self, timeout: float | None = None) -> bool:
        """Block until done or ``timeout`` [s]; return :attr:`done`."""
        return self._done.wait(timeout)

    def add_done_callback(self, callback: Callable[[CommandHandle], None]) -> None:
        """Call ``callback(handle)`` once done (at once if already done; any thread)."""
        with self._cb_lock:
            if not self._done.is_set():
                self._callbacks.append(callback)
                return
        callback(self)

    def _finish(self, error: str | None = None) -> None:
        with self._cb_lock:
            if self._done.is_set():
                return
            self.error = error
            self.completed_at = time.monotonic()
            self._done.set()
            callbacks, self._callbacks = self._callbacks, []
        for cb in callbacks:
            cb(self)


def motion_progress(pending: Iterable[CommandHandle], state: p.JointState,
                    base_completed: int | None
                    ) -> tuple[list[CommandHandle], list[CommandHandle]]:
    """Return (completed, failed) motion commands of ``pending`` after a joint state.

    A motion command replied OK is completed once the state's completed ID reaches its ID
    (wrap-aware) and differs from ``base_completed``, the one the connection started with;
    it fails after :data:`ERROR_STATES` states in a row with the error bit. The caller holds
    the client's lock (the handles' counters change here).
    """
    finished, failed = [], []
    error = bool(state.status & p.Status.ERROR_LATCHED)
    for h in pending:
        if not h.motion or h.reply_code != p.Reply.OK:
            continue
        if p.id_reached(state.id, h.id) and state.id != base_completed:
            finished.append(h)
            continue
        h.error_states = h.error_states + 1 if error else 0
        if h.error_states >= ERROR_STATES:
            h.reply_code = p.Reply.MOTION_ERROR
            failed.append(h)
    return finished, failed


def raise_if_failed(handle: CommandHandle) -> None:
    """Raise for a handle that ended with an error.

    Raises:
        CommandError: the controller answered with a non-zero reply code.
        ConnectionLostError: the link was lost before completion.
    """
    from kawasaki_bridge.errors import CommandError

    if handle.error is None:
        return
    if handle.reply_code not in (None, p.Reply.OK):
        raise CommandError(handle.error, handle.reply_code)
    raise ConnectionLostError(handle.error)
