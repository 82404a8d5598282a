"""TCP client of the D71 (no rclpy): one I/O thread, never blocking its caller.

The I/O thread connects (back-off ``reconnect_min`` doubling to ``reconnect_max``), reads
into a :class:`~kawasaki_bridge.protocol.StreamBuffer` and decodes 63 bytes at a time,
sends a heartbeat every ``heartbeat_period``, and declares the controller lost when no
state packet has arrived for ``timeout``, or when it could not send for longer than the
controller's ``watchdog`` (this process was stopped or starved: the controller has held
and ended the connection). Then it closes the socket abortively (SO_LINGER 0: a reset, so
nothing still queued towards the controller is delivered), fails every pending command and
reconnects. :meth:`D71Client.send` numbers a command, writes its bytes into the socket
from the caller's thread when nothing else waits to go out (a non-blocking write of 63
bytes: no hand-over to the I/O thread, whose wake-up under a busy GIL cost milliseconds),
else queues them behind what waits, and returns a :class:`CommandHandle` at once; it never
blocks on the socket. Every write happens under one lock, in order.

Command IDs: the first of a process is random in 1..99999 (``first_id`` for tests), then
they continue across reconnections, never renumbered, wrapping 99999 -> 1, so a command
that was on its way when a link was lost can never share its ID with a later one (the
controller refuses an ID that is not newer than its connection's last with reply 5).

Completion: a command is done when its reply (Com 22) says OK and, for a motion command,
when a state packet's completed ID then reaches the command's ID (wrap-aware,
:func:`~kawasaki_bridge.protocol.id_reached`) and differs from the one the connection
started with. A motion command replied OK whose state then shows the error bit (8) for
:data:`~kawasaki_bridge.commands.ERROR_STATES` joint states in a row failed on the way: it
ends with reply code 3.
Nothing queued before a loss is sent after the reconnection.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import random
import select
import socket
import threading
import time
from collections.abc import Callable

from kawasaki_bridge import protocol as p
from kawasaki_bridge.commands import (
    ERROR_STATES,
    CommandHandle,
    ControllerState,
    motion_progress,
    raise_if_failed,
)
from kawasaki_bridge.errors import ConnectionLostError
from kawasaki_bridge.link import abort, stall
from kawasaki_bridge.listeners import EventDispatcher

log = logging.getLogger(__name__)

# The names of the modules split from this one, kept importable from here.
__all__ = ["ERROR_STATES", "CommandHandle", "ControllerState", "D71Client", "abort",
           "raise_if_failed", "wait_connected"]

class D71Client:
    """The PC side of the D71 link.

    Args:
        host: controller address.
        port: controller TCP port.
        heartbeat_period: [s] heartbeat (Com 0) interval.
        timeout: [s] no state for this long: controller lost.
        reconnect_min: [s] first back-off after a failed or lost connection.
        reconnect_max: [s] longest back-off.
        connect_timeout: [s] TCP connect attempt.
        watchdog: [s] the controller's watchdog: nothing sent for longer (this process
            stalled) means the controller has ended the connection.
        first_id: the first command ID (1..99999); None: random.
    """

    def __init__(self, host: str, port: int, heartbeat_period: float = 0.1,
                 timeout: float = 0.5, reconnect_min: float = 0.25, reconnect_max: float = 5.0,
                 connect_timeout: float = 1.0, watchdog: float = 0.5,
                 first_id: int | None = None) -> None:
        self.host, self.port = host, port
        self.heartbeat_period = heartbeat_period
        self.timeout = timeout
        self.watchdog = watchdog
        self.reconnect_min, self.reconnect_max = reconnect_min, reconnect_max
        self.connect_timeout = connect_timeout
        self._lock = threading.Lock()
        self._state = ControllerState()
        self._pending: dict[int, CommandHandle] = {}
        self._out = b""            # bytes waiting to go out, in order (under _lock)
        # Commands in _out, with the bytes_sent count at which each one's last byte is out.
        self._unsent: collections.deque[tuple[int, CommandHandle]] = collections.deque()
        self._last_sent = 0.0      # [s] monotonic: last time bytes went into the socket
        first = random.SystemRandom().randint(1, p.ID_MAX) if first_id is None else first_id
        if not 1 <= first <= p.ID_MAX:
            raise ValueError(f"first_id = {first} outside 1..{p.ID_MAX}")
        self.first_id = first
        self._next = first - 1 if first > 1 else p.ID_MAX  # last ID used: next is first
        self._base_completed: int | None = None  # completed ID of the connection's 1st state
        self._sock: socket.socket | None = None
        self._wake_r, self._wake_w = socket.socketpair()  # AF_UNIX: wakes the I/O thread
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._events = EventDispatcher()  # listeners never run on the I/O thread
        self._greeting: Callable[[], list[p.Packet]] | None = None
        self.protocol_errors = 0
        self.bytes_sent = 0

    # --- public -------------------------------------------------------------------------
    def start(self) -> None:
        """Start the I/O thread (connects in the background)."""
        if self._thread is None:
            self._events.start()
            self._thread = threading.Thread(target=self._run, name="d71-client", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        """Stop the I/O thread, close the link and fail pending commands."""
        self._stop.set()
        self._wake()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._drop("client stopped")
        self._events.stop()  # the listeners hear of the stop before this returns
        self._wake_r.close()
        self._wake_w.close()

    def state(self) -> ControllerState:
        """Return the latest :class:`ControllerState` (a snapshot)."""
        with self._lock:
            return self._state

    @property
    def connected(self) -> bool:
        return self.state().connected

    def on_state(self, callback: Callable[[ControllerState], None]) -> None:
        """Call ``callback(state)`` on every joint state packet, in order, on the listeners'
        thread (never the I/O thread: a slow listener cannot starve the watchdog)."""
        self._events.state_listeners.append(callback)

    def on_connection(self, callback: Callable[[bool, str], None]) -> None:
        """Call ``callback(connected, message)`` on link changes, on the listeners' thread."""
        self._events.connect_listeners.append(callback)

    @property
    def states_dropped(self) -> int:
        """States never given to the state listeners because they fell behind."""
        return self._events.dropped

    def send(self, packet: p.Packet) -> CommandHandle:
        """Number ``packet`` with the next ID, queue it and return its handle at once.

        Raises:
            ConnectionLostError: the controller is not connected (nothing is queued).
            EncodeError: a value does not fit on the wire (nothing is queued).
        """
        with self._lock:
            if self._stop.is_set():
                raise ConnectionLostError("controller not connected (client stopped)")
            if not self._state.connected or self._sock is None:
                raise ConnectionLostError(f"controller not connected ({self._state.message})")
            direct = not self._out and not stall(self._last_sent, self.watchdog)
            handle = self._queue(packet)  # may raise EncodeError: nothing was queued
            if direct:
                # Nothing ahead of it: write now. A refusal (the socket full, or failing)
                # leaves the bytes queued for the I/O thread, which sees the error itself.
                # After a stall the I/O thread decides first (the controller has ended the
                # connection: nothing may go out on it).
                with contextlib.suppress(OSError):
                    self._write(self._sock)
            queued = bool(self._out)
        if queued:
            self._wake()
        return handle

    def set_greeting(self, packets: Callable[[], list[p.Packet]]) -> None:
        """Send ``packets()`` first on every connection, ahead of any other command.

        They are queued by the I/O thread in the same step that marks the link connected,
        so no caller's command can reach the controller before them (the speed settings,
        Com 5: the controller starts each connection at its own). A greeting command that
        fails is logged.
        """
        self._greeting = packets

    def _queue(self, packet: p.Packet) -> CommandHandle:
        # Caller holds _lock. Number, pack (EncodeError: nothing queued) and queue.
        cmd_id = p.next_id(self._next)
        packet = _with_id(packet, cmd_id)
        data = packet.pack()
        self._next = cmd_id
        handle = CommandHandle(packet)
        self._pending[cmd_id] = handle
        self._out += data
        self._unsent.append((self.bytes_sent + len(self._out), handle))
        return handle

    def _greet(self) -> list[CommandHandle]:
        # Caller holds _lock, in the step that marks the link connected.
        if self._greeting is None:
            return []
        handles = []
        for packet in self._greeting():
            try:
                handles.append(self._queue(packet))
            except p.EncodeError as err:
                log.error("D71 link: greeting %s not sent: %s", type(packet).__name__, err)
        return handles

    def _write(self, sock: socket.socket) -> None:
        # Caller holds _lock. One non-blocking write of what waits; the rest stays queued.
        try:
            n = sock.send(self._out)
        except BlockingIOError:
            return
        if n:
            self._out = self._out[n:]
            self.bytes_sent += n
            now_ns = time.monotonic_ns()
            self._last_sent = now_ns * 1e-9
            unsent = self._unsent
            while unsent and unsent[0][0] <= self.bytes_sent:
                unsent.popleft()[1].written_ns = now_ns

    # --- I/O thread ---------------------------------------------------------------------
    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            self._wake_w.send(b"x")

    def _run(self) -> None:
        backoff = self.reconnect_min
        while not self._stop.is_set():
            self._set_state(message=f"connecting to {self.host}:{self.port}")
            try:
                sock = socket.create_connection((self.host, self.port), self.connect_timeout)
            except OSError as err:
                log.info("D71 connect to %s:%d failed: %s; retry in %.2f s", self.host,
                         self.port, err, backoff)
                self._set_state(message=f"connecting to {self.host}:{self.port}: {err}")
                if self._stop.wait(backoff):
                    return
                backoff = min(backoff * 2.0, self.reconnect_max)
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.setblocking(False)
            got_state = self._session(sock)
            if self._stop.is_set():
                return
            if got_state:
                backoff = self.reconnect_min
            if self._stop.wait(backoff):
                return
            backoff = min(backoff * 2.0, self.reconnect_max)

    def _session(self, sock: socket.socket) -> bool:
        """Serve one connection until it is lost; return True if any state arrived."""
        opened = time.monotonic()
        with self._lock:
            self._sock = sock
            self._out = b""
            self._unsent.clear()
            self._last_sent = opened  # the controller's watchdog counts from the connection
            self._base_completed = None
            self._state = _replace(self._state, connections=self._state.connections + 1,
                                   stamp=0.0)
        buf = p.StreamBuffer()
        last_state = None
        held_up = 0.0  # [s] longest the loop was kept from its next pass since a write
        returned = opened  # when select last returned
        seen_sent = opened  # self._last_sent when held_up was last reset
        next_beat = opened
        reason = "closed"
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                beat = now >= next_beat
                if beat:
                    next_beat = now + self.heartbeat_period
                ref = last_state if last_state is not None else opened
                if now - ref > self.timeout:
                    reason = f"no state for {now - ref:.3f} s"
                    break
                with self._lock:
                    if beat:
                        self._out += p.Heartbeat().pack()
                    waiting = bool(self._out)
                wait = max(0.0, min(next_beat, ref + self.timeout) - now)
                wlist = [sock] if waiting else []
                before = time.monotonic()
                readable, writable, _ = select.select([sock, self._wake_r], wlist, [], wait)
                after = time.monotonic()
                if self._last_sent != seen_sent:  # bytes went out (from any thread)
                    seen_sent, held_up = self._last_sent, 0.0
                # Time the loop spent away from the socket: handling the last pass, or
                # woken later than it asked (this process stopped or starved).
                held_up = max(held_up, before - returned, after - before - wait)
                returned = after
                stalled = stall(self._last_sent, self.watchdog, held_up, len(self._out))
                if stalled:
                    # Woken after longer than the controller's watchdog without sending
                    # (SIGSTOP, starvation): it has held and ended the connection. What
                    # waits in the socket is stale; the link is lost now, not at a timeout.
                    reason = stalled
                    break
                if self._wake_r in readable:
                    with contextlib.suppress(OSError):
                        self._wake_r.recv(4096)
                if sock in writable or waiting:
                    with self._lock:
                        if self._out:
                            self._write(sock)   # an error ends the connection (below)
                if sock in readable:
                    data = sock.recv(65536)
                    if not data:
                        reason = "connection closed by the controller"
                        break
                    buf.append(data)
                    for raw in buf.packets():
                        if self._handle(raw):
                            last_state = time.monotonic()
        except p.ProtocolError as err:
            reason = f"protocol error: {err}"
            log.error("D71 link: %s", reason)
            self.protocol_errors += 1  # after the log: who sees the count finds the message
        except OSError as err:
            reason = f"socket error: {err}"
        with self._lock:
            self._sock = None  # from here no caller writes on it (send() refuses)
        abort(sock)  # a reset: nothing still queued towards the controller is delivered
        self._drop("client stopped" if self._stop.is_set() else f"controller lost: {reason}")
        return last_state is not None

    def _handle(self, raw: p.RawPacket) -> bool:
        """Apply one received packet; return True for a state packet."""
        try:
            packet = p.decode(raw)
        except p.UnknownCommandError as err:
            raise p.ProtocolError(f"unexpected packet from the controller: {err}") from err
        if isinstance(packet, p.CommandReply):
            self._on_reply(packet)
            return False
        if not isinstance(packet, (p.PoseState, p.JointState)):
            raise p.ProtocolError(f"unexpected packet from the controller: {raw}")
        now = time.monotonic()
        with self._lock:
            # Connected from the first joint state on (the pose state precedes it), so a
            # connected state always has both.
            first = not self._state.connected and isinstance(packet, p.JointState)
            if first:
                # IDs are never renumbered from the controller's (they continue); a completed
                # ID this connection started with completes none of its commands.
                self._base_completed = packet.id
            changes = {"status_bits": packet.status, "last_completed_id": packet.id,
                       "stamp": now}
            greeted: list[CommandHandle] = []
            if first:
                changes.update(connected=True, message="connected")
                greeted = self._greet()
            if isinstance(packet, p.JointState):
                changes["joints"] = packet.values
            else:
                changes["pose"] = packet.values
            self._state = _replace(self._state, **changes)
            state = self._state
            # Joint state comes after pose state in each tick: completing on it leaves both
            # fresh for whoever reads the result.
            finished, failed = [], []
            if isinstance(packet, p.JointState):
                finished, failed = motion_progress(self._pending.values(), packet,
                                                   self._base_completed)
            for h in finished + failed:
                del self._pending[h.id]
        for h in finished:
            h._finish()
        for h in failed:
            h._finish(f"motion error: the controller replied 0 to command {h.id}, then "
                      f"latched an error (status bit 8, status {packet.status}) while it ran")
        for h in greeted:
            h.add_done_callback(_log_greeting_failure)
        if first:
            log.info("D71 link: connected to %s:%d", self.host, self.port)
            self._events.post_connection(True, "connected")
        if isinstance(packet, p.JointState):
            self._events.post_state(state)
        return True

    def _on_reply(self, reply: p.CommandReply) -> None:
        with self._lock:
            handle = self._pending.get(reply.id)
            if handle is None:
                log.warning("D71 link: reply %d to unknown command %d", reply.code, reply.id)
                return
            handle.reply_code = reply.code
            handle.replied_at = time.monotonic()
            done = reply.code != p.Reply.OK or not handle.motion
            if done:
                del self._pending[reply.id]
        if done:
            error = None
            if reply.code != p.Reply.OK:
                name = p.Reply(reply.code).name if reply.code in set(p.Reply) else "?"
                error = f"controller replied {reply.code} ({name}) to command {reply.id}"
            handle._finish(error)

    def _drop(self, reason: str) -> None:
        with self._lock:
            was = self._state.connected
            self._sock = None
            self._out = b""
            self._unsent.clear()
            pending = list(self._pending.values())
            self._pending.clear()
            self._state = _replace(self._state, connected=False, message=reason)
        for h in pending:
            h._finish(reason)
        if was:
            log.warning("D71 link: %s", reason)
            self._events.post_connection(False, reason)

    def _set_state(self, **changes) -> None:
        with self._lock:
            self._state = _replace(self._state, **changes)


def _log_greeting_failure(handle: CommandHandle) -> None:
    if handle.error is not None:
        log.warning("D71 link: greeting command %d (Com %d) failed: %s", handle.id,
                    int(handle.packet.COM), handle.error)



def _replace(state: ControllerState, **changes) -> ControllerState:
    values = dict(state.__dict__)
    values.update(changes)
    return ControllerState(**values)


def _with_id(packet: p.Packet, cmd_id: int) -> p.Packet:
    fields = dict(packet.__dict__)
    fields["id"] = cmd_id
    return type(packet)(**fields)


def wait_connected(client: D71Client, timeout: float) -> bool:
    """Block until ``client`` is connected or ``timeout`` [s] passes (tests, scripts)."""
    ready = threading.Event()

    def cb(connected: bool, _msg: str) -> None:
        if connected:
            ready.set()

    client.on_connection(cb)
    if client.connected:
        return True
    ready.wait(timeout)
    return client.connected
