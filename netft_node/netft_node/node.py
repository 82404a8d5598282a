"""ROS 2 node ``netft_node``: the ATI Net F/T over RDT, in SI, with diagnostics.

``python -m netft_node [--ros-args --params-file config/cell.yaml -p name:=value]``.

The receiver thread (:class:`netft_node.receiver.NetFTReceiver`) reads the sensor and calls
back into this node from its own thread: records are tared, optionally Kalman-smoothed,
averaged down to ``publish_rate`` and published there, so the executor never waits on the
socket or on the record rate. The executor serves ``/netft/bias`` and the 1 Hz diagnostics.

Topics: ``/netft/wrench`` (geometry_msgs/WrenchStamped, ``frame_id``, N and N·m),
``/netft/wrench_filtered`` (when ``kalman.enabled``), ``/diagnostics``. Service:
``/netft/bias`` (std_srvs/Trigger).
"""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from ff_cdr import CdrError, WrenchStampedPacker
from ff_params.ros import declare as declare_parameters
from ff_shutdown import CLEANUP_LIMIT, StopSignals, enable_stack_dumps
from netft_node import params as P
from netft_node import rdt, trace
from netft_node.batches import RawBatch, WrenchBatch
from netft_node.calibration import Calibration, fetch_calibration
from netft_node.cdr import row_stamps
from netft_node.errors import CalibrationError, NetFTError, ParameterError
from netft_node.kalman import WrenchKalman
from netft_node.receiver import NetFTReceiver
from netft_node.routing import BatchRouter
from netft_node.wakeups import WakeMargin

NODE_NAME = "netft_node"


