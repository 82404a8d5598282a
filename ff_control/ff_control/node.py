"""ROS 2 node ``ff_control``: the /force_feedback action, its parameters and diagnostics.

Serves /force_feedback: a goal is refused (with the reason in this node's log) while another
runs, while the cell is not ready (no /kawasaki/status yet, /kawasaki/hold or /kawasaki/move
not available, nothing compensated yet) or when it is invalid; an accepted goal runs on a
goal thread of its own in the pure :class:`~ff_control.goal_runner.GoalRunner`, which moves
the robot through :class:`~ff_control.bridge_mover.BridgeMover` (the bridge's
/kawasaki/move, /kawasaki/hold and /kawasaki/controller_loop). The per-sample path is the
``ff_control_sensing`` node (:mod:`ff_control.sensing`); :func:`main` composes both on one
executor, rclpy's EventsExecutor by default (parameter ``executor``, see :func:`make_executor`).
"ff_control ready" is printed once goals are served (a status, /kawasaki/hold and
/kawasaki/move, a compensated sample). Any exception that escapes (the executor, the goal thread)
holds the robot through :class:`~ff_control.emergency.EmergencyHold` and ends the process
with exit code 3 and the reason.
"""

from __future__ import annotations

import gc
import math
import sys
import threading
import time
import traceback

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from ff_control import affinity, events, params, trace
from ff_control.averager import SampleAverager
from ff_control.bridge_mover import BridgeMover
from ff_control.emergency import EmergencyHold
from ff_control.errors import ControlError, ParameterError
from ff_control.goal_runner import Goal, GoalRunner, Outcome
from ff_control.loop import MODE_POSITION, Reason
from ff_control.sensing import Pipeline, SensingNode
from ff_interfaces.action import ForceFeedback
from ff_params.ros import declare as declare_parameters
from ff_shutdown import StopSignals, enable_stack_dumps

READY_PERIOD = 0.05     # [s] readiness check until "ff_control ready"
EXIT_CRASH = 3          # exit code after an uncaught exception (the robot was held)
SIGNAL_POLL = 0.05      # [s] longest wait of the main loop before it looks at the signals
#: [s] the GIL's switch interval (CPython's default 5 ms), as sim_cell and the bridge: the
#: executor thread waits for the goal thread's Python at most this long.
SWITCH_INTERVAL = 0.0005
RESULT_FLUSH = 0.3      # [s] spinning after a goal's end at shutdown: its result goes out
class _Handle:
    """The runner's view of a ServerGoalHandle; feedback stops once the node closes."""

    def __init__(self, handle, node: ControlNode) -> None:
        self._handle = handle
        self._node = node
        self._feedback = ForceFeedback.Feedback()
        self.cancelled = False      # the cancel request was accepted (ControlNode._on_cancel)

    def wraps(self, handle) -> bool:
        return handle is self._handle

    @property
    def is_cancel_requested(self) -> bool:
        # The flag first: rclpy marks the goal CANCELING only after the cancel callback.
        return self.cancelled or self._handle.is_cancel_requested

    def publish_feedback(self, cycle: int, error: np.ndarray, increment: np.ndarray) -> None:
        fb = self._feedback
        fb.cycle = int(cycle)
        fb.error = [float(v) for v in error]
        fb.increment = [float(v) for v in increment]
        with self._node.closing_lock:
            if not self._node.closing:
                self._handle.publish_feedback(fb)


