"""Configuration of the simulated D71: runtime knobs, the sim node's D71 parameter table.

:class:`D71Config` holds the knobs either backend takes at run time (state rate, latencies,
watchdog, allowed client, wire log, loop period); :data:`D71_PARAMETERS` and
:data:`BACKEND_PARAMETERS` are the D71 half of the sim_cell node's parameters in the cell's
shared spec type (:class:`ff_params.Param`; defaults are config/cell.yaml's); the
validators raise :class:`~sim_cell.errors.ParameterError` naming the value and the limit.
Pure: no sockets, no rclpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from ff_params import Param
from ff_params import validate as _validate
from sim_cell import fs06n
from sim_cell.d71_faults import FAULTS
from sim_cell.errors import ParameterError

TRUE_OFFSET_LIMIT_DEG = 10.0


@dataclass(frozen=True)
class D71Config:
    """Runtime knobs of the simulated D71.

    Attributes:
        state_rate: [Hz] state packets (Com 20 and 21 each) per second.
        command_latency: [s] delay before a motion command starts.
        step_latency: [s] dwell at the end of each motion before it counts as completed.
        watchdog: [s] hold and stop the loop when nothing arrives for this long.
        allowed_client: "" any client; else only this IPv4 address.
        wire_log: path of the wire log ("" off): every packet in/out, monotonic time.
        loop_period: [s] dwell between cycles of the controller-side loop.
        scan_period: [s] PC task cycle: a packet is taken at the next scan (0: at once);
            ``command_latency`` is the mean from packet in to motion start, half a scan
            of waiting included (as :func:`sim_cell.timing.apply_to_config` sets it).
        cp: the CP switch: a waiting move is blended into the running one (no stop).
        accuracy: [m] how close a blended path passes the intermediate target (ACCURACY).
    """

    state_rate: float = 100.0
    command_latency: float = 0.0
    step_latency: float = 0.0
    watchdog: float = 0.5
    allowed_client: str = ""
    wire_log: str = ""
    loop_period: float = 0.01
    scan_period: float = 0.0
    cp: bool = True
    accuracy: float = 0.001


CONFIG_FIELDS = tuple(f.name for f in fields(D71Config))


def _knob(name: str, default: object, description: str, low: float | None = None,
          high: float | None = None) -> Param:
    return Param(name, default, description, low, high, live=True)


def _fixed(name: str, default: object, description: str, low: float | None = None,
           high: float | None = None, **more) -> Param:
    return Param(name, default, description, low, high, read_only=True, **more)


# The D71 half of the sim_cell node's parameters (defaults also in config/cell.yaml). The
# knobs (live) are D71Config's fields; the rest is fixed at start.
D71_PARAMETERS: tuple[Param, ...] = (
    _fixed("host", "127.0.0.1", "address the emulators bind (loopback)", non_empty=True),
    _fixed("d71_port", 49200, "D71 emulator TCP port", 1, 65535),
    _fixed("d71_recv_priority", 0, "SCHED_FIFO priority of the Python D71's receive task "
           "(a real D71 reads its socket on its own CPU, never waiting for the PC's; above "
           "bringup's PC nodes at 10: 11); 0: normal scheduling (python backend only)", 0, 99),
    _fixed("netft_port", 49152, "Net F/T RDT UDP port", 1, 65535),
    _fixed("http_port", 8049, "Net F/T HTTP port", 1, 65535),
    _knob("allowed_client", "", "'' any client; else only this address"),
    _knob("state_rate", 100.0, "[Hz] D71 state packets (Com 20 + 21)", 1.0, 1000.0),
    _knob("command_latency", 0.0, "[s] before a motion command starts", 0.0, 10.0),
    _knob("step_latency", 0.0, "[s] dwell at the end of each motion", 0.0, 10.0),
    _knob("watchdog", 0.5, "[s] hold when nothing arrives for this long", 0.05, 60.0),
    _knob("loop_period", 0.01, "[s] dwell between controller-loop cycles", 0.0, 1.0),
    _knob("wire_log", "", "path of the D71 wire log ('' off)"),
    _knob("scan_period", 0.0, "[s] PC task cycle: a packet waits for the next scan (0: none)",
          0.0, 1.0),
    _knob("cp", True, "CP switch: a queued move blends into the running one (no stop)"),
    _knob("accuracy", 0.001, "[m] a blended path passes the intermediate target this close "
          "(AS ACCURACY)", 0.0, 0.1),
    _fixed("initial_joints_deg", [0.0, 20.0, -70.0, 0.0, -90.0, 0.0],
           "[deg] joints at start, within the joint limits", length=6),
    # A "true" cell for calibration tests: the arm (and the controller, calibrated to it)
    # differs from DESIGN.md's table; the PC's model stays nominal until identified.
    _fixed("true_joint_offsets_deg", [0.0] * 6, "[deg] the arm's joint zero offsets vs "
           "DESIGN.md's DH table (true angle = reading + offset)", -TRUE_OFFSET_LIMIT_DEG,
           TRUE_OFFSET_LIMIT_DEG, length=6),
    _fixed("true_base_yaw_deg", 0.0, "[deg] the arm's base yaw about base_link z",
           -10.0, 10.0),
)

BACKENDS = ("python", "as")
BACKEND_PARAMETERS: tuple[Param, ...] = (
    _fixed("d71_backend", "python", "D71 of the simulated cell: python (the Python "
           "emulator) | as (the shipped ffcell.as under the AS interpreter)", choices=BACKENDS),
    _fixed("d71_program", "", "AS file the 'as' backend runs ('' : the shipped "
           "kawasaki_bridge/as/ffcell.as)"),
    _fixed("d71_timing_file", "", "controller timing profile (YAML, sim_cell/timing.py; "
           "'' none): state period, latencies, PC step budget; overrides state_rate, "
           "command_latency and step_latency"),
)

# fault.<name> for each D71 fault; live, of the fault's type.
FAULT_PARAMETERS: tuple[Param, ...] = tuple(
    Param(f"fault.{name}", default, meaning, live=True)
    for name, (default, meaning) in FAULTS.items())

PARAMETERS = D71_PARAMETERS + BACKEND_PARAMETERS + FAULT_PARAMETERS


def true_geometry(values: dict[str, object]) -> fs06n.KinematicParams:
    """Return the simulated arm's geometry from the ``true_*`` parameters."""
    offsets = np.radians(np.array(values.get("true_joint_offsets_deg", [0.0] * 6), float))
    yaw = math.radians(float(values.get("true_base_yaw_deg", 0.0)))
    return fs06n.KinematicParams(joint_offsets=offsets, base_yaw=yaw)


