"""ROS 2 node ``sim_cell``: the simulated cell (D71 emulator + Net F/T emulator, one robot).

``python -m sim_cell [--host H] [--d71-port P] [--netft-port P] [--http-port P]
[--d71 python|as] [--ros-args ...]``: the flags override the parameters of the same names
(``--d71`` sets ``d71_backend``: ``as`` runs the shipped ffcell.as under the AS interpreter).

Runtime knobs and fault injection are parameters, settable while running through the
standard parameter services (e.g. an rclpy ``AsyncParameterClient``):
D71 knobs ``state_rate``, ``command_latency``, ``step_latency``, ``watchdog``,
``allowed_client``, ``wire_log``, ``loop_period``, ``scan_period``, ``cp``, ``accuracy``
(:class:`sim_cell.d71_config.D71Config`); D71 faults ``fault.<name>`` for each name
of :data:`sim_cell.d71_faults.FAULTS`. Every parameter is declared from the tables
(:mod:`sim_cell.d71_config`, :mod:`sim_cell.netft_params`) with real descriptors
(:func:`ff_params.ros.declare`: types, ranges, read-only for what is fixed at start). One
``/diagnostics`` publisher reports both emulators. The Net F/T emulator's part lives in
:meth:`SimCellNode._start_netft` / :meth:`SimCellNode._stop_netft` /
:meth:`SimCellNode._netft_parameter`.
"""

from __future__ import annotations

import argparse
import math
import sys

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions

from ff_params.ros import declare
from ff_shutdown import CLEANUP_LIMIT, StopSignals, enable_stack_dumps
from sim_cell import d71_config
from sim_cell.d71_backend import make_d71
from sim_cell.d71_config import BACKENDS, CONFIG_FIELDS, D71Config
from sim_cell.d71_faults import FAULTS
from sim_cell.errors import ParameterError, SimCellError
from sim_cell.netft_params import SENSOR_PARAMETER_NAMES, SENSOR_PARAMETERS
from sim_cell.robot import SimRobot

NODE_NAME = "sim_cell"
FLAG_PARAMS = {"host": "host", "d71_port": "d71_port", "netft_port": "netft_port",
               "http_port": "http_port", "d71": "d71_backend"}
D71_NAMES = {param.name for param in d71_config.PARAMETERS}
#: [s] the interpreter's thread switch interval in sim_cell (Python's default 5 ms). Its
#: threads stand in for separate hardware (the Net F/T box, the D71) that never waits for
#: another's: a thread that wants the GIL asks for it after this long. At 5 ms the Net F/T
#: sender's records came 1.4-7 ms late around each /sim_cell/apply_wrench callback.
SWITCH_INTERVAL = 0.0005