class ControlNode(Node):
    """The ff_control node (see the module docstring)."""

    def __init__(self, **kwargs) -> None:
        super().__init__("ff_control", **kwargs)
        # Typed, with ranges ROS enforces and shows (ros2 param describe); ints given for
        # doubles are taken as floats.
        values = declare_parameters(self, params.PARAMETERS, ParameterError)
        self.config = params.validate({k: _value(v) for k, v in values.items()})
        self.pipeline = Pipeline.build(self.config)
        self.averager = SampleAverager()
        self.crash: BaseException | None = None
        self._crash_where = ""
        self.mover = BridgeMover(
            self, on_error=lambda err: self.fail(err, "the Move response thread"))
        self.runner = GoalRunner(self.pipeline.loop_kinematics, self.config, self.averager,
                                 self.mover, joints=self._joints, trace=trace.from_env(),
                                 logger=self.get_logger())
        self.sensing: SensingNode | None = None
        self.closing = False
        self.closing_lock = threading.Lock()
        self.goal_thread: threading.Thread | None = None
        self.goal_active = False        # from acceptance to the result (executor thread)
        self._rejected = ""
        self._ready = False
        self._handle: _Handle | None = None     # the running goal's
        # No guard conditions (the EventsExecutor refuses them): other threads wake the
        # executor with a task of their own (_poke): a goal's end, a crash.
        self._server = ActionServer(
            self, ForceFeedback, "/force_feedback", self._execute,
            goal_callback=self._on_goal, cancel_callback=self._on_cancel)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_timer(self.config.diagnostics_period, self._diagnostics)
        self._ready_timer = self.create_timer(READY_PERIOD, self._check_ready)
        events.drop_default_handlers(self)
        if not self.config.clamp_steps:
            self.get_logger().warning("clamp_steps is false: increments are not clamped "
                                      "(only step_limit_* aborts)")

    def attach(self, sensing: SensingNode) -> None:
        """Compose with the sensing node (both on one executor, see :func:`main`)."""
        self.sensing = sensing

    def _joints(self):
        sensing = self.sensing
        return None if sensing is None or sensing.joints is None else sensing.joints.copy()

    # -- readiness and goals (executor thread) ----------------------------------------------

    def not_ready(self) -> str | None:
        """Return why goals cannot be served yet, or None."""
        if not self.runner.has_status:
            return "no /kawasaki/status from kawasaki_bridge yet"
        if not self.mover.hold_ready():
            return "the bridge's /kawasaki/hold is not available"
        if self.config.loop_location == "pc" and not self.mover.move_ready():
            return "the bridge's /kawasaki/move is not available"
        # A first compensated sample; how fresh the samples are is the loop's own check
        # (SENSOR_STALE, by stamp), not a reason to refuse.
        if self.averager.last_stamp_ns is None:
            return (f"no compensated wrench sample yet (/joint_states and "
                    f"{self.config.wrench_topic})")
        return None

    def _check_ready(self) -> None:
        if self.not_ready() is None:
            self.destroy_timer(self._ready_timer)      # not left in the wait set
            self._ready = True
            self.get_logger().info("ff_control ready")
            print("ff_control ready", flush=True)

    def _on_goal(self, request) -> GoalResponse:
        why = self._refusal(request)
        if why is None:
            self.goal_active = True
            return GoalResponse.ACCEPT
        self._rejected = why
        self.get_logger().warning(f"force-feedback goal rejected: {why}")
        return GoalResponse.REJECT

    def _refusal(self, request) -> str | None:
        if self.closing:
            return "ff_control is shutting down"
        if self.goal_active or self.runner.running:
            return "another force-feedback goal is running (one at a time; cancel it first)"
        why = self.not_ready()
        if why is not None:
            return f"not ready: {why}"
        return self.runner.check_goal(_goal_of(request))

    def _on_cancel(self, handle) -> CancelResponse:
        """Accept a cancel request and wake the goal's thread for it (it sleeps while nothing
        is due, :mod:`ff_control.streaming`)."""
        current = self._handle
        if current is not None and current.wraps(handle):
            current.cancelled = True
            self.runner.wake()
        return CancelResponse.ACCEPT

    async def _execute(self, handle):
        done = Future()
        try:
            self._handle = _Handle(handle, self)
            thread = threading.Thread(target=self._run_goal,
                                      args=(_goal_of(handle.request), self._handle, done),
                                      name="ff_control-goal", daemon=True)
            self.goal_thread = thread
            thread.start()
            outcome = await done
        finally:
            self.goal_active = False
            self._handle = None
        return self._result(handle, outcome)

    def _run_goal(self, goal: Goal, handle: _Handle, done: Future) -> None:
        outcome = Outcome(Reason.INTERNAL_ERROR, "internal error: the goal thread died")
        try:
            outcome = self.runner.run(goal, handle)
        except BaseException as err:  # noqa: BLE001 - reported, the process ends on it
            self.fail(err)
        finally:
            done.set_result(outcome)
            self._poke()        # resume _execute now, not at the next sample

    def _result(self, handle, outcome: Outcome):
        result = ForceFeedback.Result()
        result.reason = int(outcome.reason)
        result.message = outcome.message
        result.cycles = int(outcome.cycles)
        result.final_error = [float(v) for v in outcome.final_error]
        if outcome.reason == Reason.CANCELLED and handle.is_cancel_requested:
            handle.canceled()
        elif outcome.reason == Reason.DURATION:
            handle.succeed()
        else:
            handle.abort()
        return result

    # -- failure ----------------------------------------------------------------------------

    def fail(self, err: BaseException, where: str = "goal thread") -> None:
        """A thread other than the executor's (``where``: the goal thread, the Move response
        thread) died: make the executor raise it (then exit)."""
        if self.crash is None:
            self.crash, self._crash_where = err, where
        self._poke(self._raise_crash)

    def _poke(self, task=None) -> None:
        """Wake the executor from another thread, running ``task`` (a callable) there.

        A task wakes both executors by itself, from any thread (the SingleThreadedExecutor
        triggers its own guard condition, the EventsExecutor queues it and runs it in the
        current slice). Without one, ``wake_executor`` (set by :func:`main`, see
        :class:`Spinner`) ends the EventsExecutor's current spin slice, so that the
        coroutines waiting for other threads (``_execute``) are looked at now, not at the
        next sample.
        """
        executor = self.executor
        if task is None:
            self.wake_executor()
        elif executor is not None:
            executor.create_task(task)

    def wake_executor(self) -> None:
        """Wake the executor now (replaced by :meth:`Spinner.wake` in :func:`main`)."""
        executor = self.executor
        if executor is not None:
            executor.create_task(_nothing)

    def _raise_crash(self) -> None:
        if self.crash is not None:
            raise RuntimeError(f"{self._crash_where} died: {self.crash!r}") from self.crash

    def close(self, why: str) -> None:
        """Stop serving: no new goals, no more feedback, end the running goal (it holds)."""
        with self.closing_lock:
            self.closing = True
        self.runner.stop(why)

    def destroy_node(self) -> None:
        # The Move client's thread first: its clients are the node's, no executor's.
        if not self.mover.close():
            self.get_logger().error("the Move response thread did not end within 1 s")
        super().destroy_node()

    # -- parameters and diagnostics ---------------------------------------------------------

    def _on_set_parameters(self, parameters) -> SetParametersResult:
        changes = {p.name: _value(p.value) for p in parameters}
        active = self.goal_active or self.runner.running
        try:
            new = params.check_change(self.config, changes, active)
            structural = any(not params.SPECS[name].live for name in changes
                             if name in params.SPECS)
            pipeline = Pipeline.build(new) if structural else None
        except (ParameterError, ControlError) as err:
            return SetParametersResult(successful=False, reason=str(err))
        old = self.config
        self.config = new
        if pipeline is not None:
            self.pipeline = pipeline
            self.runner.kinematics = pipeline.loop_kinematics    # no goal runs (refused)
        if self.sensing is not None:
            self.sensing.apply(new, pipeline)
        self.runner.stage(new)          # the loop takes it at the top of its next cycle
        if not new.clamp_steps and old.clamp_steps:
            self.get_logger().warning("clamp_steps set to false: increments are not clamped")
        return SetParametersResult(successful=True)

    def _diagnostics(self) -> None:
        config, sensing = self.config, self.sensing
        if sensing is None:
            return
        array = DiagnosticArray()
        array.header.stamp = self.get_clock().now().to_msg()
        comp = DiagnosticStatus(name="ff_control: compensation", hardware_id="ff_control")
        age = time.monotonic() - sensing.sample_time
        if sensing.joints is None:
            comp.level, comp.message = DiagnosticStatus.WARN, "no /joint_states yet"
        elif age > config.sensor_timeout:
            comp.level, comp.message = DiagnosticStatus.WARN, f"no wrench for {age:.2f} s"
        else:
            comp.level, comp.message = DiagnosticStatus.OK, "compensating"
        base = sensing.last_base
        comp.values = [
            KeyValue(key="samples", value=str(self.averager.samples)),
            KeyValue(key="max sample delay [ms]", value=f"{sensing.take_max_delay() * 1e3:.1f}"),
            KeyValue(key="|F| base [N]", value=f"{np.linalg.norm(base[:3]):.3f}"),
            KeyValue(key="|M| base [N·m]", value=f"{np.linalg.norm(base[3:]):.4f}"),
            KeyValue(key="pose_source", value=config.pose_source),
            KeyValue(key="moment_projection", value=config.moment_projection)]
        pose = DiagnosticStatus(name="ff_control: pose sources", hardware_id="ff_control")
        dist, angle = sensing.take_pose_error_max()
        if math.isnan(sensing.pose_error[0]):
            pose.level, pose.message = DiagnosticStatus.WARN, "no joints and flange pose at rest"
        elif dist > config.pose_check_position or angle > config.pose_check_angle:
            pose.level = DiagnosticStatus.WARN
            pose.message = (f"joints (kinematics) and controller XYZOAT disagree by "
                            f"{dist * 1e3:.3f} mm / {math.degrees(angle):.4f} deg (limits "
                            f"{config.pose_check_position * 1e3:.3f} mm / "
                            f"{math.degrees(config.pose_check_angle):.3f} deg)")
        else:
            pose.level, pose.message = DiagnosticStatus.OK, "pose sources agree"
        pose.values = [KeyValue(key="position difference [mm]", value=f"{dist * 1e3:.4f}"),
                       KeyValue(key="angle difference [deg]",
                                value=f"{math.degrees(angle):.5f}")]
        loop = DiagnosticStatus(name="ff_control: force feedback", hardware_id="ff_control")
        mode = self.runner.mode
        why = self.not_ready()
        loop.level = DiagnosticStatus.OK if why is None else DiagnosticStatus.WARN
        loop.message = (f"not ready: {why}" if why is not None else "idle" if mode is None
                        else "running " + ("position" if mode == MODE_POSITION
                                           else "orientation"))
        loop.values = [KeyValue(key="moves sent", value=str(self.runner.moves_sent)),
                       KeyValue(key="loop_location", value=config.loop_location),
                       KeyValue(key="last goal rejected", value=self._rejected)]
        array.status = [comp, pose, loop]
        self._diag_pub.publish(array)


