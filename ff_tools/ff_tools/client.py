"""rclpy client of the running cell: status, force-feedback goals, bias, moves, sim pushes.

Used by ``ffctl.py`` (one command per process), ``bringup.py`` (the live status line),
``demo.py`` (a scripted experiment) and, through :class:`ff_tools.operator.Operator`, by the
closed-loop tests and benchmarks. The node spins in a background thread of its own executor
and context, so callers use plain blocking calls with timeouts.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections import deque
from collections.abc import Iterator

import numpy as np
import rclpy
from action_msgs.msg import GoalInfo, GoalStatusArray
from action_msgs.srv import CancelGoal
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ff_control.action_client import LockedActionClient as ActionClient
from ff_interfaces.action import ForceFeedback, Move
from ff_interfaces.msg import ControllerStatus, JointMoments
from ff_tools.processes import check_stop

from .cell_state import CellState, rejection_reason, stamp_seconds, status_line
from .goals import (
    MODES,
    MOMENT_KEYS,
    REASONS,
    SETPOINT_KEYS,
    make_goal,
    parse_setpoint,
    torque_for_moments,
)

# The names of the modules split from this one, kept importable from here.
__all__ = ["CANCEL_SERVICE", "FF_STATUS", "FORCE_FEEDBACK", "MODES", "MOMENT_KEYS",
           "PUSH_MATCH_TIMEOUT", "REASONS", "REJECTED_KEY", "REJECTION_WAIT", "SETPOINT_KEYS",
           "SIM_NODE", "CellClient", "CellClientError", "CellState", "make_goal",
           "parse_setpoint", "rejection_reason", "stamp_seconds", "status_line",
           "torque_for_moments"]

FORCE_FEEDBACK = "/force_feedback"
CANCEL_SERVICE = "/force_feedback/_action/cancel_goal"

#: ff_control's /diagnostics status of its goals and the key of the last rejection's reason
#: (rclpy's goal response carries no reason: ff_control publishes it there, ff_control.node).
FF_STATUS, REJECTED_KEY = "ff_control: force feedback", "last goal rejected"
#: [s] how long a rejected goal waits for that status (ff_control publishes it every
#: ``diagnostics_period``, 1 s in config/cell.yaml).
REJECTION_WAIT = 3.0
SIM_NODE = "sim_cell"      # the node that takes /sim_cell/apply_wrench (sim_cell.node)
PUSH_MATCH_TIMEOUT = 10.0  # [s] push() waits this long for a subscriber; close() for acks


class CellClientError(RuntimeError):
    """A call to the cell that failed or timed out."""



class CellClient:
    """A node of its own (context, executor thread) talking to the cell.

    Args:
        name: node name.
        watch_sensor: also count /netft/wrench messages (for the sensor rate).
        watch_details: also keep /ff_control/wrench_compensated and reduced_moments (each
            at the sensor's rate: leave off when not shown).
        depth: queue depth of the state subscriptions (deeper for a client that keeps every
            sample, see :meth:`_received`).
    """

    def __init__(self, name: str = "cell_client", watch_sensor: bool = False,
                 watch_details: bool = False, depth: int = 10) -> None:
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=rclpy.SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context)
        self.state = CellState()
        self._lock = threading.Lock()
        best_effort = QoSProfile(depth=depth, reliability=ReliabilityPolicy.BEST_EFFORT)
        sub = self.node.create_subscription
        sub(ControllerStatus, "/kawasaki/status", self._set("controller"), best_effort)
        sub(JointState, "/joint_states", self._set("joints"), best_effort)
        sub(PoseStamped, "/flange_pose", self._set("flange"), best_effort)
        sub(WrenchStamped, "/ff_control/wrench_base", self._set("wrench_base"), best_effort)
        if watch_details:
            sub(WrenchStamped, "/ff_control/wrench_compensated",
                self._set("wrench_compensated"), best_effort)
            sub(JointMoments, "/ff_control/reduced_moments", self._set("moments"), best_effort)
        sub(GoalStatusArray, f"{FORCE_FEEDBACK}/_action/status",
            lambda msg: setattr(self.state, "goals", list(msg.status_list)), 10)
        if watch_sensor:
            sub(WrenchStamped, "/netft/wrench",
                lambda _msg: self.state.sensor_times.append(time.monotonic()),
                QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
        self._rejections: deque[tuple[float, str]] = deque(maxlen=20)
        sub(DiagnosticArray, "/diagnostics", self._on_diagnostics_report, 10)
        self.ff = ActionClient(self.node, ForceFeedback, FORCE_FEEDBACK)
        self.move_client = ActionClient(self.node, Move, "/kawasaki/move")
        self.cancel_client = self.node.create_client(CancelGoal, CANCEL_SERVICE)
        self.push_pub = self.node.create_publisher(WrenchStamped, "/sim_cell/apply_wrench", 10)
        self._pushes_unacked = False
        self._push_delivered = False       # a push of this client was acknowledged once
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, name=f"{name}-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        # close() shuts the context down under the executor; whatever it raises then is moot.
        with contextlib.suppress(Exception):
            self.executor.spin()

    def _set(self, attribute: str):
        return lambda msg: self._received(attribute, msg)

    def _received(self, attribute: str, msg) -> None:
        """Keep ``msg`` as the latest of ``attribute`` (a subclass may also record it)."""
        setattr(self.state, attribute, msg)

    def _on_diagnostics_report(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == FF_STATUS:
                why = next((kv.value for kv in status.values if kv.key == REJECTED_KEY), "")
                self._rejections.append((stamp_seconds(msg.header.stamp), why))

    def close(self) -> None:
        """Deliver the pushes still unacknowledged, shut the node down, join the thread."""
        if self._pushes_unacked:
            # A client closed right after its last push would otherwise take that push with
            # it (the demo's last release was missing from its bag). Waited for here, once,
            # not per push: Fast DDS acknowledges on its heartbeat, every 3 s by default.
            if not self.push_pub.wait_for_all_acked(Duration(seconds=PUSH_MATCH_TIMEOUT)):
                self.node.get_logger().warning(
                    "closing with a push on /sim_cell/apply_wrench not acknowledged by every "
                    f"subscriber within {PUSH_MATCH_TIMEOUT:.0f} s")
            self._pushes_unacked = False
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.context.try_shutdown()
        self._thread.join(2.0)

    def __enter__(self) -> CellClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- waiting ------------------------------------------------------------------------------

    @staticmethod
    def wait_future(future, timeout: float, what: str):
        """Wait for a future (the executor thread completes it) and return its result.

        Raises:
            CellClientError: no answer within ``timeout`` [s].
        """
        deadline = time.monotonic() + timeout
        while not future.done():
            check_stop()    # a tool's deferred Ctrl-C (stop_on_signals) ends the wait here
            if time.monotonic() > deadline:
                raise CellClientError(f"{what}: no answer within {timeout:.1f} s")
            time.sleep(0.01)
        if future.exception() is not None:
            raise CellClientError(f"{what}: {future.exception()}")
        return future.result()

    def wait_for(self, predicate, timeout: float, what: str) -> None:
        """Poll ``predicate`` until true.

        Raises:
            CellClientError: still false after ``timeout`` [s].
        """
        deadline = time.monotonic() + timeout
        while not predicate():
            check_stop()
            if time.monotonic() > deadline:
                raise CellClientError(f"{what}: not within {timeout:.1f} s")
            time.sleep(0.02)

    def wait_connected(self, timeout: float = 20.0) -> None:
        """Wait until the bridge reports the controller connected and wrenches arrive."""
        self.wait_for(lambda: self.state.controller is not None and
                      self.state.controller.connected, timeout, "controller connected")
        self.wait_for(lambda: self.state.wrench_base is not None, timeout,
                      "compensated wrench on /ff_control/wrench_base")

    # -- force feedback ------------------------------------------------------------------------

    def start_feedback(self, goal: ForceFeedback.Goal, feedback_callback=None,
                       timeout: float = 10.0):
        """Send a ForceFeedback goal; return its goal handle once accepted.

        Raises:
            CellClientError: no server, no answer, or the goal was rejected (with ff_control's
                reason from /diagnostics, :meth:`rejection`).
        """
        if not self.ff.wait_for_server(timeout_sec=timeout):
            raise CellClientError(f"no {FORCE_FEEDBACK} action server within {timeout:.0f} s"
                                  " (is ff_control running?)")
        handle = self.wait_future(self.ff.send_goal_async(goal, feedback_callback),
                                  timeout, "send goal")
        if not handle.accepted:
            raise CellClientError(f"force-feedback goal rejected: {self.rejection(time.time())}")
        return handle

    def rejection(self, rejected_at: float, wait: float = REJECTION_WAIT) -> str:
        """Why ff_control rejected a goal whose rejection arrived at ``rejected_at`` [s,
        system clock]: the "last goal rejected" of its first /diagnostics report stamped
        after that (:func:`rejection_reason`), waited for up to ``wait`` [s]."""
        deadline = time.monotonic() + wait
        while True:
            why = rejection_reason(list(self._rejections), rejected_at)
            if why is not None:
                return why
            if time.monotonic() >= deadline:
                return (f"ff_control published no reason on /diagnostics within {wait:.1f} s "
                        f"(its log says why: 'force-feedback goal rejected: ...')")
            time.sleep(0.02)

    def result(self, handle, timeout: float):
        """Wait for a goal's result; return (status, result)."""
        wrapped = self.wait_future(handle.get_result_async(), timeout, "goal result")
        return wrapped.status, wrapped.result

    def cancel_all(self, timeout: float = 5.0) -> int:
        """Cancel every force-feedback goal (zero goal id and stamp: cancel all).

        Works from any process, unlike cancelling through a goal handle.

        Returns:
            The number of goals the server agreed to cancel.
        """
        if not self.cancel_client.wait_for_service(timeout_sec=timeout):
            raise CellClientError(f"no {CANCEL_SERVICE} within {timeout:.0f} s")
        request = CancelGoal.Request(goal_info=GoalInfo())
        response = self.wait_future(self.cancel_client.call_async(request), timeout, "cancel")
        if response.return_code not in (CancelGoal.Response.ERROR_NONE,
                                        CancelGoal.Response.ERROR_UNKNOWN_GOAL_ID):
            raise CellClientError(f"cancel refused (return code {response.return_code})")
        return len(response.goals_canceling)

    # -- services, moves, the simulated operator ------------------------------------------

    def trigger(self, service: str, timeout: float = 10.0) -> Trigger.Response:
        """Call a std_srvs/Trigger service and return the response."""
        client = self.node.create_client(Trigger, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise CellClientError(f"no service {service} within {timeout:.0f} s")
            return self.wait_future(client.call_async(Trigger.Request()), timeout, service)
        finally:
            self.node.destroy_client(client)

    def move(self, kind: int, target: list[float], timeout: float = 0.0,
             feedback_callback=None):
        """Run a Move goal (kind: Move.Goal.KIND_*; target in m and rad); return its result."""
        if not self.move_client.wait_for_server(timeout_sec=10.0):
            raise CellClientError("no /kawasaki/move action server (is the bridge running?)")
        goal = Move.Goal(kind=kind, target=[float(v) for v in target], timeout=float(timeout))
        handle = self.wait_future(self.move_client.send_goal_async(goal, feedback_callback),
                                  10.0, "send move")
        if not handle.accepted:
            raise CellClientError("move goal rejected")
        limit = (timeout if timeout > 0 else 30.0) + 10.0
        return self.wait_future(handle.get_result_async(), limit, "move result").result

    def push(self, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)) -> None:
        """Apply an operator's wrench to the simulated tool (base_link; zeros release it)."""
        msg = WrenchStamped()
        msg.header.frame_id = "base_link"
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = map(float, force)
        msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = map(float, torque)
        # A message published before DDS has matched the publisher with sim_cell's
        # subscription is lost (volatile QoS), and a push lost is a test that waits in vain.
        # A recorder's subscription alone does not do: sim_cell's must be in the graph and
        # every subscription there matched.
        deadline = time.monotonic() + PUSH_MATCH_TIMEOUT
        while not self._push_matched():
            if time.monotonic() > deadline:
                raise CellClientError("no sim_cell subscriber matched on "
                                      f"/sim_cell/apply_wrench after {PUSH_MATCH_TIMEOUT:.0f} "
                                      "s: is sim_cell running?")
            time.sleep(0.02)
        # Reliable: delivered to sim_cell (and a recorder) without waiting here for the ack,
        # which comes on the writer's next heartbeat (3 s): close() waits for it instead.
        self.push_pub.publish(msg)
        self._pushes_unacked = True
        if not self._push_delivered:
            # The first one only: the writer sees the match before the subscriber knows the
            # writer, and data from a writer it does not know yet is dropped and re-sent on
            # the next heartbeat (a bench push arrived after its own release). Once one push
            # is acknowledged, both ends know each other.
            if not self.push_pub.wait_for_all_acked(Duration(seconds=PUSH_MATCH_TIMEOUT)):
                raise CellClientError("the first push on /sim_cell/apply_wrench was not "
                                      "acknowledged by every subscriber within "
                                      f"{PUSH_MATCH_TIMEOUT:.0f} s")
            self._push_delivered = True
            self._pushes_unacked = False

    def _push_matched(self) -> bool:
        if self._push_delivered:
            return self.push_pub.get_subscription_count() > 0
        subs = self.node.get_subscriptions_info_by_topic("/sim_cell/apply_wrench")
        return (any(info.node_name == SIM_NODE for info in subs)
                and self.push_pub.get_subscription_count() >= len(subs))

    def prime_push(self) -> None:
        """Publish a zero wrench (no push) and wait until every subscriber acknowledged it.

        After it, pushes reach sim_cell at once: call it before timing pushes (the bench).
        """
        self.push()

    def set_parameters(self, node: str, values: dict[str, float | bool | str | list[float]],
                       timeout: float = 10.0, check: bool = True) -> list[SetParametersResult]:
        """Set parameters of another node through its set_parameters service.

        Values keep their Python type (an int stays an integer parameter), except that a list
        holding a float is sent as a double array.

        Args:
            check: raise on a refused value (else the caller reads the results).

        Returns:
            One SetParametersResult per value, in order.

        Raises:
            CellClientError: no service, no answer, or (``check``) a value refused, with the
                node's reason.
        """
        client = self.node.create_client(SetParameters, f"/{node}/set_parameters")
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise CellClientError(f"no /{node}/set_parameters within {timeout:.0f} s")
            request = SetParameters.Request(
                parameters=[Parameter(k, value=_param_value(v)).to_parameter_msg()
                            for k, v in values.items()])
            response = self.wait_future(client.call_async(request), timeout, "set_parameters")
            results = list(response.results)
            for (name, value), result in zip(values.items(), results, strict=True):
                if check and not result.successful:
                    raise CellClientError(f"{node} refused {name}={value}: {result.reason}")
            return results
        finally:
            self.node.destroy_client(client)

    @contextlib.contextmanager
    def table(self, height: float) -> Iterator[None]:
        """A table in the simulated cell, its surface at ``height`` [m] (base z), while the
        ``with`` block runs; gone again (table_height NaN) when it ends, also on an error.

        Raises:
            CellClientError: sim_cell refused the height (or did not answer).
        """
        self.set_parameters("sim_cell", {"table_height": float(height)}, check=True)
        try:
            yield
        finally:
            self.set_parameters("sim_cell", {"table_height": math.nan})


    def get_parameters(self, node: str, names: list[str], timeout: float = 10.0
                       ) -> dict[str, object]:
        """Return {name: value} of parameters of another node (None: not set there).

        Raises:
            CellClientError: no service or no answer.
        """
        client = self.node.create_client(GetParameters, f"/{node}/get_parameters")
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise CellClientError(f"no /{node}/get_parameters within {timeout:.0f} s")
            response = self.wait_future(client.call_async(GetParameters.Request(names=names)),
                                        timeout, "get_parameters")
            return {name: Parameter.from_parameter_msg(ParameterMsg(name=name, value=value)).value
                    for name, value in zip(names, response.values, strict=True)}
        finally:
            self.node.destroy_client(client)

    def current_joints(self) -> np.ndarray:
        """The joints [rad] of the last /joint_states (6,).

        Raises:
            CellClientError: none received yet.
        """
        msg = self.state.joints
        if msg is None or len(msg.position) != 6:
            raise CellClientError("no /joint_states yet")
        return np.array(msg.position, dtype=float)


def _param_value(value):
    # rclpy infers the type from the value; a list with any float is a double array.
    if isinstance(value, (list, tuple)):
        if any(isinstance(v, float) for v in value):
            return [float(v) for v in value]
        return list(value)
    return value
