"""The D71 emulated by running the shipped ``ffcell.as`` under the AS interpreter.

:class:`ASD71` implements :class:`sim_cell.d71_backend.D71Backend`, as the Python emulator
:class:`sim_cell.d71_server.D71Emulator` does, so the sim node can use either.
Here nothing of the protocol is Python: the AS program's robot program ``ffcell`` and its
PC tasks (ff.recv, ff.state) listen, decode, reply, move the :class:`SimRobot` and run
the watchdog, exactly as they would on the controller.

Runtime knobs are applied the way an operator would on the teach pendant: by setting the
program's variables after ``ff.init`` ran (``state_rate`` -> ``st.period``, ``watchdog`` ->
``wd.time``, ``loop_period`` -> ``loop.period``, ``allowed_client`` -> ``allow.on`` /
``cl.ip[1..4]``). ``command_latency`` and ``step_latency`` have no counterpart in the
program: they are the controller's motion timing outside it (:mod:`sim_cell.as_lang.motion`):
the planner-to-arm delay of every move, and the completion overhead of a move that stops at
its target (a blended one has none). ``fault.reply_code`` is refused (SimCellError) unless left
at its default. A timing profile (:mod:`sim_cell.timing`, ``d71_timing_file``) sets the
state period, the latencies and the interpreter's PC step budget. The other faults act
where a real cell's would, outside the program: ``motor_power`` switches the robot's motor
power (``SWITCH(POWER)``);
``close_now``, ``drop_state`` (state packets lost on the way), ``freeze`` (nothing passes
either way), ``garbage_state`` (one state packet corrupted) and ``inject`` (raw bytes sent
to the PC once) act on the link, as does the ``wire_log`` (every packet in and out, the
Python emulator's format). A fault this module does not know is refused, never ignored.
"""

from __future__ import annotations

import collections
import logging
import socket
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from kawasaki_bridge.errors import ProtocolError
from kawasaki_bridge.protocol import PACKET_SIZE, RawPacket
from sim_cell.as_lang import load
from sim_cell.as_lang.errors import ASError
from sim_cell.as_lang.motion import RobotBinding
from sim_cell.as_lang.runtime import ROBOT, Interpreter
from sim_cell.as_lang.tcp import TcpStack
from sim_cell.d71_config import D71Config, validate_config
from sim_cell.d71_faults import FAULTS, D71Faults
from sim_cell.errors import SimCellError
from sim_cell.robot import STATUS_MOTOR_POWER, SimRobot
from sim_cell.timing import IDEAL, D71Timing, apply_to_config
from sim_cell.wire_log import WireLog

log = logging.getLogger(__name__)

PROGRAM_PORT = 49200  # the port ffcell.as names (tcp.port); mapped to the configured one
ENTRY = "ffcell"  # the robot program the operator EXECUTEs


def default_program() -> Path:
    """Return the path of the shipped ``ffcell.as``.

    Looked up where ``kawasaki_bridge``'s setup.py installs it, ``share/kawasaki_bridge/as``
    of its ament prefix (a colcon install or a stock ROS 2 PC), then beside the source
    checkout (``kawasaki_bridge/as``, an editable install).
    """
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    import kawasaki_bridge

    tried = []
    try:
        share = Path(get_package_share_directory("kawasaki_bridge", print_warning=False))
    except (PackageNotFoundError, OSError):  # OSError: AMENT_PREFIX_PATH unset
        tried.append("share/kawasaki_bridge/as (package not in the ament index)")
    else:
        program = share / "as" / "ffcell.as"
        if program.is_file():
            return program
        tried.append(str(program))
    pkg = Path(kawasaki_bridge.__file__).resolve().parent
    for candidate in (pkg.parent / "as" / "ffcell.as", pkg / "as" / "ffcell.as"):
        if candidate.is_file():
            return candidate
        tried.append(str(candidate))
    raise SimCellError("ffcell.as not found; looked in " + ", ".join(tried))