def validate_parameters(values: dict[str, object]) -> dict[str, object]:
    """Check the D71 parameters of the sim node; return them complete (defaults filled in).

    Raises:
        ParameterError: a value out of its bounds (names value and limit), a host not on
            loopback, initial joints outside the joint limits.
    """
    out = _validate(PARAMETERS, values, ParameterError, "sim_cell D71")
    host = out["host"]
    if not str(host).startswith("127."):
        raise ParameterError(f"host = {host!r}: the simulated cell binds loopback only (127.x)")
    violation = fs06n.limit_violation(np.radians(out["initial_joints_deg"]))
    if violation:
        raise ParameterError(f"initial_joints_deg: {violation}")
    return out


def validate_config(cfg: D71Config) -> None:
    """Raise :class:`ParameterError` naming the value and the limit of a bad knob."""
    index = {param.name: param for param in D71_PARAMETERS}
    for name in CONFIG_FIELDS:
        index[name].check(getattr(cfg, name), ParameterError)
    if cfg.allowed_client:
        parts = cfg.allowed_client.split(".")
        if len(parts) != 4 or not all(part.isdigit() and int(part) < 256 for part in parts):
            raise ParameterError(f"allowed_client = {cfg.allowed_client!r} is not an IPv4 "
                                 "address")
