"""The Python D71 emulator's TCP server: sockets and threads around :mod:`d71_controller`.

The structure follows the AS program's parallel processes, with every decision in the
socket-free :class:`~sim_cell.d71_controller.D71Controller`:

- the *receive task* (``_serve``): appends bytes to a stream buffer and hands each 63-byte
  packet to the controller; anything that does not decode is logged and closes the
  connection (hold, loop stopped);
- the *check task* (``_plan_loop``): the robot program's check of a taken motion command
  (limits, path planning: up to ~0.6 s for a long linear path), outside the controller's
  lock, so that packets are still read and states still sent meanwhile; it replies;
- the *tick task* (``_tick_loop``): the robot program and the state task; it steps the
  controller whenever something is due (a PC scan, a motion start, blend or end, a loop
  cycle, a state pair, the watchdog) and sends what it returns; a watchdog trip closes the
  socket unread, so nothing sent before or during the silence is ever executed; the next
  connection is new.

One client at a time; a second one is accepted and closed at once, as is one not matching
``allowed_client``. The link faults (freeze, stall, close_now, inject) act here.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import select
import socket
import threading
import time
from dataclasses import replace

from ff_shutdown.stacks import join_or_dump
from kawasaki_bridge import protocol as p
from sim_cell import arrival as arrival_stamp
from sim_cell import d71_motion
from sim_cell.d71_config import D71Config, validate_config
from sim_cell.d71_controller import D71Controller, Session
from sim_cell.d71_faults import D71Faults
from sim_cell.errors import SimCellError
from sim_cell.robot import SimRobot
from sim_cell.scheduling import run_at_fifo
from sim_cell.wire_log import WireLog

log = logging.getLogger(__name__)

TICK_MAX = 0.01  # [s] the tick task looks at least this often
#: [s] The check task looks for a taken motion command at least this often; it is woken as
#: one is taken (by the receive task, or the tick task at the command's PC scan).
CHECK_POLL = 0.05


class _Connection:
    """One client connection: its socket and its session in the controller."""

    def __init__(self, sock: socket.socket, addr: tuple[str, int], session: Session) -> None:
        self.sock = sock
        self.addr = addr
        self.session = session
        self.send_lock = threading.Lock()
        self.closed = threading.Event()


class D71Emulator:
    """The simulated D71 running ffcell.as, in Python (a :class:`~sim_cell.d71_backend.
    D71Backend`).

    Args:
        robot: the cell's shared robot.
        host: address to listen on (127.0.0.1).
        port: TCP port; 0 picks a free one (see :attr:`port`).
        config: initial :class:`D71Config`.
        recv_priority: SCHED_FIFO priority of the receive task's thread (``d71-recv``,
            :func:`~sim_cell.scheduling.run_at_fifo`); 0: normal scheduling, where a packet
            may wait in the socket for a core behind the PC's processes, as on no real D71.
    """

    description = "emulator"

    def __init__(self, robot: SimRobot, host: str = "127.0.0.1", port: int = 49200,
                 config: D71Config | None = None, recv_priority: int = 0) -> None:
        self.robot = robot
        self.recv_priority = recv_priority
        #: what the receive task's thread runs at (run_at_fifo's answer), per connection
        self.recv_scheduling = "not started"
        self.host = host
        self._req_port = port
        self._config = config or D71Config()
        validate_config(self._config)
        self.faults = D71Faults()
        self.wire_log = WireLog()
        self.wire_log.open(self._config.wire_log)
        self.controller = D71Controller(robot, self._config, self.faults, self.wire_log)
        self.controller.inline_planning = False  # the check task plans (_plan_loop)
        self._plan_wake = threading.Event()  # a motion command waits for its check
        self._lock = threading.Lock()  # around every call into the controller
        self._wake = threading.Event()  # a packet was taken: step the controller now
        self._rx_lock = threading.Lock()  # a chunk is taken in whole, or not, around a fault
        self._conn: _Connection | None = None
        self._listener: socket.socket | None = None
        self._bound_port = 0
        self._threads: list[threading.Thread] = []
        self._stop = threading.Event()
        self.connections = 0
        self.refused_clients = 0
        self.protocol_errors = 0
        self.received: collections.deque[p.RawPacket] = collections.deque(maxlen=10000)

    # --- public (the D71Backend protocol) -----------------------------------------------
    @property
    def port(self) -> int:
        """The bound TCP port (after :meth:`start`)."""
        return self._bound_port or self._req_port

    @property
    def config(self) -> D71Config:
        return self._config

    @property
    def last_completed_id(self) -> int:
        """The completed ID the states report: the current connection's (0: none)."""
        return self.controller.last_completed_id

    @property
    def loop_mode(self) -> p.LoopMode:
        return self.controller.loop.mode

    def connected(self) -> bool:
        """Return True while a client is connected."""
        return self._conn is not None

    def configure(self, **changes) -> None:
        """Change runtime knobs (fields of :class:`D71Config`).

        Raises:
            SimCellError: an unknown knob or a value out of range.
        """
        try:
            new = replace(self._config, **changes)
        except TypeError as err:
            raise SimCellError(f"unknown D71 knob: {err}") from err
        validate_config(new)
        with self._lock:
            self._config = new
            self.controller.configure(new)
        self.wire_log.open(new.wire_log)
        self._wake.set()

    def set_fault(self, name: str, value) -> None:
        """Inject a fault (see :data:`sim_cell.d71_faults.FAULTS`).

        Raises:
            SimCellError: unknown fault name or a value of the wrong type.
        """
        with self._rx_lock:  # ordered with the packets taken in: none is both before and after
            value = self.faults.set(name, value)
            self.wire_log.write("EV", f"fault {name}={value}")
        if name == "motor_power":
            self.robot.set_motor_power(bool(value))
        if name == "close_now" and self.faults.take(name):
            conn = self._conn
            if conn:
                self._close(conn, "fault close_now")
        if name == "inject":
            data = self.faults.take(name)
            conn = self._conn
            if data and conn:
                self._send(conn, str(data).encode("ascii", errors="replace"))

    def fault(self, name: str):
        """Return the current value of a fault."""
        return self.faults[name]

    def start(self) -> None:
        """Bind, listen and start the tasks.

        Raises:
            SimCellError: the port cannot be bound.
        """
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.host, self._req_port))
        except OSError as err:
            sock.close()
            raise SimCellError(f"D71 emulator cannot bind {self.host}:{self._req_port}: "
                               f"{err}") from err
        sock.listen(2)
        self._listener = sock
        self._bound_port = sock.getsockname()[1]
        for target, name in ((self._accept_loop, "d71-accept"), (self._tick_loop, "d71-tick"),
                             (self._plan_loop, "d71-check")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        log.info("D71 emulator listening on %s:%d", self.host, self.port)

    def stop(self) -> None:
        """Stop every task and close the sockets."""
        self._stop.set()
        self._wake.set()
        self._plan_wake.set()
        conn = self._conn
        if conn:
            self._close(conn, "emulator stopping")
        if self._listener:
            self._listener.close()
        join_or_dump(self._threads, 2.0)    # a task that does not end is named, with stacks
        self.wire_log.close()

    # --- receive task -------------------------------------------------------------------
    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                ready, _, _ = select.select([self._listener], [], [], 0.1)
            except (OSError, ValueError):
                return
            if not ready:
                continue
            try:
                sock, addr = self._listener.accept()
            except OSError:
                continue
            allowed = self._config.allowed_client
            if self._conn is not None or (allowed and addr[0] != allowed):
                why = "second client" if self._conn is not None else "client not allowed"
                log.warning("D71 emulator refuses %s:%d (%s)", addr[0], addr[1], why)
                self.wire_log.write("EV", f"refused {addr[0]}:{addr[1]} {why}")
                self.refused_clients += 1
                sock.close()
                continue
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            arrival_stamp.enable(sock)  # each packet's KA line
            sock.settimeout(1.0)
            self.connections += 1
            self.wire_log.write("EV", f"connect {addr[0]}:{addr[1]}")
            log.info("D71 emulator: client %s:%d connected", *addr)
            with self._lock:
                conn = _Connection(sock, addr, self.controller.connect(time.monotonic()))
                self._conn = conn
            self._wake.set()
            t = threading.Thread(target=self._serve, args=(conn,), name="d71-recv", daemon=True)
            t.start()

    def _serve(self, conn: _Connection) -> None:
        self.recv_scheduling = run_at_fifo(self.recv_priority)
        if self.recv_priority and not self.recv_scheduling.startswith("SCHED_FIFO"):
            log.warning("D71 emulator: its receive task runs at %s: packets wait for the "
                        "PC's processes", self.recv_scheduling)
        buf = p.StreamBuffer()
        while not self._stop.is_set() and not conn.closed.is_set():
            if self.faults["stall"]:
                conn.closed.wait(0.01)  # bytes stay in the kernel; the watchdog runs on
                continue
            try:
                ready, _, _ = select.select([conn.sock], [], [], 0.1)
                if not ready or self.faults["stall"]:
                    continue
                data, ancillary, _flags, _addr = conn.sock.recvmsg(4096, arrival_stamp.ANCILLARY)
            except (OSError, ValueError):
                break
            # The kernel's stamp is of the newest segment read, and segments queued unread
            # may have been merged into one, keeping the newer stamp (tcp_try_coalesce):
            # it is a packet's own arrival only with no byte behind it, in this read or
            # still queued; else an upper bound (the KA line says how many bytes).
            arrival = arrival_stamp.kernel_arrival(ancillary)
            queued = arrival_stamp.queued(conn.sock) if arrival is not None else 0
            if not data:
                self._close(conn, "client closed")
                return
            try:
                with self._rx_lock:
                    if self.faults["freeze"]:
                        continue
                    buf.append(data)
                    for raw in buf.packets():
                        if not self._take(conn, raw, arrival, len(buf) + queued):
                            return  # ended meanwhile (watchdog): nothing more is taken
            except p.ProtocolError as err:
                self.protocol_errors += 1
                log.error("D71 emulator: protocol error, closing: %s", err)
                self.wire_log.write("EV", f"protocol error: {err}")
                self._close(conn, "protocol error")
                return
        self._close(conn, "receive task ended")

    def _take(self, conn: _Connection, raw: p.RawPacket, arrival: float | None = None,
              behind: int = 0) -> bool:
        """Hand one packet to the controller and send its replies; False: conn ended.

        ``arrival``: the kernel's receive time of the segment that completed the packet
        [monotonic s] (None: not known); logged as a ``KA`` line after the RX line (which
        keeps the time this task read it): ``<t> KA <arrival> <id> <com> <bytes behind>``,
        ``behind`` being the bytes still queued in the socket after it (0: the stamp is
        this packet's own; else it may be a later segment's, merged by the kernel).
        """
        with self._lock:
            if conn.closed.is_set() or not conn.session.open:
                return False
            self.received.append(raw)
            text = raw.pack().decode("ascii")
            self.wire_log.write("RX", text)
            if arrival is not None:
                self.wire_log.write("KA", f"{arrival:.6f} {text[:13]} {behind}")
            # a hold takes effect as of its arrival's scan, not this late read
            replies = self.controller.receive(raw, time.monotonic(), arrival)
        self._wake.set()
        self._plan_wake.set()
        for reply in replies:
            self._send(conn, reply)
        return True

    # --- check task ---------------------------------------------------------------------
    def _plan_loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                job = self.controller.next_plan_job()
            if job is None:
                if self._plan_wake.wait(CHECK_POLL):
                    self._plan_wake.clear()
                continue
            try:
                planned = d71_motion.plan(self.robot, job.cmd, job.base)
            except Exception:  # the robot program never dies on one command
                log.exception("D71 emulator: check of command %d failed", job.cmd.id)
                planned = d71_motion.Plan(p.Reply.MOTION_ERROR)
            with self._lock:
                conn = self._conn
                replies = self.controller.finish_plan(job, planned, time.monotonic())
            if conn is not None and conn.session is job.session:
                for reply in replies:
                    self._send(conn, reply)
            self._wake.set()

    # --- tick task ----------------------------------------------------------------------
    def _tick_loop(self) -> None:
        while not self._stop.is_set():
            with self._lock:
                now = time.monotonic()
                conn = self._conn
                out = self.controller.step(now)
                deadline = self.controller.next_deadline(now)
                check = self.controller.checks_waiting
            if check:
                # A command taken at its PC scan (it waited in the inbox, scan_period > 0)
                # is checked now: the check task woke at the packet's read and found none.
                self._plan_wake.set()
            if conn is not None:
                for packet in out.packets:  # a state pair logged at the time it was read
                    state = isinstance(packet, (p.PoseState, p.JointState))
                    self._send(conn, packet, out.state_at if state else None)
                if out.close:
                    self._close(conn, out.close)
            wait = min(TICK_MAX, max(1e-4, deadline - time.monotonic()))
            if self._wake.wait(wait):
                self._wake.clear()

    # --- sending ------------------------------------------------------------------------
    def _send(self, conn: _Connection, packet: p.Packet | bytes,
              at: float | None = None) -> None:
        """Send one packet; its TX line carries ``at`` [s, monotonic] (default: when it is
        written, after the send)."""
        if self.faults["freeze"] or self.faults["stall"] or conn.closed.is_set():
            return
        data = packet if isinstance(packet, bytes) else packet.pack()
        with conn.send_lock:
            try:
                conn.sock.sendall(data)
            except OSError as err:
                if not conn.closed.is_set():
                    log.warning("D71 emulator: send failed: %s", err)
                threading.Thread(target=self._close, args=(conn, f"send failed: {err}"),
                                 daemon=True).start()
                return
        self.wire_log.write("TX", data.decode("ascii", errors="replace"), at=at)

    def _close(self, conn: _Connection, why: str) -> None:
        with self._lock:
            if conn.closed.is_set():
                return
            conn.closed.set()
            if self._conn is conn:
                self._conn = None
            self.controller.disconnect(conn.session)
        with contextlib.suppress(OSError):
            conn.sock.close()
        self.wire_log.write("EV", f"close {why}")
        log.info("D71 emulator: connection closed (%s); robot held", why)