class SimCellNode(Node):
    """The simulated cell as a ROS node: owns the robot and the emulators."""

    def __init__(self, overrides: dict[str, object] | None = None, **kwargs) -> None:
        params = [Parameter(k, value=v) for k, v in (overrides or {}).items()]
        super().__init__(NODE_NAME, parameter_overrides=params, **kwargs)
        try:
            given = declare(self, d71_config.PARAMETERS + SENSOR_PARAMETERS, ParameterError)
            values = d71_config.validate_parameters({k: given[k] for k in D71_NAMES})
        except SimCellError as err:
            raise SimCellError(f"sim_cell parameters: {err}") from err
        geometry = d71_config.true_geometry(values)  # controller calibrated to the true arm
        self.robot = SimRobot(np.radians(values["initial_joints_deg"]), nominal=geometry,
                              true=geometry)
        config = D71Config(**{k: values[k] for k in CONFIG_FIELDS})
        # d71_backend "as": the D71 is the shipped ffcell.as under the AS interpreter.
        self.d71 = make_d71(values["d71_backend"], self.robot, values["host"],
                            int(values["d71_port"]), config, values["d71_program"],
                            echo=self.get_logger().info,
                            timing_file=values["d71_timing_file"],
                            recv_priority=int(values["d71_recv_priority"]))
        self.d71.start()
        for name in FAULTS:
            value = values[f"fault.{name}"]
            if value != FAULTS[name][0]:
                self.d71.set_fault(name, value)
        self.netft = None
        self._start_netft(given)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(1.0, self._publish_diagnostics)

    # --- parameters ---------------------------------------------------------------------
    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        # Read-only ones are refused by rclpy before this (their descriptors say so).
        knobs = {}
        try:
            for param in params:
                name = param.name
                if name.startswith("fault.") and name[6:] in FAULTS:
                    continue
                if name in CONFIG_FIELDS:
                    knobs[name] = param.value
                elif name in D71_NAMES:
                    raise SimCellError(f"{name} cannot change while running")
                elif not self._netft_parameter(param, check_only=True):
                    raise SimCellError(f"unknown parameter {name}")
            if knobs:
                self.d71.configure(**knobs)
            for param in params:
                if param.name.startswith("fault.") and param.name[6:] in FAULTS:
                    self.d71.set_fault(param.name[6:], param.value)
                    self.get_logger().warning(f"fault injected: {param.name} = {param.value}")
                elif param.name not in knobs:
                    self._netft_parameter(param, check_only=False)
        except (SimCellError, TypeError, ValueError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        return SetParametersResult(successful=True)

    # --- Net F/T emulator --------------------------------------------------------------
    def _start_netft(self, given: dict[str, object]) -> None:
        """Start the Net F/T emulator and the tool physics on the shared robot.

        ``given``: the declared parameters (:data:`sim_cell.netft_params.SENSOR_PARAMETERS`
        among them); subscribes ``/sim_cell/apply_wrench``.
        """
        from geometry_msgs.msg import WrenchStamped

        from sim_cell.netft_faults import apply_fault
        from sim_cell.netft_params import validate_sensor_parameter
        from sim_cell.netft_server import NetFTEmulator
        from sim_cell.physics import ToolPhysics

        values = {}
        for spec in SENSOR_PARAMETERS:
            try:
                values[spec.name] = validate_sensor_parameter(spec.name, given[spec.name])
            except SimCellError as err:
                raise SimCellError(f"sim_cell parameters: {err}") from err
        v = values
        self.physics = ToolPhysics(
            self.robot.flange_pose, v["tool_weight"], v["tool_com"], v["force_offset"],
            v["moment_offset"], v["sensor_yaw"], v["table_height"], v["table_stiffness"],
            v["tool_tip"])
        host = self.get_parameter("host").value
        self.netft = NetFTEmulator(
            self.physics.wrench_in_sensor, host, int(self.get_parameter("netft_port").value),
            int(self.get_parameter("http_port").value), v["sensor_rate"],
            v["counts_per_force"], v["counts_per_torque"], v["noise"], v["seed"],
            v["netft_buffer_size"], v["netft_force_unit"], v["netft_torque_unit"],
            sender_priority=v["netft_sender_priority"])
        for name in (n for n in v if n.startswith("fault.")):
            apply_fault(self.netft, name, v[name])
        self.netft.start()
        self.get_logger().info(
            f"Net F/T emulator on udp {host}:{self.netft.port}, "
            f"http {host}:{self.netft.http_port}, {v['sensor_rate']:g} Hz")

        def on_wrench(msg: WrenchStamped) -> None:
            f, t = msg.wrench.force, msg.wrench.torque
            if msg.header.frame_id not in ("", "base_link"):
                self.get_logger().warning(
                    f"apply_wrench in frame {msg.header.frame_id!r} ignored: base_link only",
                    throttle_duration_sec=5.0)
                return
            try:
                before = self.physics.external_wrench()
                changed_at = self.physics.set_external_wrench((f.x, f.y, f.z), (t.x, t.y, t.z))
            except SimCellError as err:
                self.get_logger().warning(f"apply_wrench refused: {err}")
                return
            if any(np.any(a != b) for a, b in zip(before, self.physics.external_wrench(),
                                                   strict=True)):
                # When the hand's wrench changed at the tool (a push began or ended), on the
                # wire log's clock: the bench's release time, without its own DDS hop here.
                # The time the change took effect, not of this write (later by up to 5 ms
                # when another thread had the GIL: the records already showed the release).
                self.d71.wire_log.write("EV", "operator " + " ".join(
                    f"{v:.3f}" for v in (f.x, f.y, f.z, t.x, t.y, t.z)), at=changed_at)

        self.create_subscription(WrenchStamped, "/sim_cell/apply_wrench", on_wrench, 10)

    def _netft_status(self) -> DiagnosticStatus:
        stats = self.netft.stats()
        status = DiagnosticStatus(name="sim_cell: Net F/T emulator", hardware_id="sim_netft")
        status.level = DiagnosticStatus.OK
        status.message = (f"streaming to {stats['client'][0]}:{stats['client'][1]}"
                          if stats["client"] else "waiting for a client")
        force, torque = self.physics.external_wrench()
        status.values = [KeyValue(key=k, value=str(stats[k])) for k in sorted(stats)] + [
            KeyValue(key="faults", value=str(self.netft.faults)),
            KeyValue(key="external_force", value=str(force.tolist())),
            KeyValue(key="external_torque", value=str(torque.tolist())),
            KeyValue(key="model_wrench", value=str(self.physics.wrench_in_sensor().tolist())),
        ]
        return status

    def _stop_netft(self) -> None:
        """Stop the Net F/T emulator."""
        if self.netft is not None:
            self.netft.stop()
            self.netft = None

    def _netft_parameter(self, param: Parameter, check_only: bool) -> bool:
        """Apply (or, with ``check_only``, vet) a runtime change of a Net F/T parameter.

        Returns True when the parameter belongs to the Net F/T side (and is acceptable).

        Raises:
            SimCellError: a Net F/T parameter that is out of range or fixed at start.
        """
        from sim_cell.netft_faults import apply_fault
        from sim_cell.netft_params import validate_sensor_parameter

        spec = SENSOR_PARAMETER_NAMES.get(param.name)
        if spec is None:
            return False
        if not spec.live:
            raise SimCellError(f"{param.name} cannot change while running")
        value = validate_sensor_parameter(param.name, param.value)
        if check_only or self.netft is None:
            return True
        if param.name.startswith("fault."):
            apply_fault(self.netft, param.name, value)
            self.get_logger().warning(f"fault injected: {param.name} = {value}")
        elif param.name == "sensor_rate":
            self.netft.set_rate(value)
        elif param.name == "noise":
            self.netft.noise = value
        elif param.name == "table_height":
            self.physics.set_table(value, self.physics.table_stiffness)
        elif param.name == "table_stiffness":
            self.physics.set_table(self.physics.table_height, value)
        return True

    # --- diagnostics --------------------------------------------------------------------
    def _d71_status(self) -> DiagnosticStatus:
        d71 = DiagnosticStatus(name="sim_cell: D71 emulator", hardware_id="sim_d71")
        d71.level = DiagnosticStatus.OK
        d71.message = "client connected" if self.d71.connected() else "waiting for a client"
        q = self.robot.joints()
        d71.values = [
            KeyValue(key="backend", value=self.d71.description),
            KeyValue(key="port", value=str(self.d71.port)),
            KeyValue(key="connections", value=str(self.d71.connections)),
            KeyValue(key="refused_clients", value=str(self.d71.refused_clients)),
            KeyValue(key="protocol_errors", value=str(self.d71.protocol_errors)),
            KeyValue(key="last_completed_id", value=str(self.d71.last_completed_id)),
            KeyValue(key="status_bits", value=str(self.robot.status_bits())),
            KeyValue(key="joints_deg", value=str([round(math.degrees(v), 3) for v in q])),
        ]
        scheduling = getattr(self.d71, "recv_scheduling", None)   # the Python emulator's
        if scheduling is not None:
            d71.values.append(KeyValue(key="recv_scheduling", value=scheduling))
        return d71

    def _publish_diagnostics(self) -> None:
        """One DiagnosticArray a second: the D71 side and the Net F/T side."""
        msg = DiagnosticArray(status=[self._d71_status()])
        if self.netft is not None:
            msg.status.append(self._netft_status())
        msg.header.stamp = self.get_clock().now().to_msg()
        self._diag_pub.publish(msg)

    def destroy_node(self) -> None:
        self._stop_netft()
        self.d71.stop()
        super().destroy_node()


def parse_flags(argv: list[str]) -> dict[str, object]:
    """Return the parameter overrides named by the command-line flags (no ROS args)."""
    parser = argparse.ArgumentParser(prog="python -m sim_cell",
                                     description="The simulated force-feedback cell.")
    parser.add_argument("--host", help="address of both emulators (127.0.0.1)")
    parser.add_argument("--d71-port", type=int, help="D71 emulator TCP port (49200)")
    parser.add_argument("--netft-port", type=int, help="Net F/T RDT UDP port (49152)")
    parser.add_argument("--http-port", type=int, help="Net F/T HTTP port (8049)")
    parser.add_argument("--d71", choices=BACKENDS,
                        help="D71: python emulator, or as: ffcell.as under the AS interpreter")
    args = parser.parse_args(argv)
    return {FLAG_PARAMS[k]: v for k, v in vars(args).items() if v is not None}


def main(args: list[str] | None = None) -> int:
    """Run the simulated cell until SIGINT/SIGTERM; 2 if its parameters are invalid.

    rclpy's own signal handler is not installed: its KeyboardInterrupt fires at any bytecode
    of the main thread, also inside the executor or the thread pool with a lock taken (the
    interpreter's join of the pool's workers at exit then never ends), and it shuts the
    context down while callbacks still run. Here a signal only sets a flag
    (:class:`ff_shutdown.StopSignals`); the spin loop ends, then the executor, the emulators
    (their threads joined), the node and last the context go, within ``CLEANUP_LIMIT``
    (past it every thread's stack goes to the log and the process exits 1).
    """
    enable_stack_dumps()
    sys.setswitchinterval(SWITCH_INTERVAL)
    signals = StopSignals()
    if signals.stopped_early("sim_cell"):
        return 0
    argv = sys.argv if args is None else args
    flags = parse_flags(rclpy.utilities.remove_ros_args(argv)[1:])
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = None
    try:
        node = SimCellNode(flags)
        executor = MultiThreadedExecutor(num_threads=2)
        executor.add_node(node)
        backend = getattr(node.d71, "description", "emulator")
        node.get_logger().info(f"D71 {backend} on {node.d71.host}:{node.d71.port}")
        print("sim_cell ready", flush=True)
        received = signals.spin(executor)
        if received is not None:
            node.get_logger().info(f"{received}: stopping")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except SimCellError as err:
        print(f"sim_cell: {err}", file=sys.stderr, flush=True)
        return 2
    finally:
        signals.start_cleanup(limit=CLEANUP_LIMIT)
        if executor is not None:
            executor.shutdown(timeout_sec=2.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
