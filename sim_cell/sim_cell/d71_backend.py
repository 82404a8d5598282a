"""The one interface of a simulated D71, and the choice between the two that implement it.

:class:`D71Backend` is what the sim node, the tests and the tools use of a simulated D71:
the Python emulator (:class:`sim_cell.d71_server.D71Emulator`) and ffcell.as under the AS
interpreter (:class:`sim_cell.as_d71.ASD71`) both implement it; :func:`make_d71` builds the
one a ``d71_backend`` parameter names.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Protocol, runtime_checkable

from kawasaki_bridge import protocol as p
from sim_cell.d71_config import BACKENDS, D71Config
from sim_cell.d71_faults import D71Faults
from sim_cell.errors import SimCellError
from sim_cell.robot import SimRobot
from sim_cell.timing import apply_to_config, load_timing
from sim_cell.wire_log import WireLog


@runtime_checkable
class D71Backend(Protocol):
    """A simulated D71 on a TCP port, serving the PC as ffcell.as does.

    Attributes:
        description: what it is, for logs ("emulator", "ffcell.as under the AS interpreter").
        robot: the cell's shared robot it moves.
        host: the address it listens on.
        faults: the fault store (:data:`sim_cell.d71_faults.FAULTS`); set through
            :meth:`set_fault`, which also acts on the link.
        wire_log: every packet in and out, and the link's events.
        received: the last packets received (oldest first).
        connections, refused_clients, protocol_errors: counters since start.
    """

    description: str
    robot: SimRobot
    host: str
    faults: D71Faults
    wire_log: WireLog
    received: collections.deque[p.RawPacket]
    connections: int
    refused_clients: int
    protocol_errors: int

    @property
    def port(self) -> int:
        """The TCP port it listens on."""

    @property
    def config(self) -> D71Config:
        """The runtime knobs in force."""

    @property
    def last_completed_id(self) -> int:
        """The completed ID its states report (0: none on this connection)."""

    @property
    def loop_mode(self) -> p.LoopMode:
        """The controller-side loop's mode (Com 7)."""

    def start(self) -> None:
        """Listen and serve (raises SimCellError when it cannot)."""

    def stop(self) -> None:
        """Stop serving and close every socket."""

    def configure(self, **changes: Any) -> None:
        """Change knobs (fields of D71Config); SimCellError names a bad value."""

    def set_fault(self, name: str, value: Any) -> None:
        """Inject a fault; SimCellError for an unknown one or one this backend lacks."""

    def fault(self, name: str) -> Any:
        """The current value of a fault."""

    def connected(self) -> bool:
        """True while a client is connected."""


def make_d71(backend: str, robot: SimRobot, host: str, port: int, config: D71Config,
             program: str = "", echo: Callable[[str], None] | None = None,
             timing_file: str = "", recv_priority: int = 0) -> D71Backend:
    """Return the D71 of the simulated cell for ``backend`` (not started).

    ``timing_file`` (a :mod:`sim_cell.timing` profile) overrides the config's state rate
    and latencies and sets the robot's hold deceleration; with the AS backend it also sets
    the PC step budget. ``recv_priority``: SCHED_FIFO priority of the Python emulator's
    receive task (0: normal); the AS backend's tasks have none.

    Raises:
        SimCellError: an unknown backend (names the value and the choices), a bad timing
            file, a ``recv_priority`` for the AS backend.
        ASError: the AS program does not parse (file, line, statement).
    """
    timing = load_timing(timing_file) if timing_file else None
    if timing is not None and backend in BACKENDS:
        robot.set_hold_decel(timing.hold_decel)     # how the arm brakes on a hold: both
    if backend == "python":
        from sim_cell.d71_server import D71Emulator

        if timing is not None:
            config = replace(apply_to_config(timing, config), scan_period=timing.scan_period)
        return D71Emulator(robot, host, port, config, recv_priority=recv_priority)
    if backend == "as":
        from sim_cell.as_d71 import ASD71

        if recv_priority:
            raise SimCellError(f"d71_recv_priority = {recv_priority} is for the python "
                               "backend: the AS backend's PC tasks keep normal scheduling")

        return ASD71(robot, host, port, config, program or None, echo, timing)
    raise SimCellError(f"d71_backend = {backend!r}; choose one of {', '.join(BACKENDS)}")