class ASD71:
    """The simulated D71 running ``ffcell.as``.

    Args:
        robot: the cell's shared robot.
        host: address to listen on (127.0.0.1).
        port: TCP port; 0 picks a free one (see :attr:`port`).
        config: initial :class:`D71Config`.
        program: the AS file (the shipped ffcell.as by default).
        echo: called with the program's PRINT lines and task errors (e.g. a ROS logger's
            ``info``); Python logging otherwise.
        timing: a controller timing profile (:mod:`sim_cell.timing`): state period,
            latencies and the PC step budget (0 = unthrottled).
        profile: the interpreter's profile (``d71`` by default: D-series forms only,
            single-precision reals, PC tasks at 580 steps per 16 ms unless ``timing``
            says otherwise; ``e``: permissive).
    """

    description = "ffcell.as under the AS interpreter"

    def __init__(self, robot: SimRobot, host: str = "127.0.0.1", port: int = 49200,
                 config: D71Config | None = None, program: str | Path | None = None,
                 echo: Callable[[str], None] | None = None,
                 timing: D71Timing | None = None, profile: str = "d71") -> None:
        self.echo = echo
        self.timing = timing or IDEAL
        if timing is not None:
            config = apply_to_config(timing, config or D71Config())
        self.robot = robot
        self.host = host
        self._port = port or _free_port(host)
        self._config = config or D71Config()
        validate_config(self._config)
        self.program = Path(program) if program else default_program()
        # syntax errors and forms the profile refuses surface here, with file and line
        self.module = load(self.program, profile)
        self.wire_log = WireLog()
        self.faults = D71Faults()
        self.tcp = TcpStack(host, {PROGRAM_PORT: self._port}, tap=_Link(self))
        self.received: collections.deque[RawPacket] = collections.deque(maxlen=10000)
        self.binding = RobotBinding(robot)
        self.interp = Interpreter(self.module, motion=self.binding, tcp=self.tcp,
                                  output=self._print, on_error=self._error,
                                  watch={"loop.mode": self._loop_bits},
                                  pc_step_budget=None if timing is None
                                  else timing.pc_step_budget)
        self.interp.switches["POWER"] = lambda: bool(robot.status_bits() & STATUS_MOTOR_POWER)
        self._close_logged = False
        self.refused_clients = 0
        self.protocol_errors = 0
        self.connections = 0

    # --- public (the D71Backend protocol) -----------------------------------------------
    @property
    def port(self) -> int:
        return self._port

    @property
    def config(self) -> D71Config:
        return self._config

    @property
    def errors(self) -> list[ASError]:
        """Errors that stopped a task of the AS program (file, line, statement, values)."""
        return list(self.interp.errors)

    @property
    def last_completed_id(self) -> int:
        return int(self.interp.vals.get("done.id", 0))

    @last_completed_id.setter
    def last_completed_id(self, value: int) -> None:
        """Set the program's ``done.id`` (as an operator would on the pendant)."""
        self.interp.set("done.id", int(value))

    @property
    def loop_mode(self):
        from kawasaki_bridge import protocol as p

        return p.LoopMode(int(self.interp.vals.get("loop.mode", 2)))

    def connected(self) -> bool:
        return bool(self.interp.vals.get("conn.on", 0))

    def start(self, timeout: float = 5.0) -> None:
        """EXECUTE ffcell and wait until its receive task listens.

        Raises:
            SimCellError: the program stopped with an error or did not listen in time.
        """
        self.interp.execute(ENTRY, cycles=1)
        deadline = time.monotonic() + timeout
        while not self.tcp.listening.wait(0.05):
            if self.interp.errors or time.monotonic() > deadline:
                self.interp.stop()
                why = self.interp.errors[0] if self.interp.errors else "no TCP_LISTEN"
                raise SimCellError(f"ffcell.as did not start listening: {why}")
        self._apply_config(self._config)
        log.info("D71 (ffcell.as under the AS interpreter) listening on %s:%d", self.host,
                 self._port)

    def stop(self) -> None:
        self.interp.stop()
        self.wire_log.close()

    def recover(self, timeout: float = 10.0) -> None:
        """ERESET and EXECUTE ffcell again, as the integrator recovers a stopped robot
        program (README): ffcell aborts the PC tasks still running, closes their client
        connection, initialises and serves again; the knobs are applied anew.

        Raises:
            SimCellError: the robot program is running (ABORT it first), or ffcell did not
                listen again in time.
        """
        if self.interp.running(ROBOT):
            raise SimCellError("the robot program ffcell is running; it has to stop first")
        self.interp.switches["ERROR"] = False  # ERESET
        self.interp.last_error = 0
        self.tcp.listening.clear()
        self.interp.execute(ENTRY, cycles=1)
        if not self.tcp.listening.wait(timeout):
            raise SimCellError(f"ffcell.as did not listen again within {timeout} s")
        self._apply_config(self._config)

    def configure(self, **changes) -> None:
        """Change runtime knobs (fields of :class:`D71Config`).

        Raises:
            SimCellError: an unknown knob, a value out of range, or a knob the AS program
                has no variable for.
        """
        new = replace(self._config, **changes)
        validate_config(new)
        self._config = new
        if self.tcp.listening.is_set():
            self._apply_config(new)

    def set_fault(self, name: str, value) -> None:
        """Inject a fault (see the module docstring for what each one does here).

        Raises:
            SimCellError: unknown fault, or ``reply_code``, which needs another program.
        """
        if name not in FAULTS:
            raise SimCellError(f"unknown fault {name!r}; known: {sorted(FAULTS)}")
        value = type(FAULTS[name][0])(value)
        if name == "reply_code" and value != FAULTS[name][0]:
            raise SimCellError("fault reply_code is not available with the AS backend "
                               "(ffcell.as computes its reply codes itself)")
        if name not in _LINK_FAULTS | _ACTIONS and value != FAULTS[name][0]:
            raise SimCellError(f"fault {name} is not available with the AS backend")
        self.wire_log.write("EV", f"fault {name}={value}")
        if name == "motor_power":
            self.robot.set_motor_power(bool(value))
        elif name == "close_now":
            if value:
                sid = int(self.interp.vals.get("sock.id", -1))
                if sid > 0:
                    self.tcp.close(sid)
            value = False
        elif name == "inject":
            if value:
                sid = int(self.interp.vals.get("sock.id", -1))
                if sid > 0:
                    self.wire_log.write("TX", value)
                    self.tcp.send_raw(sid, value.encode("ascii", errors="replace"))
            value = ""
        self.faults.set(name, value)

    def fault(self, name: str):
        return self.faults[name]

    # --- internals ----------------------------------------------------------------------
    def _apply_config(self, cfg: D71Config) -> None:
        self.wire_log.open(cfg.wire_log)
        it = self.interp
        self.binding.start_latency = cfg.command_latency
        self.binding.completion_overhead = cfg.step_latency
        # the pendant's SWITCH CP and ACCURACY (D71Config knobs cp, accuracy [m], 16.1)
        if hasattr(cfg, "cp"):
            self.binding.cp = bool(cfg.cp)
        if hasattr(cfg, "accuracy"):
            self.binding.set_accuracy(float(cfg.accuracy) * 1000.0, True)
        it.set("st.period", 1.0 / cfg.state_rate)
        it.set("wd.time", cfg.watchdog)
        it.set("loop.period", cfg.loop_period)
        if cfg.allowed_client:
            for k, part in enumerate(cfg.allowed_client.split("."), start=1):
                it.set("cl.ip", float(part), k)
            it.set("allow.on", -1.0)
        else:
            it.set("allow.on", 0.0)

    def _loop_bits(self) -> None:
        mode = self.interp.vals.get("loop.mode", 2)
        self.robot.set_loop_bits(position=mode == 0, orientation=mode == 1)

    def _error(self, err: ASError) -> None:
        if self.echo is not None:
            self.echo(f"ffcell.as: task stopped: {err}")

    def _print(self, text: str) -> None:
        if self.echo is not None:
            self.echo(f"ffcell.as: {text}")
        else:
            log.info("ffcell.as: %s", text)
        # The wire log's events, as the Python emulator names them (fault tests read them).
        # "close" is logged where the program ends the connection (nothing is read or
        # executed from it afterwards), which may be before ff.recv closes the socket.
        if "client connected" in text:
            self.connections += 1
            self._close_logged = False
            self.wire_log.write("EV", "connect")
        elif "watchdog: nothing received" in text:
            self.wire_log.write("EV", f"watchdog {text.split(': ', 2)[-1]}")
        elif "client not allowed" in text:
            self.refused_clients += 1
            self.wire_log.write("EV", f"refused {text.rsplit(': ', 1)[-1]}")
        elif "bad packet" in text:
            self.protocol_errors += 1
        if any(k in text for k in _CLOSE_TEXTS) and not self._close_logged:
            self._close_logged = True
            self.wire_log.write("EV", f"close ({text.split(': ', 1)[-1]})")