def _nothing() -> None:
    """A task that only wakes the executor."""


def _value(value):
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        return [float(v) for v in value]
    return value


def _goal_of(request) -> Goal:
    sp = request.setpoint
    return Goal(int(request.mode), (sp.force.x, sp.force.y, sp.force.z),
                (sp.torque.x, sp.torque.y, sp.torque.z), float(request.duration))


# -- main -----------------------------------------------------------------------------------

def make_executor(kind: str, context=None):
    """Return the executor ``kind`` names (parameter ``executor``) on ``context`` (None:
    rclpy's default context).

    ``events``: rclpy's EventsExecutor (``rclpy.experimental``, C++): entities register
    callbacks with the middleware, so a wake-up costs no wait-set rebuild; it serves timers,
    subscriptions, services, clients and waitables (action servers and clients), not guard
    conditions, which ff_control therefore has none of, and not callback groups (it is
    single-threaded, as ff_control is anyway). ``single_threaded``: rclpy's Python
    SingleThreadedExecutor, which rebuilds its wait set from every entity on every wake-up.

    Found here: jazzy's EventsExecutor (rclpy 7.1.6) segfaults when a task raises while
    exactly one node is on it (its error report looks the node up by indexing a set); with
    two, as :func:`main` runs (ff_control and its sensing node), the exception comes out of
    the spin (tests/ff_control/test_spinner.py).
    """
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    if kind == "single_threaded":
        return SingleThreadedExecutor(context=context)
    raise ParameterError(f"executor = {kind!r}: expected 'events' or 'single_threaded'")