class NetFTNode(Node):
    """The sensor node (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        # Typed, with the ranges ROS enforces and shows; read-only: fixed at start.
        self.p = P.validate(declare_parameters(self, P.PARAMETERS, ParameterError))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        p = self.p
        self._lock = threading.Lock()
        self._calibration: Calibration | None = None
        self._calibration_error = ""
        self._rate = 0.0
        self._stale = True
        self._stale_since = time.monotonic()
        self._ever_fresh = False
        self._last_level = None
        # The wrench topics are published as serialized CDR (one struct call per message,
        # ff_cdr); subscribers receive ordinary WrenchStamped messages.
        try:
            self._packer = WrenchStampedPacker(p.frame_id)
        except CdrError as err:
            raise ParameterError(f"frame_id: {err}") from err
        self._trace = trace.from_env()        # None unless benchmarking
        # ROS time is the system clock unless use_sim_time (fixed at start, like every
        # parameter of this node): then the stamp is one time_ns() call, not a Time object.
        self._system_clock = not self.get_parameter("use_sim_time").value
        # Decimation, tare, Kalman and the faulty records' drop: the ROS-free part of the
        # receiver thread's work; this node is its sink (publishes, logs).
        self._router = BatchRouter(
            self, p.publish_faulty,
            time.time_ns if self._system_clock else lambda: self.get_clock().now().nanoseconds)
        self._pub = self.create_publisher(WrenchStamped, "/netft/wrench", 10)
        self._fpub = (self.create_publisher(WrenchStamped, "/netft/wrench_filtered", 10)
                      if p.kalman.enabled else None)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        # What the published wrench has had subtracted (software tare, or the reading a
        # hardware bias removed): consumers whose models describe the raw sensor (the
        # control node's mounting offsets) add it back. Latched for late joiners.
        self._bias_pub = self.create_publisher(
            WrenchStamped, "/netft/bias_offset",
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self._publish_bias_offset(np.zeros(6))
        self.create_service(Trigger, "/netft/bias", self._on_bias,
                            callback_group=ReentrantCallbackGroup())
        self.create_timer(1.0, self._publish_diagnostics,
                          callback_group=MutuallyExclusiveCallbackGroup())
        self.receiver = NetFTReceiver(
            p.sensor_host, p.rdt_port, self._calibrate, self, p.receive_timeout,
            p.restart_min, p.restart_max, buffered=p.buffered)
        self.receiver.stamp_arrivals = self._trace is not None
        self.receiver.margin = WakeMargin(ceiling_s=p.wake_margin_max)
        self.receiver.wake_lead = p.wake_lead
        self.get_logger().info(
            f"Net F/T at {p.sensor_host}:{p.rdt_port}, calibration "
            + (f"from http://{p.sensor_host}:{p.http_port}/netftapi2.xml"
               if p.use_http_calibration else "from parameters")
            + f", publish_rate {p.publish_rate:g} Hz, kalman "
            + ("on" if p.kalman.enabled else "off")
            + f", SO_RCVBUF {self.receiver.rcvbuf} bytes")
        self.receiver.start()

    # --- calibration (receiver thread) -------------------------------------------------
    def _calibrate(self) -> Calibration:
        p = self.p
        if p.use_http_calibration:
            cal = fetch_calibration(p.sensor_host, p.http_port, p.http_timeout)
        else:
            cal = Calibration(p.counts_per_force, p.counts_per_torque,
                              rdt_rate=p.sensor_rate or None, source="parameters")
        rate = p.sensor_rate or cal.rdt_rate or 0.0
        if not rate and (p.publish_rate > 0 or p.kalman.enabled):
            raise CalibrationError(
                f"{cal.source} gives no comrdtrate and sensor_rate is 0: the record rate is "
                "needed for publish_rate and the Kalman filter")
        if p.publish_rate > rate > 0:
            raise CalibrationError(
                f"publish_rate {p.publish_rate:g} Hz above the sensor's {rate:g} Hz")
        return cal

    def on_calibration(self, calibration: Calibration | None, error: str | None) -> None:
        p = self.p
        if calibration is None:
            self.get_logger().error(f"calibration unavailable, retrying: {error}",
                                    throttle_duration_sec=5.0)
            with self._lock:
                self._calibration_error = error or ""
            self._maybe_publish_diagnostics()
            return
        rate = p.sensor_rate or calibration.rdt_rate or 0.0
        factor = max(1, round(rate / p.publish_rate)) if p.publish_rate > 0 else 1
        kalman = None
        if p.kalman.enabled:
            k = p.kalman
            kalman = WrenchKalman(rate, k.model, k.process_noise_force, k.process_noise_torque,
                                  k.measurement_noise_force, k.measurement_noise_torque)
        with self._lock:
            self._calibration, self._calibration_error, self._rate = calibration, "", rate
            self._router.configure(factor, kalman)
            self.receiver.record_rate = rate
        self.get_logger().info(f"calibration: {calibration.describe()}; "
                               f"publishing every {factor} record(s)")

    # --- data (receiver thread) ----------------------------------------------------------
    def on_raw_batch(self, batch: RawBatch) -> None:
        if not self.context.ok():
            return  # shutting down (SIGINT shuts the context before destroy_node runs)
        try:
            self._router.on_raw_batch(batch)
        except _rclpy.RCLError:
            if self.context.ok():
                raise

    def on_batch(self, batch: WrenchBatch) -> None:
        if not self.context.ok():
            return
        try:
            self._router.on_batch(batch)
        except _rclpy.RCLError:
            if self.context.ok():
                raise

    def records_wanted(self) -> int:
        """Records still needed to complete the next published average (the receiver
        sleeps until they are due); 0 (no preference) when every record is published."""
        return self._router.records_wanted()

    # --- the router's sink (receiver thread) --------------------------------------------
    def publish_wrench(self, rows: list[list[float]], stamp_ns: int, factor: int,
                       arrival_ns: int) -> None:
        self._publish_rows(self._pub, rows, stamp_ns, factor)
        if self._trace is not None:
            self._trace.published(arrival_ns, stamp_ns, time.time_ns())

    def publish_filtered(self, rows: list[list[float]], stamp_ns: int, factor: int) -> None:
        self._publish_rows(self._fpub, rows, stamp_ns, factor)

    def report_faulty(self, status: int) -> None:
        self.get_logger().error(
            f"sensor status {rdt.describe_status(status)}: records not published",
            throttle_duration_sec=2.0)
        self._maybe_publish_diagnostics()

    def start_tare_taken(self, offset: np.ndarray) -> None:
        self._publish_bias_offset(offset)

    def _publish_rows(self, pub, values: list[list[float]], stamp_ns: int, factor: int
                      ) -> None:
        """Publish m rows of six values, the newest stamped ``stamp_ns``, the older ones an
        average (``factor`` records) apart before it."""
        pack = self._packer.pack
        if len(values) == 1:       # the usual batch: one average, stamped when it was read
            pub.publish(pack(stamp_ns, values[0]))
            return
        period_ns = factor * 1e9 / self._rate if self._rate else 0.0
        for stamp, row in zip(row_stamps(stamp_ns, len(values), period_ns), values,
                              strict=True):
            pub.publish(pack(stamp, row))

    def on_stale(self, silence: float) -> None:
        with self._lock:
            self._stale, self._stale_since = True, time.monotonic() - silence
            self._router.clear()  # on_stale runs in the receiver thread, as the filter
        self._router.tare.cancel()
        self.get_logger().error(
            f"no record from {self.p.sensor_host}:{self.p.rdt_port} for {silence:.3f} s: "
            "data stale, nothing published, re-requesting the stream",
            throttle_duration_sec=5.0)
        self._maybe_publish_diagnostics(force=True)

    def on_fresh(self) -> None:
        with self._lock:
            self._stale = False
            self._ever_fresh = True
        self.get_logger().info("records arriving: data fresh")
        self._maybe_publish_diagnostics(force=True)
        # Once, when data first arrives; again if staleness cut that tare short.
        if self.p.bias_on_start and self._router.tare_on_start(self.p.bias_samples):
            self.get_logger().info(f"bias_on_start: tare over {self.p.bias_samples} records")

    # --- parameters ---------------------------------------------------------------------
    def _on_set_parameters(self, changes) -> SetParametersResult:
        # Every parameter is read once at start: a change is refused, an out-of-range one
        # with the value and the limit (not silently stored and ignored).
        values = {s.name: self.get_parameter(s.name).value for s in P.PARAMETERS}
        values.update({c.name: c.value for c in changes if c.name in values})
        try:
            P.validate(values)
        except ParameterError as err:
            return SetParametersResult(successful=False, reason=str(err))
        names = ", ".join(c.name for c in changes)
        return SetParametersResult(successful=False, reason=f"{names}: netft_node parameters "
                                                            "are fixed at start; restart the node")

    # --- bias service (executor) -------------------------------------------------------
    def _on_bias(self, request: Trigger.Request, response: Trigger.Response):
        p = self.p
        with self._lock:
            stale, rate = self._stale, self._rate
        if stale or self._calibration is None:
            response.success = False
            response.message = "no fresh data from the sensor: bias not taken"
            return response
        if p.hardware_bias:
            try:
                self.receiver.hardware_bias()
            except NetFTError as err:
                response.success, response.message = False, str(err)
                return response
            self._router.tare.clear()
            self._router.reset_kalman_next()  # the output jumps: restart the filter at rest
            # What the box removed is not reported by RDT: consumers are told no software
            # tare is active; a model of raw readings must be recalibrated after this.
            self._publish_bias_offset(np.zeros(6))
            response.success = True
            response.message = ("hardware bias (RDT 0x0042) sent; software tare cleared "
                                "(recalibrate the tool offsets: the box's bias is not known)")
            self.get_logger().warning(response.message)
            return response
        tare = self._router.tare
        done = tare.request(p.bias_samples)
        timeout = p.bias_samples / max(rate, 1.0) + 2 * p.receive_timeout + 0.5
        if not done.wait(timeout):
            tare.cancel()
            response.success = False
            response.message = (f"tare of {p.bias_samples} records not complete within "
                                f"{timeout:.2f} s: kept the previous one")
            return response
        offset = tare.offset
        self._publish_bias_offset(offset)
        response.success = True
        response.message = (f"tare over {p.bias_samples} records: force "
                            f"{np.round(offset[:3], 4).tolist()} N, torque "
                            f"{np.round(offset[3:], 5).tolist()} N·m")
        self.get_logger().info(response.message)
        return response

    def _publish_bias_offset(self, offset: np.ndarray) -> None:
        msg = WrenchStamped()
        msg.header.frame_id = self.p.frame_id
        msg.header.stamp = self.get_clock().now().to_msg()
        w = msg.wrench
        w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z = (
            float(v) for v in offset)
        self._bias_pub.publish(msg)

    # --- diagnostics -------------------------------------------------------------------
    def _maybe_publish_diagnostics(self, force: bool = False) -> None:
        level, _ = self._level()
        if force or level != self._last_level:
            self._publish_diagnostics()

    def _level(self) -> tuple[int, str]:
        s = self.receiver.stats()
        with self._lock:
            cal, cal_err, stale = self._calibration, self._calibration_error, self._stale
            since = self._stale_since
        if not self.receiver.running:
            return DiagnosticStatus.ERROR, "receiver thread stopped: no data (see the log)"
        if cal is None:
            return DiagnosticStatus.ERROR, f"calibration unavailable: {cal_err or 'pending'}"
        if stale:
            return (DiagnosticStatus.ERROR,
                    f"stale: no record for {time.monotonic() - since:.2f} s")
        severity = rdt.status_severity(s.last_status)
        if severity is rdt.Severity.ERROR:
            sat = " SATURATED" if s.last_status & rdt.STATUS_SATURATION else ""
            return (DiagnosticStatus.ERROR,
                    f"sensor fault{sat}: {rdt.describe_status(s.last_status)}")
        if severity is rdt.Severity.WARNING:
            return (DiagnosticStatus.WARN,
                    f"sensor warning: {rdt.describe_status(s.last_status)}")
        return DiagnosticStatus.OK, f"streaming {s.rate:.0f} Hz"

    def _publish_diagnostics(self) -> None:
        if not self.context.ok():
            return
        level, message = self._level()
        s = self.receiver.stats()
        worst = self.receiver.reset_worst_status() | s.last_status
        router = self._router
        with self._lock:
            self._last_level = level
            rate = self._rate
        with router.lock:
            dropped = router.dropped_faulty
        published, filtered = router.published, router.published_filtered
        p = self.p
        status = DiagnosticStatus(name="netft_node: Net F/T sensor",
                                  hardware_id=f"netft@{p.sensor_host}:{p.rdt_port}")
        status.level, status.message = level, message
        values = {
            "packets": s.datagrams, "records": s.records, "lost": s.lost,
            "reordered": s.reordered, "duplicated": s.duplicated,
            "bad_datagrams": s.bad_datagrams, "last_bad_datagram": s.last_bad,
            "stream_requests": s.stream_requests, "refused": s.refused,
            "stale": s.stale, "record_rate_hz": round(s.rate, 1),
            "due_wakes": s.due_wakes, "early_wakes": s.early_wakes,
            "lead_wakes": s.lead_wakes, "late_sleeps": s.late_sleeps,
            "wake_lateness_ms": round(1e3 * self.receiver.lateness.seconds, 3),
            "wake_margin_records": round(self.receiver.margin.records, 2),
            "status": f"0x{s.last_status:08x}", "status_seen": rdt.describe_status(worst),
            "saturated": bool(worst & rdt.STATUS_SATURATION),
            "faults": ",".join(rdt.decode_status(worst)),
            "records_not_published_faulty": dropped, "published": published,
            "published_filtered": filtered, "publish_rate_hz": p.publish_rate,
            "sensor_rate_hz": rate, "tare": np.round(router.tare.offset, 5).tolist(),
            "calibration": s.calibration.describe() if s.calibration else s.calibration_error,
        }
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        try:
            self._diag_pub.publish(msg)
        except _rclpy.RCLError:
            if self.context.ok():
                raise

    def destroy_node(self) -> None:
        self.receiver.stop()
        if self._trace is not None:
            self._trace.close()
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run netft_node until SIGINT/SIGTERM; 2 if its parameters are invalid.

    rclpy's own signal handler is not installed: it shuts the context down at the signal,
    while the receiver thread still publishes, and its KeyboardInterrupt fires at any
    bytecode of the main thread, also inside the executor with a lock taken. Here a signal
    only sets a flag (:class:`ff_shutdown.StopSignals`); the spin loop ends, then the
    executor, the receiver (in ``destroy_node``), the node and last the context go.
    """
    enable_stack_dumps()
    signals = StopSignals()
    if signals.stopped_early("netft_node"):
        return 0
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = None
    try:
        try:
            node = NetFTNode()
        except (ParameterError, NetFTError, InvalidParameterTypeException,
                InvalidParameterValueException) as err:
            # rclpy refuses a value outside the declared range (or of the wrong type) at
            # declaration: the same clear refusal as the package's own validation.
            print(f"netft_node: refusing to start: {err}", file=sys.stderr, flush=True)
            return 2
        executor = MultiThreadedExecutor(num_threads=2)
        executor.add_node(node)
        print("netft_node ready", flush=True)
        received = signals.spin(executor)
        if received is not None:
            node.get_logger().info(f"{received}: stopping")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signals.start_cleanup(limit=CLEANUP_LIMIT)
        if executor is not None:
            executor.shutdown(timeout_sec=2.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
