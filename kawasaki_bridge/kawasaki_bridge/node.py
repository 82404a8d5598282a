"""ROS 2 node ``kawasaki_bridge``: the D71 link as topics, an action and services.

Publishes ``/joint_states`` (joint_1..joint_6), ``/flange_pose`` (base_link, ZYZ O, A, T as
a quaternion), ``/kawasaki/status`` (ff_interfaces/ControllerStatus) and ``/diagnostics``;
serves the ``/kawasaki/move`` action (ff_interfaces/Move), ``/kawasaki/hold``
(std_srvs/Trigger: Com 9 now) and ``/kawasaki/controller_loop`` (ff_interfaces/ControllerLoop:
gains as Com 6, then Com 7); streams ``/kawasaki/controller_wrench`` (WrenchStamped,
base_link) to the controller as Com 4. Targets outside the joint limits or the reach are
refused before anything goes on the wire. Speed parameters go out as Com 5 on every
connection and whenever they change.

Socket reads are in :class:`~kawasaki_bridge.client.D71Client`'s thread; callbacks never
block on the socket (a send writes 63 bytes without blocking, or queues them) and wait on
events. One node: ``/kawasaki/move``'s requests and the ``/kawasaki/controller_wrench``
stream (500 Hz in the controller-side loop) are taken on a thread of their own
(``bridge-loop``, :meth:`BridgeNode.start_loop`), off the node's MultiThreadedExecutor,
whose wake-up and wait-set rebuild over every entity used to hold each goal request and
could not keep up with the stream; the goals are followed on threads of their own.
``/kawasaki/hold`` has a wait set and a thread of its own (``bridge-hold``): its Com 9 goes
out as the request is taken, never behind a goal's target check, and its answer, which waits
for the D71's reply, is sent from another thread.
"""

from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import CancelResponse, GoalResponse
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ff_interfaces.action import Move
from ff_interfaces.msg import ControllerStatus
from ff_interfaces.srv import ControllerLoop
from ff_params.ros import declare as declare_parameters
from ff_shutdown import CLEANUP_LIMIT, SIGNAL_POLL, StopSignals, enable_stack_dumps
from kawasaki_bridge import limits, trace
from kawasaki_bridge import params as bridge_params
from kawasaki_bridge import protocol as p
from kawasaki_bridge.client import CommandHandle, ControllerState, D71Client
from kawasaki_bridge.errors import BridgeError, ConnectionLostError, EncodeError, LimitError
from kawasaki_bridge.move_server import Apart, EntityLoop, GoalThreads, OwnThreadsActionServer

NODE_NAME = "kawasaki_bridge"
SERVICE_REPLY_TIMEOUT = 1.0  # [s] a service waits this long for the controller's replies
FEEDBACK_PERIOD = 0.1  # [s] Move feedback while waiting
CANCEL_STATE_WAIT = 0.5  # [s] a cancelled goal waits this long for rclpy's CANCELING state
#: Motion commands on the controller at most: the running one plus one waiting (DESIGN.md,
#: streaming relative moves). A further Move goal ends at once with reply code 4 (busy).
QUEUE_DEPTH = 2
RELATIVE_KINDS = (p.Com.MOVE_JOINTS_REL, p.Com.MOVE_FLANGE_REL)
#: [s] a finished Move goal's result is kept this long. Every client asks for the result as
#: soon as its goal is accepted (ff_control, ff_tools.client), so it is answered at the goal's
#: end. Each kept goal is listed in every /kawasaki/move/_action/status message (one per
#: goal state change): at 10-50 increments/s, rclpy's default 900 s (or 30 s) made that
#: thousands of GoalStatus entries that every action client decodes several times per goal.
#: 3 s still kept ~115 at 38 goals/s: 16 % of ff_control's samples went to decoding them
#: (EXEC's py-spy, session 4). A request later than this gets STATUS_UNKNOWN at once.
RESULT_TIMEOUT = 1.0
#: A move is checked again when another was sent during its target check (it then queues
#: behind that one); after this many attempts it ends busy.
CHECK_ATTEMPTS = 3
HELD_IN_CHECK = "held (Com 9)"   # a move whose check a hold overtook: expected, not an error
#: A goal accepted without its goal callback's check and send on the same thread: refused.
NOT_ITS_THREAD = "its goal callback did not run on this thread"
#: [s] Python's GIL switch interval in the bridge process (main): a thread that wants the GIL
#: asks for it after this long (Python's default 5 ms). The bridge-hold thread waking for a
#: hold, and again after its write, waited ~4-5 ms for the GIL behind the node's other
#: threads in bench_release's slowest holds (the Com 9's socket arrival 3.3-4.6 ms before its
#: write stamp).
SWITCH_INTERVAL = 0.0005
_PACKETS = {p.Com.MOVE_POSE: p.MovePose, p.Com.MOVE_JOINTS: p.MoveJoints,
            p.Com.MOVE_JOINTS_REL: p.MoveJointsRelative,
            p.Com.MOVE_FLANGE_REL: p.MoveFlangeRelative}


@dataclass
class _InFlight:
    """A motion command sent and not yet ended: the joints [rad] at its target."""

    handle: CommandHandle
    joints_after: tuple[float, ...] | None