class Spinner:
    """One executor, spun in slices by the main loop (``spin_once(timeout_sec)``).

    The SingleThreadedExecutor's ``spin_once`` runs one callback. The EventsExecutor's would
    too, and it re-runs every waiting coroutine first, so with a goal's ``_execute`` waiting
    it would return at once, over and over (a busy loop); here a slice is
    ``spin_until_future_complete`` on a future of its own, for up to ``timeout_sec``, and
    :meth:`wake` (any thread) completes that future: the slice ends and the next one
    re-runs the waiting coroutines. A wake between slices ends the next one at once.

    Attributes:
        executor: the executor (from :func:`make_executor`).
        context: its context (``ok()``), as ``ff_shutdown.StopSignals.spin`` wants.
    """

    def __init__(self, executor, events: bool) -> None:
        self.executor = executor
        self.context = executor.context
        self._events = events
        self._lock = threading.Lock()
        self._slice: Future | None = None
        self._woken = False

    def spin_once(self, timeout_sec: float) -> None:
        """Run callbacks for up to ``timeout_sec`` [s] (one, on the SingleThreadedExecutor)."""
        if not self._events:
            self.executor.spin_once(timeout_sec=timeout_sec)
            return
        current = Future()
        with self._lock:
            self._slice = current
            if self._woken:
                self._woken = False
                current.set_result(None)
        try:
            self.executor.spin_until_future_complete(current, timeout_sec=timeout_sec)
        finally:
            with self._lock:
                self._slice = None

    def wake(self) -> None:
        """End the current slice (or the next one) from any thread."""
        if not self._events:
            self.executor.create_task(_nothing)
            return
        with self._lock:
            current = self._slice
            if current is None:
                self._woken = True
        if current is not None and not current.done():
            current.set_result(None)        # no executor: its done callback (stop) runs here


