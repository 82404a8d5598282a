"""What a cell client keeps of the cell and bringup's status line (ff_tools.cell_state)."""

from __future__ import annotations

import time

from action_msgs.msg import GoalStatus
from geometry_msgs.msg import WrenchStamped

from ff_interfaces.msg import ControllerStatus
from ff_tools.cell_state import CellState, status_line


def goal(status: int, first_byte: int) -> GoalStatus:
    msg = GoalStatus(status=status)
    msg.goal_info.goal_id.uuid = [first_byte] + [0] * 15
    return msg


def test_a_client_that_heard_nothing_says_so():
    assert status_line(CellState()) == "controller ? | sensor 0 Hz | F* ? | no goal"
    latched = CellState(controller=ControllerStatus(connected=True, error_latched=True))
    assert status_line(latched).startswith("controller connected [E] | ")


def test_the_line_has_the_controller_flags_the_force_the_running_goals_and_the_recording():
    wrench = WrenchStamped()
    wrench.wrench.force.x, wrench.wrench.force.z = 1.25, -10.0
    state = CellState(controller=ControllerStatus(connected=True, moving=True,
                                                  error_latched=True),
                      wrench_base=wrench,
                      goals=[goal(GoalStatus.STATUS_EXECUTING, 0xAB),
                             goal(GoalStatus.STATUS_SUCCEEDED, 0xCD),
                             goal(GoalStatus.STATUS_CANCELING, 0xEF)])
    now = time.monotonic()
    state.sensor_times.extend([now - 2.0] + [now] * 500)
    line = status_line(state, recording="bag_1")
    assert line == ("controller connected [ME] | sensor 500 Hz | F* (  +1.2   +0.0  -10.0) N | "
                    "goal ab000000 running, ef000000 cancelling | rec bag_1")
    assert [g.status for g in state.active_goals()] == [GoalStatus.STATUS_EXECUTING,
                                                        GoalStatus.STATUS_CANCELING]


def test_a_lost_controller_shows_the_bridges_message():
    state = CellState(controller=ControllerStatus(connected=False,
                                                  message="controller lost: no state"))
    assert status_line(state).startswith("controller LOST (controller lost: no state) | ")