@dataclass
class _Sent:
    """What the acceptance of a Move goal did: ``entry`` None when nothing went out."""

    started: float                  # [s] monotonic, the goal's acceptance
    entry: _InFlight | None
    holds: int
    message: str
    code: int
    joints: tuple | None


def zyz_to_quaternion(o: float, a: float, t: float) -> tuple[float, float, float, float]:
    """Return (x, y, z, w) of R = Rz(o)·Ry(a)·Rz(t) (angles [rad])."""
    # Rz(o)Ry(a)Rz(t): w = cos(a/2)cos((o+t)/2), x = -sin(a/2)sin((o-t)/2),
    # y = sin(a/2)cos((o-t)/2), z = cos(a/2)sin((o+t)/2).
    ca, sa = math.cos(a / 2.0), math.sin(a / 2.0)
    return (-sa * math.sin((o - t) / 2.0), sa * math.cos((o - t) / 2.0),
            ca * math.sin((o + t) / 2.0), ca * math.cos((o + t) / 2.0))


class BridgeNode(Node):
    """The bridge node; parameters from :mod:`kawasaki_bridge.params`.

    Args:
        apart: serve ``/kawasaki/move`` and ``/kawasaki/controller_wrench`` on a thread of
            their own (:meth:`start_loop`, main); False: on the node's executor, the Move
            server's callbacks reentrant (checks and cancels overlap; tests of the send
            lock).
        **kwargs: as :class:`rclpy.node.Node`.
    """

    def __init__(self, apart: bool = True, **kwargs) -> None:
        super().__init__(NODE_NAME, **kwargs)
        # Typed, with ranges and read-only; a refused value raises ParameterError.
        raw = declare_parameters(self, bridge_params.PARAMETERS, bridge_params.ParameterError)
        self.cfg = bridge_params.validate(raw)  # raises ParameterError: refuse to start
        self._cfg_lock = threading.Lock()
        cfg = self.cfg
        self.client = D71Client(cfg["controller_host"], cfg["controller_port"],
                                cfg["heartbeat_period"], cfg["controller_timeout"],
                                cfg["reconnect_min"], cfg["reconnect_max"],
                                watchdog=cfg["controller_watchdog"])
        self._goals: dict[bytes, threading.Event] = {}  # wake events of running goals
        self._goals_lock = threading.Lock()
        self._running = 0  # Move execute callbacks in progress
        self._running_cv = threading.Condition()
        self._closing = False
        self._trace = trace.from_env()        # None unless benchmarking (latency parts)
        self._holds = 0  # holds sent; a move running across a hold never completes
        self._flight: list[_InFlight] = []  # motion commands on the controller, in order
        self._flights = 0  # moves sent so far: a check made before another was sent is stale
        # The send lock is held only to read the flight, to send (a move or a hold) and to
        # change the flight: never across a move's target check (its IK, p99 ~10 ms), so a
        # hold reaches the wire while a check runs (issue 16: release travel).
        self._send_lock = threading.Lock()
        self._sent: dict[bytes, _Sent] = {}   # accepted goals whose execution has not begun
        # What each goal callback sent, until its accepted callback (_on_goal).
        self._goal_taken = threading.local()
        self._cancelled: set[bytes] = set()  # goals whose cancel was accepted (see _on_cancel)
        self._last_pub = 0.0
        self._last_status_connected: bool | None = None

        self._pub_joints = self.create_publisher(JointState, "/joint_states", 10)
        self._pub_pose = self.create_publisher(PoseStamped, "/flange_pose", 10)
        self._pub_status = self.create_publisher(ControllerStatus, "/kawasaki/status", 10)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        serve = ReentrantCallbackGroup()
        timers = MutuallyExclusiveCallbackGroup()
        # /kawasaki/move (its goals execute on these threads) and the Com 4 stream: in the
        # Apart group, served by the loop's thread (start_loop), not by the executor.
        self.goal_threads = GoalThreads("move-goal")
        own = Apart() if apart else None
        self._move_server = OwnThreadsActionServer(
            self, Move, "/kawasaki/move", execute_callback=self._execute_move,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel,
            handle_accepted_callback=self._on_accepted, callback_group=own or serve,
            result_timeout=RESULT_TIMEOUT, threads=self.goal_threads,
            request_done=self._after_goal_request)
        stream = self.create_subscription(WrenchStamped, "/kawasaki/controller_wrench",
                                          self._on_controller_wrench, 10,
                                          callback_group=own or serve)
        self._loop: EntityLoop | None = None
        self._hold_loop: EntityLoop | None = None
        # The hold's answer waits up to SERVICE_REPLY_TIMEOUT for the D71's reply: on these
        # threads, never on the thread that takes the holds.
        self.hold_replies = GoalThreads("hold-reply")
        if apart:
            self._loop = EntityLoop(self.context)
            self._loop.waitables.append(self._move_server)
            self._loop.subscriptions.append(stream)
            # /kawasaki/hold: a wait set of its own on a thread of its own (bridge-hold),
            # neither behind the executor's wake-up and wait-set rebuild over every entity
            # (the late holds of issue 16's release, 7.8-20 ms) nor behind a goal's target
            # check on bridge-loop (a hold overtakes a check).
            self._hold_service = self.create_service(Trigger, "/kawasaki/hold", self._on_hold,
                                                     callback_group=own)
            self._hold_loop = EntityLoop(self.context)
            self._hold_loop.services.append((self._hold_service, self._take_hold))
        else:
            # On the executor, in a group of its own (reentrant: a second hold never waits
            # for the first one's reply), apart from the goals' callbacks.
            self._hold_service = self.create_service(Trigger, "/kawasaki/hold", self._on_hold,
                                                     callback_group=ReentrantCallbackGroup())
        self._loop_thread: threading.Thread | None = None
        self._hold_thread: threading.Thread | None = None
        self.create_service(ControllerLoop, "/kawasaki/controller_loop",
                            self._on_controller_loop, callback_group=serve)
        status_period = 1.0 / min(cfg["state_publish_rate"], 50.0)
        self.create_timer(status_period, self._publish_status, callback_group=timers)
        self.create_timer(1.0, self._publish_diagnostics, callback_group=timers)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.client.on_state(self._on_state)
        self.client.on_connection(self._on_connection)
        # Com 5 goes first on every connection, ahead of any move (the controller starts
        # each connection at its own speed settings).
        self.client.set_greeting(lambda: [self._speed_packet()])
        self.client.start()

    # --- state out ----------------------------------------------------------------------
    def _on_state(self, state: ControllerState) -> None:
        # I/O thread, every joint state packet; publish at most state_publish_rate.
        now = time.monotonic()
        if now - self._last_pub < 1.0 / self.cfg["state_publish_rate"] * 0.9:
            return
        self._last_pub = now
        try:
            self._publish_state(state)
        except _rclpy.RCLError:
            if self.context.ok():
                raise   # shutting down otherwise: the I/O thread is being stopped

    def _publish_state(self, state: ControllerState) -> None:
        # Stamped when the state arrived, not when this thread got to it (a late publish
        # must not make an old state look current).
        age_ns = int((time.monotonic() - state.stamp) * 1e9) if state.stamp else 0
        stamp = (self.get_clock().now() - Duration(nanoseconds=max(0, age_ns))).to_msg()
        if state.joints is not None:
            js = JointState()
            js.header.stamp = stamp
            js.name = list(limits.JOINT_NAMES)
            js.position = list(state.joints)
            self._pub_joints.publish(js)
        if state.pose is not None:
            ps = PoseStamped()
            ps.header.stamp = stamp
            ps.header.frame_id = "base_link"
            x, y, z, o, a, t = state.pose
            ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = x, y, z
            qx, qy, qz, qw = zyz_to_quaternion(o, a, t)
            ps.pose.orientation.x, ps.pose.orientation.y = qx, qy
            ps.pose.orientation.z, ps.pose.orientation.w = qz, qw
            self._pub_pose.publish(ps)

    def _on_connection(self, connected: bool, message: str) -> None:
        # I/O thread: the link came up or was lost.
        if connected:
            self.get_logger().info("controller connected; speed settings (Com 5) sent first")
        else:
            self.get_logger().warning(f"controller lost: {message}")
            with self._goals_lock:
                for wake in self._goals.values():
                    wake.set()
        if not self.context.ok():
            return      # shutting down: the link closes because the node does
        try:
            self._publish_status()
        except _rclpy.RCLError:
            if self.context.ok():
                raise

    def _publish_status(self) -> None:
        st = self.client.state()
        msg = ControllerStatus()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.connected = st.connected
        bits = st.status_bits if st.connected else 0
        msg.status_bits = bits
        msg.moving = bool(bits & p.Status.MOVING)
        msg.position_loop_on = bool(bits & p.Status.POSITION_LOOP)
        msg.orientation_loop_on = bool(bits & p.Status.ORIENTATION_LOOP)
        msg.error_latched = bool(bits & p.Status.ERROR_LATCHED)
        msg.motor_power_on = bool(bits & p.Status.MOTOR_POWER)
        msg.last_completed_id = max(0, st.last_completed_id)
        msg.state_age = time.monotonic() - st.stamp if st.stamp else math.inf
        msg.connections = st.connections
        msg.message = st.message
        self._pub_status.publish(msg)

    def _publish_diagnostics(self) -> None:
        st = self.client.state()
        diag = DiagnosticStatus(name="kawasaki_bridge: D71 link",
                                hardware_id=f"{self.cfg['controller_host']}:"
                                            f"{self.cfg['controller_port']}")
        diag.level = DiagnosticStatus.OK if st.connected else DiagnosticStatus.ERROR
        if st.connected and st.status_bits & p.Status.ERROR_LATCHED:
            diag.level = DiagnosticStatus.WARN
        diag.message = st.message
        diag.values = [KeyValue(key=k, value=str(v)) for k, v in (
            ("connections", st.connections), ("status_bits", st.status_bits),
            ("last_completed_id", st.last_completed_id),
            ("protocol_errors", self.client.protocol_errors),
            ("state_age", round(time.monotonic() - st.stamp, 3) if st.stamp else "none"))]
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status.append(diag)
        self._pub_diag.publish(msg)

    # --- parameters ---------------------------------------------------------------------
    def _on_set_parameters(self, changes) -> SetParametersResult:
        with self._cfg_lock:
            values = dict(self.cfg)
            for param in changes:
                spec = bridge_params.BY_NAME.get(param.name)
                if spec is None:
                    continue
                if not spec.live and param.value != self.cfg[param.name]:
                    return SetParametersResult(
                        successful=False, reason=f"{param.name} cannot change while running")
                values[param.name] = param.value
            try:
                new = bridge_params.validate(values)
            except BridgeError as err:
                return SetParametersResult(successful=False, reason=str(err))
            speed_changed = any(new[k] != self.cfg[k] for k in bridge_params.SPEED_PARAMETERS)
            self.cfg = new
        if speed_changed and self.client.connected:
            self._send_speed()
        return SetParametersResult(successful=True)

    def _speed_packet(self) -> p.Speed:
        cfg = self.cfg
        return p.Speed(accel_percent=cfg["accel_percent"], decel_percent=cfg["decel_percent"],
                       speed_percent=cfg["speed_percent"],
                       mech_speed_mm_s=cfg["mech_speed_mm_s"])

    def _send_speed(self) -> CommandHandle | None:
        try:
            return self.client.send(self._speed_packet())
        except BridgeError as err:
            self.get_logger().warning(f"speed settings not sent: {err}")
            return None

    # --- Move action --------------------------------------------------------------------
    def start_loop(self, on_error: Callable[[Exception], None] | None = None) -> None:
        """Serve ``/kawasaki/move`` and ``/kawasaki/controller_wrench`` on a thread of their
        own (``bridge-loop``), and ``/kawasaki/hold`` on another (``bridge-hold``), off the
        node's executor: a goal request or a hold is taken when it arrives, not after a
        wake-up and a wait set rebuilt over every entity of the node (issue 16, the action
        hop and the release hold), and the 500 Hz wrench stream is never behind the
        executor's services. Goal requests (with their target checks), cancel requests and
        wrenches are taken one at a time on bridge-loop; a hold is never behind them. A
        callback that raises ends its thread with ``on_error(err)``. Nothing when the node
        was made with ``apart=False``.
        """
        if self._loop is None or self._loop_thread is not None:
            return
        self._hold_thread = threading.Thread(target=self._hold_loop.run,
                                             args=(SIGNAL_POLL, on_error),
                                             name="bridge-hold", daemon=True)
        self._hold_thread.start()
        self._loop_thread = threading.Thread(target=self._loop.run,
                                             args=(SIGNAL_POLL, on_error),
                                             name="bridge-loop", daemon=True)
        self._loop_thread.start()

    def _stop_loop(self) -> None:
        # One join budget for both threads (main()'s clean-up counts "the loop 2").
        deadline = time.monotonic() + 2.0
        for loop, thread in ((self._loop, self._loop_thread),
                             (self._hold_loop, self._hold_thread)):
            if thread is not None:
                loop.stop()
                thread.join(max(0.0, deadline - time.monotonic()))
        self._loop_thread = self._hold_thread = None

    def _on_goal(self, goal_request) -> GoalResponse:
        """Check and send the move now, in the goal callback, then accept the goal.

        rclpy's accept path after this callback (the goal handle, the goal response, the
        status publish: p50 0.3 / p99 0.5 ms of the action hop, issue 16) no longer holds the
        packet. The move is on the wire before the client has its goal response, so a hold
        the client sends from the response on (ff_control's release hold) stops it on the
        controller (the goal ends held); nothing is ever sent after such a hold. A goal whose
        acceptance then fails (no goal handle, or the response could not be sent: the client
        left) has its move held at once (:meth:`_after_goal_request`). A refused target is
        still accepted: its goal ends at once with the refusal as its result.
        """
        if self._trace is not None:
            # The goal's message object is the accepted handle's request (rclpy): benchmarks
            # split the action hop at the goal request's arrival here.
            self._trace.goal_request(goal_request)
        if self._closing:
            return GoalResponse.REJECT
        with self._running_cv:
            self._running += 1      # stop_io waits for this send from here on
        try:
            started_ns = time.monotonic_ns()
            sent = _Sent(started_ns * 1e-9, *self._send_move(goal_request))
        finally:
            with self._running_cv:
                self._running -= 1
                self._running_cv.notify_all()
        try:
            if self._trace is not None:
                entry = sent.entry
                self._trace.goal_sent(started_ns, int(goal_request.kind),
                                      entry.handle.written_ns if entry is not None else 0,
                                      self._trace.request_seen(goal_request))
            # rclpy runs a request's goal callback and, if it is accepted, its accepted
            # callback in one step on one thread (both plain functions): what was sent waits
            # in that thread's slot with the request object itself, matched by identity,
            # never by id(), which a later request reuses once an unaccepted one is
            # collected (REVIEW L7).
            self._goal_taken.request = (goal_request, sent)
        except BaseException:
            # The move is on the wire and no goal will follow it (this callback raises:
            # rclpy answers nothing, the bridge's loop stops): hold it (review L2).
            if sent.entry is not None:
                self.get_logger().error(
                    f"the Move goal callback failed after its move (command "
                    f"{sent.entry.handle.id}) was sent: holding")
                self._hold("a Move goal callback failed after its move was sent")
            raise
        return GoalResponse.ACCEPT

    def _take_slot(self) -> tuple | None:
        """This thread's (goal request, what its goal callback sent), or None; emptied."""
        taken = getattr(self._goal_taken, "request", None)
        self._goal_taken.request = None
        return taken

    def _taken_send(self, goal_request) -> _Sent | None:
        """What the goal callback of ``goal_request`` sent on this thread (the slot is
        emptied), or None when it did not run here."""
        taken = self._take_slot()
        if taken is None or taken[0] is not goal_request:
            return None
        return taken[1]

    def _after_goal_request(self) -> None:
        """rclpy is done with a goal request (the move server's hook, on the same thread): a
        move sent by its goal callback whose goal was never accepted is held now."""
        taken = self._take_slot()
        if taken is None or taken[1].entry is None:
            return      # accepted (the slot was emptied), rejected, or nothing was sent
        sent = taken[1]
        self.get_logger().error(
            f"Move goal not accepted after its move (command {sent.entry.handle.id}) was "
            "sent (no goal handle, or its response failed): holding")
        self._hold("a move whose goal was never accepted")

    def _on_accepted(self, goal_handle) -> None:
        """Schedule the goal's execution, which follows the move its goal callback sent.

        rclpy runs the execute callback as a new executor task (here: on a goal thread); the
        packet went out before (:meth:`_on_goal`).
        """
        sent = self._taken_send(goal_handle.request)
        if sent is None:        # the goal callback ran on another thread (not rclpy's way)
            sent = self._unmatched(goal_handle.request, "accepted callback")
        with self._goals_lock:
            self._sent[_goal_key(goal_handle)] = sent
        goal_handle.execute()

    def _unmatched(self, goal, where: str) -> _Sent:
        """What a goal whose goal callback did not run on this thread does: nothing is sent
        (review L1). Sent now, the move's hold baseline would be taken after the goal
        response, so a hold the client sent from the response on could not keep it off the
        wire; and a goal callback that ran elsewhere may have sent a move no goal follows:
        the robot is held. The goal ends at once, refused."""
        message = f"{NOT_ITS_THREAD}: not sent"
        self.get_logger().error(f"Move goal ({where}): {message}; holding")
        self._hold(f"a Move goal whose goal callback did not run on its thread ({where})")
        return _Sent(time.monotonic(), None, 0, message, Move.Result.REPLY_NONE,
                     self.client.state().joints)

    def _on_cancel(self, goal_handle) -> CancelResponse:
        # Wake the goal's execute loop now: it sends the hold (Com 9) and ends the goal.
        # rclpy marks the goal CANCELING only after this returns: the flag lets the woken
        # loop see the cancel at once instead of a feedback period later.
        key = _goal_key(goal_handle)
        with self._goals_lock:
            self._cancelled.add(key)
            wake = self._goals.get(key)
        if wake is not None:
            wake.set()
        return CancelResponse.ACCEPT

    def _execute_move(self, goal_handle) -> Move.Result:
        with self._running_cv:
            self._running += 1
        try:
            return self._run_move(goal_handle)
        finally:
            with self._running_cv:
                self._running -= 1
                self._running_cv.notify_all()

    def stop_io(self, timeout: float = 3.0) -> bool:
        """Stop the D71 I/O thread, then wait up to ``timeout`` [s] for running goals to end.

        Called before the executor, the node and the context go: pending commands fail, the
        goals wake, end and publish their results while the action server still exists
        (rclpy's Executor.shutdown here does not wait for running callbacks). Returns True
        if every goal ended.
        """
        self._closing = True
        self.client.stop()      # fails every pending command: each hold's answer ends too
        with self._running_cv:
            ended = self._running_cv.wait_for(lambda: self._running == 0, timeout)
        # One budget for the goal and hold-reply threads, both told to end first (REVIEW
        # H2): a hold answer is never left without its share of the budget behind the goal
        # threads'.
        # (The client's stop failed every pending command: their jobs end at once.)
        deadline = time.monotonic() + 1.0
        self.goal_threads.shut()
        self.hold_replies.shut()
        ended = self.goal_threads.join(deadline) and ended
        self.hold_replies.join(deadline)
        self._stop_loop()       # the results went out (from the goal threads)
        return ended

    def _send_move(self, goal) -> tuple[_InFlight | None, int, str, int, tuple]:
        """Check and send one Move goal, queued behind the motions in flight.

        Returns (entry, holds, message, reply code, joints before): entry None when nothing
        was sent (the message and code say why; code REPLY_OK with success: nothing to send).
        A relative move queued behind others is checked at the target of the last one (it
        starts there, DESIGN.md); an absolute one is sent only when nothing moves.

        The target check runs outside the send lock (a hold is never kept from the wire by
        it); the move is sent only if, when the check is done, no hold came and no other
        move was sent meanwhile (then it is checked again, from the new last target), and
        the node is not closing: nothing is sent after a hold. It runs in the goal callback,
        before the goal's response: the hold count is taken at its first attempt, and no
        cancel can reach the goal (rclpy makes its goal handle only after this returns).
        """
        kind = int(goal.kind)
        holds = None
        for _ in range(CHECK_ATTEMPTS):
            with self._send_lock:
                state = self.client.state()
                flight = [m for m in self._flight if not m.handle.done]
                flights = self._flights
                if holds is None:      # once: a hold between two attempts counts too
                    holds = self._holds
            if flight and (kind not in RELATIVE_KINDS or len(flight) >= QUEUE_DEPTH):
                what = ("the running motion and one waiting" if len(flight) >= QUEUE_DEPTH
                        else "a motion")
                return (None, 0, f"busy: {what} already on the controller (queue: the running "
                        f"move + {QUEUE_DEPTH - 1} waiting relative move); not sent",
                        Move.Result.REPLY_BUSY, state.joints)
            joints = flight[-1].joints_after if flight else state.joints
            pose = limits.planned_pose(joints) if flight and joints is not None else state.pose
            base = "after the queued moves" if flight else "current"
            try:
                target, after = limits.checked_move(kind, goal.target, joints, pose,
                                                    self.cfg["reach"])
                limits.check_timeout(goal.timeout)
            except LimitError as err:
                return (None, 0, f"refused ({base} pose): {err}", Move.Result.REPLY_NONE,
                        joints)
            if limits.is_zero_on_wire(kind, target):
                return (None, 0, "nothing sent: every value of the relative move rounds to 0 "
                        "on the wire (0.01 mm, 0.01 deg)", Move.Result.REPLY_OK, joints)
            packet = _PACKETS[kind](values=target)
            with self._send_lock:
                if self._holds != holds:
                    return (None, holds, f"{HELD_IN_CHECK} during its target check: not sent",
                            Move.Result.REPLY_NONE, joints)
                if self._closing:
                    return (None, holds, "the bridge is stopping: not sent",
                            Move.Result.REPLY_NONE, joints)
                if self._flights != flights:
                    continue        # another move went out meanwhile: check again behind it
                try:
                    handle = self.client.send(packet)
                except (ConnectionLostError, EncodeError) as err:
                    return None, 0, f"not sent: {err}", Move.Result.REPLY_NONE, joints
                entry = _InFlight(handle, after)
                self._flight.append(entry)
                self._flights += 1
            return entry, holds, "", Move.Result.REPLY_OK, joints
        return (None, 0, f"busy: other moves were sent during each of {CHECK_ATTEMPTS} target "
                "checks; not sent", Move.Result.REPLY_BUSY, state.joints)

    def _run_move(self, goal_handle) -> Move.Result:
        goal = goal_handle.request
        kind = int(goal.kind)
        key = _goal_key(goal_handle)
        with self._goals_lock:
            sent = self._sent.pop(key, None)
        if sent is None:        # accepted elsewhere than _on_accepted (not in this node)
            sent = self._unmatched(goal, "execute callback")
        started, entry, holds = sent.started, sent.entry, sent.holds
        message, code, joints = sent.message, sent.code, sent.joints
        if entry is None:
            ok = code == Move.Result.REPLY_OK
            if self._cancel_requested(goal_handle) and not ok:
                return self._finish(goal_handle, False, message, code, cancelled=True)
            if not ok:
                log = (self.get_logger().warning if code == Move.Result.REPLY_BUSY
                       else self.get_logger().info if message.startswith(HELD_IN_CHECK)
                       else self.get_logger().error)
                log(f"move {message}")
            return self._finish(goal_handle, ok, message, code)
        handle = entry.handle
        target = handle.packet.values
        wake = threading.Event()
        handle.add_done_callback(lambda _h: wake.set())
        with self._goals_lock:
            self._goals[key] = wake
        timeout = goal.timeout if goal.timeout > 0 else self.cfg["move_timeout"]
        deadline = started + timeout
        try:
            while True:
                now = time.monotonic()
                if handle.done:
                    break
                if self._cancel_requested(goal_handle):
                    self._hold("move cancelled")
                    handle.wait(SERVICE_REPLY_TIMEOUT)
                    return self._finish(goal_handle, False, "cancelled (hold sent)",
                                        _code(handle), cancelled=True)
                if self._holds != holds:
                    return self._finish(goal_handle, False, "held (Com 9) before completion",
                                        _code(handle))
                if not self.client.connected:
                    return self._finish(goal_handle, False,
                                        f"controller lost: {self.client.state().message}",
                                        _code(handle))
                if now >= deadline:
                    self._hold("move timeout")
                    return self._finish(goal_handle, False,
                                        f"timeout after {timeout:.3f} s (hold sent)",
                                        _code(handle))
                wake.wait(min(FEEDBACK_PERIOD, deadline - now))
                wake.clear()
                st = self.client.state()
                if st.joints is not None and not handle.done:
                    fb = Move.Feedback()
                    fb.joints = list(st.joints)
                    fb.elapsed = time.monotonic() - started
                    goal_handle.publish_feedback(fb)
        finally:
            with self._goals_lock:
                self._goals.pop(key, None)      # (_finish, on every path, drops _cancelled)
            with self._send_lock:
                if entry in self._flight:
                    self._flight.remove(entry)
        if handle.ok:
            return self._finish(goal_handle, True, f"command {handle.id} completed",
                                Move.Result.REPLY_OK)
        message = handle.error or "failed"
        if handle.reply_code == p.Reply.OUT_OF_LIMITS:
            message += f" ({limits.refusal_detail(kind, target, joints)})"
        elif handle.reply_code == p.Reply.BUSY:
            message = (f"busy: the controller's queue was full (reply 4): command {handle.id} "
                       "dropped, not executed")
        return self._finish(goal_handle, False, message, _code(handle))

    def _finish(self, goal_handle, success: bool, message: str, code: int,
                cancelled: bool = False) -> Move.Result:
        result = Move.Result()
        result.success = success
        result.message = message
        result.reply_code = int(code)
        st = self.client.state()
        if st.joints is not None:
            result.joints = list(st.joints)
        if st.pose is not None:
            result.flange_pose = list(st.pose)
        if cancelled and not goal_handle.is_cancel_requested:
            # The cancel was accepted (_on_cancel) but rclpy marks the goal CANCELING only
            # once that callback has returned: wait for it, so the goal ends cancelled.
            deadline = time.monotonic() + CANCEL_STATE_WAIT
            while not goal_handle.is_cancel_requested and time.monotonic() < deadline:
                time.sleep(0.001)
        with self._goals_lock:
            self._cancelled.discard(_goal_key(goal_handle))
        if success:
            goal_handle.succeed()
        elif cancelled and goal_handle.is_cancel_requested:
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return result

    def _cancel_requested(self, goal_handle) -> bool:
        if goal_handle.is_cancel_requested:
            return True
        with self._goals_lock:
            return _goal_key(goal_handle) in self._cancelled

    def _hold(self, why: str, taken_ns: int = 0, header=None) -> CommandHandle | None:
        """Send a hold (Com 9) now; its handle, or None when it could not be sent.

        ``taken_ns`` [monotonic ns] and ``header`` (the service request's, with its DDS
        stamps) only go into the log line: bench_release splits a hold's way there.
        """
        # Under the send lock: a move is sent either before the hold (dropped by it, its
        # goal ends "held") or not at all (its check finds the hold count changed).
        with self._send_lock:
            try:
                handle = self.client.send(p.Hold())
            except BridgeError as err:
                self.get_logger().warning(f"hold ({why}) not sent: {err}")
                return None
            self._flight.clear()      # the controller empties its queue on a hold
            with self._goals_lock:
                self._holds += 1
                wakes = list(self._goals.values())
        for wake in wakes:
            wake.set()
        self.get_logger().info(f"hold sent: {why}{_hold_times(handle, taken_ns, header)}")
        return handle

    # --- services and the controller-side loop ------------------------------------------
    def _take_hold(self, request, header) -> None:
        """/kawasaki/hold on bridge-hold: the Com 9 goes out now; the answer, which waits
        for the D71's reply, is sent from a hold-reply thread (this one takes the next hold
        meanwhile)."""
        taken_ns = time.monotonic_ns()
        handle = self._hold("/kawasaki/hold", taken_ns=taken_ns, header=header)
        if handle is None:
            self._hold_service_answer(None, header)
            return
        self.hold_replies.submit(lambda: self._hold_service_answer(handle, header))

    def _hold_service_answer(self, handle: CommandHandle | None, header) -> None:
        response = self._hold_response(handle, Trigger.Response())
        try:
            self._hold_service.send_response(response, header)
        except _rclpy.RCLError:
            if self.context.ok():
                raise   # shutting down otherwise: the client is gone with the context

    def _on_hold(self, request, response):
        # /kawasaki/hold on the node's executor (apart=False): it waits for the reply.
        return self._hold_response(self._hold("/kawasaki/hold"), response)

    def _hold_response(self, handle: CommandHandle | None, response):
        if handle is None:
            response.success = False
            response.message = f"not connected: {self.client.state().message}"
            return response
        handle.wait(SERVICE_REPLY_TIMEOUT)      # a stop fails it (stop_io: client.stop)
        response.success = handle.ok
        if handle.ok:
            response.message = "hold sent"
        else:
            response.message = handle.error or (f"no reply from the controller within "
                                                f"{SERVICE_REPLY_TIMEOUT} s")
        return response

    def _on_controller_loop(self, request, response):
        mode = int(request.mode)
        response.reply_code = Move.Result.REPLY_NONE
        packets: list[p.Packet] = []
        try:
            if mode not in (0, 1, 2):
                raise LimitError(f"mode = {mode} outside 0 (position), 1 (orientation), "
                                 "2 (stop)")
            if mode != p.LoopMode.STOP:
                for name, gains in (("kp", request.kp), ("ki", request.ki)):
                    for i, g in enumerate(gains):
                        if not math.isfinite(g) or g < 0:
                            raise LimitError(f"{name}[{i}] = {g} must be finite and >= 0")
                packets += [p.Gains(kind=p.GainKind.P, gains=tuple(request.kp)),
                            p.Gains(kind=p.GainKind.I, gains=tuple(request.ki))]
                for packet in packets:
                    packet.pack()  # EncodeError before anything is sent
            packets.append(p.Loop(mode=p.LoopMode(mode)))
            handles = [self.client.send(packet) for packet in packets]
        except (LimitError, EncodeError, ConnectionLostError) as err:
            response.success = False
            response.message = f"refused: {err}"
            return response
        deadline = time.monotonic() + SERVICE_REPLY_TIMEOUT
        for h in handles:
            h.wait(max(0.0, deadline - time.monotonic()))
            response.reply_code = _code(h)
            if not h.ok:
                response.success = False
                response.message = h.error or "no reply"
                return response
        response.success = True
        response.message = "controller loop " + ("stopped" if mode == 2 else
                                                 ("position" if mode == 0 else "orientation"))
        return response

    def _on_controller_wrench(self, msg: WrenchStamped) -> None:
        if msg.header.frame_id not in ("", "base_link"):
            self.get_logger().warning(f"controller_wrench in frame {msg.header.frame_id!r}, "
                                      "expected base_link: dropped",
                                      throttle_duration_sec=2.0)
            return
        f, m = msg.wrench.force, msg.wrench.torque
        try:
            self.client.send(p.ControllerWrench(values=(f.x, f.y, f.z, m.x, m.y, m.z)))
        except BridgeError as err:
            self.get_logger().warning(f"controller_wrench not sent: {err}",
                                      throttle_duration_sec=2.0)

    def destroy_node(self) -> None:
        self.client.stop()
        self._stop_loop()
        if self._loop is not None:
            self._loop.destroy()
        if self._hold_loop is not None:
            self._hold_loop.destroy()
        self._move_server.destroy()
        super().destroy_node()