_LINK_FAULTS = {"drop_state", "freeze", "garbage_state"}  # applied by _Link
_ACTIONS = {"motor_power", "close_now", "inject"}  # applied by set_fault
# ffcell.as's PRINTs when it ends a connection (the first one of a connection is logged)
_CLOSE_TEXTS = ("connection ended by the watchdog", "link lost", "link silent",
                "bad packet", "client disconnected")


class _Link:
    """The wire between ffcell.as and the PC: logs packets, applies the link faults."""

    def __init__(self, d71: ASD71) -> None:
        self.d71 = d71
        self._rx: dict[int, bytes] = {}

    def rx(self, sid: int, data: bytes, arrival: float | None = None, queued: int = 0
           ) -> bytes:
        """Log the whole packets in ``data``; ``arrival``: the kernel's receive time of its
        newest segment [monotonic s] (None: unknown), ``queued``: bytes still unread in the
        socket. Each packet's RX line is followed by a KA line, as the Python emulator's:
        ``<t> KA <arrival> <id> <com> <bytes behind>`` (behind > 0: the stamp may be a later
        segment's, merged by the kernel: late, never early)."""
        faults, log_ = self.d71.faults, self.d71.wire_log
        if faults["freeze"]:
            return b""
        buf = self._rx.get(sid, b"") + data
        while len(buf) >= PACKET_SIZE:
            chunk, buf = buf[:PACKET_SIZE], buf[PACKET_SIZE:]
            try:
                self.d71.received.append(RawPacket.unpack(chunk))
                text = chunk.decode("ascii")
                log_.write("RX", text)
                if arrival is not None:
                    log_.write("KA", f"{arrival:.6f} {text[:13]} {len(buf) + queued}")
            except ProtocolError as err:
                log_.write("EV", f"protocol error: {err}")
        self._rx[sid] = buf
        return data

    def tx(self, sid: int, data: bytes) -> bytes:
        faults = self.d71.faults
        if faults["freeze"]:
            return b""
        if len(data) % PACKET_SIZE:
            self.d71.wire_log.write("TX", data.decode("latin-1"))
            return data
        out = []
        for k in range(0, len(data), PACKET_SIZE):
            chunk = data[k:k + PACKET_SIZE]
            is_state = chunk[7:13] in (b"000020", b"000021")
            if chunk[7:13] == b"000022" and chunk[14:20] == b"000005":
                self.d71.wire_log.write("EV", f"stale ID {chunk[:6].decode('latin-1')}")
            if is_state and faults["drop_state"]:
                continue
            if is_state and faults.take("garbage_state"):
                chunk = b"xxxxxx " + chunk[7:]
            self.d71.wire_log.write("TX", chunk.decode("latin-1"))
            out.append(chunk)
        return b"".join(out)


def _free_port(host: str) -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]