def main(args=None) -> int:
    """Run ff_control until SIGINT/SIGTERM; 2 if its parameters are invalid, 3 after a crash.

    rclpy's own signal handler is not installed: it shuts the context down at once, while
    the goal thread may still publish. Here a signal only sets a flag; the main loop then
    stops the goal (holding the robot), the threads end, and only then do the nodes and the
    context go.
    """
    enable_stack_dumps()    # SIGUSR1: every thread's stack to the log (a hung stop says where)
    sys.setswitchinterval(SWITCH_INTERVAL)
    signals = StopSignals()
    if signals.stopped_early("ff_control"):
        return 0
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    control = sensing = emergency = executor = spinner = gc_trace = None
    code = 0
    try:
        try:
            control = ControlNode()
            # Before the sensing node, the executor and the goal thread start: they inherit it.
            cpu = affinity.pin(control.config.pin_cpu)
            executor = make_executor(control.config.executor)
            spinner = Spinner(executor, control.config.executor == "events")
            control.wake_executor = spinner.wake
        except (ParameterError, ControlError) as err:
            print(f"ff_control: refusing to start: {err}", flush=True)
            return 2
        sensing = SensingNode(control.config, control.pipeline, control.averager,
                              control.runner)
        control.attach(sensing)
        emergency = EmergencyHold(args)
        control.get_logger().info(f"executor: {control.config.executor}, threads on CPU "
                                  f"{'any' if cpu is None else cpu}")
        executor.add_node(control)
        executor.add_node(sensing)
        # Everything built so far lives as long as the process: keep it out of the cyclic
        # collector, whose full passes over it are pauses in the 1 kHz sample path.
        gc.freeze()
        gc_trace = trace.gc_from_env()      # None unless benchmarking (collector passes)
        received = signals.spin(spinner, SIGNAL_POLL)
        if received is not None:
            control.get_logger().info(f"{received}: stopping")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as err:  # noqa: BLE001 - anything uncaught: hold, say why, exit 3
        code = EXIT_CRASH
        _crashed(control, emergency, err)
    finally:
        signals.start_cleanup()
        if control is not None and spinner is not None:
            _stop_goal(control, spinner, "ff_control is shutting down",
                       spin=code != EXIT_CRASH)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        for node in (sensing, control):
            if node is not None:
                node.destroy_node()
        if emergency is not None:
            emergency.close()
        if gc_trace is not None:
            gc_trace.close()
        rclpy.try_shutdown()
    return code


def _crashed(control: ControlNode | None, emergency: EmergencyHold | None,
             err: BaseException) -> None:
    """Say why ff_control dies and hold the robot through the independent client, twice:
    at once, and once the goal thread has ended (a move in flight may land after the first).
    """
    why = f"{type(err).__name__}: {err}"
    text = f"ff_control crashed: {why}; holding the robot and exiting"
    print(text, file=sys.stderr, flush=True)
    traceback.print_exception(err, file=sys.stderr)
    log = control.get_logger() if control is not None else None
    if log is not None:
        log.fatal(text)
        control.close(f"ff_control crashed: {why}")     # no increment after this
    for when in ("at once", "after the goal thread"):
        what = emergency.hold() if emergency is not None else "no client: none sent"
        print(f"ff_control crashed: emergency hold {when}: {what}", file=sys.stderr,
              flush=True)
        if log is not None:
            log.fatal(f"emergency hold {when}: {what}")
        if control is None or control.goal_thread is None:
            break
        control.goal_thread.join(control.config.move_timeout + 2.0)


def _stop_goal(control: ControlNode, spinner: Spinner, why: str, spin: bool) -> None:
    """End a running goal and wait for it: its thread, then its result to the client.

    The executor keeps spinning meanwhile (unless it is what broke): the last move's
    completion, the goal's result and the answer to the client's result request all pass
    through it.
    """
    control.close(why)
    thread = control.goal_thread
    limit = control.config.move_timeout + 2.0
    deadline = time.monotonic() + limit
    flush_until = math.inf
    while time.monotonic() < min(deadline, flush_until):
        if thread is None or not thread.is_alive():
            if not spin:
                break
            if not control.goal_active and flush_until == math.inf:
                flush_until = time.monotonic() + RESULT_FLUSH
        if spin and rclpy.ok():
            try:
                spinner.spin_once(timeout_sec=0.02)
            except Exception as err:  # noqa: BLE001 - shutting down: log, keep stopping
                control.get_logger().error(f"at shutdown: {err!r}")
                spin = False
        elif thread is not None:
            thread.join(0.02)
    if thread is not None and thread.is_alive():
        control.get_logger().error(f"the goal thread did not end within {limit:.1f} s")