def _hold_times(handle: CommandHandle, taken_ns: int, header) -> str:
    """The log line's times of a hold of /kawasaki/hold: the request's DDS source and
    reception stamps [system clock ns], when it was taken and when its Com 9 went into the
    socket [monotonic ns; 0: queued for the I/O thread]."""
    if not taken_ns:
        return ""
    source = received = 0
    if isinstance(header, _rclpy.rmw_service_info_t):
        source, received = header.source_timestamp, header.received_timestamp
    return (f" (source {source} received {received} system ns; taken {taken_ns} "
            f"written {handle.written_ns} monotonic ns)")


def _goal_key(goal_handle) -> bytes:
    return bytes(goal_handle.goal_id.uuid)


def _code(handle: CommandHandle) -> int:
    return Move.Result.REPLY_NONE if handle.reply_code is None else int(handle.reply_code)


def main(args: list[str] | None = None) -> int:
    """Run the bridge until SIGINT/SIGTERM; 2 if a parameter is out of its range, 1 if the
    thread that serves the Move action and the wrench stream failed (a callback raised).

    rclpy's own signal handler is not installed: it would shut the context down at once,
    while the D71 I/O thread still publishes. Here a signal only sets a flag; the spin loop
    ends, the I/O thread stops (pending commands fail, running goals end), then the
    executor, the node and last the context go.
    """
    enable_stack_dumps()    # SIGUSR1: every thread's stack to the log (a hung stop says where)
    sys.setswitchinterval(SWITCH_INTERVAL)
    signals = StopSignals()
    if signals.stopped_early(NODE_NAME):
        return 0
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    failed: list[str] = []

    def loop_failed(err: Exception) -> None:
        # Named and loud, never a silent thread: the main loop sees the flag and the bridge
        # stops (exit code 1), as it does when a callback on its executor raises.
        # Called on the failed thread itself: bridge-loop or bridge-hold (REVIEW H1).
        name = threading.current_thread().name
        failed.append(repr(err))
        print(f"kawasaki_bridge: the {name} thread failed: stopping\n"
              f"{traceback.format_exc()}", file=sys.stderr, flush=True)
        signals.received = f"{name} thread failed"

    executor = MultiThreadedExecutor(num_threads=4)
    try:
        node = BridgeNode()
        executor.add_node(node)
        node.start_loop(loop_failed)
        node.get_logger().info(
            f"D71 at {node.cfg['controller_host']}:{node.cfg['controller_port']}")
        print("kawasaki_bridge ready", flush=True)
        received = signals.spin(executor)
        if received is not None:
            node.get_logger().info(f"{received}: stopping")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (BridgeError, InvalidParameterValueException) as err:
        # A parameter out of its range (the declaration's or the table's): refuse to start.
        print(f"kawasaki_bridge: {err}", file=sys.stderr, flush=True)
        return 2
    finally:
        # If the clean-up (or the interpreter's join of rclpy's worker threads after it)
        # ever hangs, every thread's stack goes to stderr and the process exits 1: a stuck
        # bridge is named, never silent (the D71's watchdog holds the robot meanwhile).
        # CLEANUP_LIMIT (6 s) is below a supervisor's 8 s before its SIGTERM, so the limit
        # fires under bringup too. The clean-up sends the robot nothing: the I/O thread ends
        # and resets the link (the controller holds on its loss; ff_control, stopped first,
        # has held it already). Its bounded waits add up to 14 s only if every one times
        # out (I/O thread 2 + listeners 2 + goals 3 + goal threads 1 + the loop 2 + executor
        # 2 + the node's loop 2), i.e. when it is stuck, which is what the limit is for; a
        # stop normally takes well under 1 s.
        signals.start_cleanup(limit=CLEANUP_LIMIT)
        if node is not None:
            # The I/O thread first (pending commands fail, running goals wake and end and
            # send their results), the loop's thread, then the executor's threads, the
            # node, and last the context.
            if not node.stop_io():
                node.get_logger().warning("a Move goal did not end within 3 s of the stop")
            time.sleep(0.05)  # rclpy's tail of each goal (result future) after its callback
            executor.shutdown(timeout_sec=2.0)
            node.destroy_node()
        rclpy.try_shutdown()
    return 1 if failed else 0
