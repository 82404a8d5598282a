"""The tests' operator of the simulated cell: pushes, goals, moves, and recorded samples.

:class:`Operator` is a :class:`ff_tools.client.CellClient` (own context, node and executor
thread) that also records joints, flange position, the compensated base wrench, the reduced
moments and the controller status as :class:`Series` stamped at their source, and runs
/force_feedback goals as :class:`GoalRun` objects that tests wait on.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .client import CellClient, CellClientError
from .processes import wait_until

#: monotonic = ROS stamp (system clock) - this offset; the same machine, one clock.
_CLOCK_OFFSET = time.time() - time.monotonic()


def stamp_to_monotonic(stamp) -> float:
    """Convert a header stamp (ROS time = system clock here) to this process's monotonic."""
    return stamp.sec + stamp.nanosec * 1e-9 - _CLOCK_OFFSET


@dataclass
class Series:
    """Samples of one topic, each at its header stamp as monotonic time [s].

    Stamped at the source, not on arrival: a loaded machine delays delivery to this
    process (the queues are deep so nothing is dropped), and the windows of a test must
    stay the windows of what happened. :meth:`wait_until` waits for the delivery, and
    :meth:`tail` looks at the newest samples whatever the delay.
    """

    t: list[float] = field(default_factory=list)
    v: list[np.ndarray] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, value, stamp: float | None = None) -> None:
        with self.lock:
            self.t.append(time.monotonic() if stamp is None else stamp)
            self.v.append(np.asarray(value, dtype=float))

    def window(self, t0: float, t1: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
        with self.lock:
            t = np.array(self.t)
            v = np.array(self.v)
        if t.size == 0:
            return np.zeros(0), np.zeros((0, 6))
        keep = (t >= t0) & (t <= t1)
        return t[keep], v[keep]

    def last(self) -> np.ndarray | None:
        with self.lock:
            return None if not self.v else self.v[-1].copy()

    def tail(self, seconds: float) -> tuple[np.ndarray, np.ndarray]:
        """Return the samples of the last ``seconds`` before the newest one delivered."""
        return self.window(self.latest_time() - seconds)

    def latest_time(self) -> float:
        with self.lock:
            return self.t[-1] if self.t else -math.inf

    def wait_until(self, t: float, timeout: float = 10.0) -> bool:
        """Wait until samples stamped at or after ``t`` have arrived (True) or timeout."""
        deadline = time.monotonic() + timeout
        while self.latest_time() < t:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True


class GoalRun:
    """A /force_feedback goal in flight: its feedback and, at the end, its result."""

    def __init__(self) -> None:
        self.handle = None
        self.feedback: list[tuple[float, object]] = []
        self.result = None
        self.status = None
        self.done = threading.Event()
        self.accepted = threading.Event()
        self.end_time = math.nan


class Operator(CellClient):
    """The test's own rclpy node (own context) talking to the cell, keeping what it saw."""

    def __init__(self, name: str = "closed_loop_operator") -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        from ff_interfaces.msg import JointMoments

        self.joints, self.flange, self.wrench_base, self.reduced = (Series(), Series(),
                                                                    Series(), Series())
        self.status = Series()
        self.connected = False
        self.loops_on = (False, False)
        self.projection = None
        self.diagnostics: dict[str, object] = {}      # latest DiagnosticStatus by name
        # Queues of ~0.2 s of samples: deep enough that a short event (an over-limit push)
        # is not pushed out at once, short enough that a slow test process on a loaded
        # machine drops old samples instead of lagging further and further behind.
        super().__init__(name, depth=200)
        qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)
        self.node.create_subscription(JointMoments, "/ff_control/reduced_moments",
                                      self._on_moments, qos)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics,
                                      10)

    def _received(self, attribute: str, msg) -> None:
        super()._received(attribute, msg)
        if attribute == "joints":
            self.joints.add(msg.position[:6], stamp_to_monotonic(msg.header.stamp))
        elif attribute == "flange":
            p = msg.pose.position
            self.flange.add((p.x, p.y, p.z), stamp_to_monotonic(msg.header.stamp))
        elif attribute == "wrench_base":
            f, t = msg.wrench.force, msg.wrench.torque
            self.wrench_base.add((f.x, f.y, f.z, t.x, t.y, t.z),
                                 stamp_to_monotonic(msg.header.stamp))
        elif attribute == "controller":
            self.connected = bool(msg.connected)
            self.loops_on = (bool(msg.position_loop_on), bool(msg.orientation_loop_on))
            self.status.add((float(msg.connected), float(msg.moving), 0, 0, 0, 0))

    def _on_moments(self, msg) -> None:
        self.projection = int(msg.projection)
        self.reduced.add(msg.moments, stamp_to_monotonic(msg.header.stamp))

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            self.diagnostics[status.name] = status

    def close(self) -> None:
        """Release the tool (best effort) and shut the node down."""
        with contextlib.suppress(Exception):    # best effort at teardown
            self.release()
        super().close()

    # -- waiting ----------------------------------------------------------------------------

    #: Poll a predicate until true (True) or the timeout [s] passes.
    wait = staticmethod(wait_until)

    def wait_ready(self, timeout: float = 30.0) -> None:
        """Wait for both action servers, a connected controller, wrenches and joints."""
        ok = (self.ff.wait_for_server(timeout_sec=timeout)
              and self.move_client.wait_for_server(timeout_sec=timeout)
              and self.wait(lambda: self.connected and self.wrench_base.last() is not None
                            and self.joints.last() is not None, timeout))
        if not ok:
            raise RuntimeError("cell not ready: no action servers, status or wrench")

    # -- acting -----------------------------------------------------------------------------

    def apply(self, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)) -> None:
        """Operator's hand on the tool: force at the tool's centre of mass [N], torque [N·m]."""
        for _ in range(3):          # the sim keeps the last one; repeat against a lost sample
            self.push(force, torque)
            time.sleep(0.01)

    def release(self) -> None:
        self.apply()

    def move_joints(self, joints, timeout: float = 20.0) -> None:
        """Move the robot to absolute joints [rad] through the bridge (Move kind 2).

        Raises:
            CellClientError: not accepted, failed or timed out.
        """
        from ff_interfaces.action import Move

        result = self.move(Move.Goal.KIND_JOINTS_ABSOLUTE, list(joints), timeout)
        if not result.success:
            raise CellClientError(f"move failed: {result}")
        time.sleep(0.3)

    def start_goal(self, mode: int = 0, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0),
                   duration: float = 0.0) -> GoalRun:
        """Send a /force_feedback goal; return its run once the server answered."""
        from ff_interfaces.action import ForceFeedback

        goal = ForceFeedback.Goal()
        goal.mode = mode
        goal.setpoint.force.x, goal.setpoint.force.y, goal.setpoint.force.z = map(float, force)
        goal.setpoint.torque.x, goal.setpoint.torque.y, goal.setpoint.torque.z = map(float,
                                                                                      torque)
        goal.duration = float(duration)
        run = GoalRun()

        def on_result(future) -> None:
            response = future.result()
            run.result, run.status = response.result, response.status
            run.end_time = time.monotonic()
            run.done.set()

        def on_goal(future) -> None:
            run.handle = future.result()
            run.accepted.set()
            if run.handle.accepted:
                run.handle.get_result_async().add_done_callback(on_result)
            else:
                run.end_time = time.monotonic()
                run.done.set()

        self.ff.send_goal_async(
            goal, feedback_callback=lambda fb: run.feedback.append((time.monotonic(),
                                                                     fb.feedback))
        ).add_done_callback(on_goal)
        if not run.accepted.wait(10.0):
            raise CellClientError("force feedback goal: no answer")
        return run

    def cancel(self, run: GoalRun) -> None:
        run.handle.cancel_goal_async()

    def set_parameters(self, node: str, values: dict, timeout: float = 10.0,
                       check: bool = False) -> list:
        """Set parameters of another node; return the SetParametersResult list (unchecked)."""
        return super().set_parameters(node.lstrip("/"), values, timeout, check=check)

    # -- reading ----------------------------------------------------------------------------

    def flange_position(self) -> np.ndarray:
        value = self.flange.last()
        if value is None:
            raise RuntimeError("no /flange_pose yet")
        return value
