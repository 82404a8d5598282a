"""What the cell last said about itself, as :class:`ff_tools.client.CellClient` keeps it
(:class:`CellState`), bringup's one-line summary of it (:func:`status_line`) and the reason
of a rejected goal from ff_control's /diagnostics reports (:func:`rejection_reason`).
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

from action_msgs.msg import GoalStatus
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, WrenchStamped
from sensor_msgs.msg import JointState

from ff_interfaces.msg import ControllerStatus, JointMoments


def stamp_seconds(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def rejection_reason(reports: list[tuple[float, str]], rejected_at: float) -> str | None:
    """The reason of a goal rejected at ``rejected_at`` [s, system clock] from ff_control's
    /diagnostics ``reports`` of (stamp [s], "last goal rejected"), or None (none yet).

    Only a report stamped at or after the rejection reached the client counts: ff_control
    sets the reason before it answers, and stamps a report before it reads the reason, so
    that report carries this rejection's reason (or a later one's, should another client
    be rejected in between); an earlier report may still hold an older rejection.
    """
    later = [(stamp, why) for stamp, why in reports if stamp >= rejected_at and why]
    return min(later)[1] if later else None


@dataclass
class CellState:
    """What the cell last said about itself (None: nothing heard yet)."""

    controller: ControllerStatus | None = None
    joints: JointState | None = None
    flange: PoseStamped | None = None
    wrench_base: WrenchStamped | None = None
    wrench_compensated: WrenchStamped | None = None
    moments: JointMoments | None = None
    goals: list[GoalStatus] = field(default_factory=list)
    sensor_times: deque = field(default_factory=lambda: deque(maxlen=20000))

    def sensor_rate(self, window: float = 1.0) -> float:
        """Return the /netft/wrench message rate over the last ``window`` seconds [Hz]."""
        now = time.monotonic()
        count = sum(1 for t in self.sensor_times if now - t <= window)
        return count / window

    def active_goals(self) -> list[GoalStatus]:
        return [g for g in self.goals
                if g.status in (GoalStatus.STATUS_ACCEPTED, GoalStatus.STATUS_EXECUTING,
                                GoalStatus.STATUS_CANCELING)]


def status_line(state: CellState, recording: str = "") -> str:
    """Return the one-line summary bringup shows: controller, sensor rate, force, goal."""
    ctrl = state.controller
    if ctrl is None:
        controller = "controller ?"
    elif ctrl.connected:
        flags = "".join(f for f, on in (("M", ctrl.moving), ("E", ctrl.error_latched)) if on)
        controller = "controller connected" + (f" [{flags}]" if flags else "")
    else:
        controller = f"controller LOST ({ctrl.message})"
    rate = f"sensor {state.sensor_rate():.0f} Hz"
    w = state.wrench_base
    if w is None:
        force = "F* ?"
    else:
        f = w.wrench.force
        force = f"F* ({f.x:+6.1f} {f.y:+6.1f} {f.z:+6.1f}) N"
    active = state.active_goals()
    if active:
        names = {GoalStatus.STATUS_ACCEPTED: "accepted", GoalStatus.STATUS_EXECUTING: "running",
                 GoalStatus.STATUS_CANCELING: "cancelling"}
        goal = "goal " + ", ".join(
            f"{bytes(g.goal_info.goal_id.uuid).hex()[:8]} {names[g.status]}" for g in active)
    else:
        goal = "no goal"
    parts = [controller, rate, force, goal]
    if recording:
        parts.append(f"rec {recording}")
    return " | ".join(parts)
