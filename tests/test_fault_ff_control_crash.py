"""A crash inside ff_control's goal path holds the robot and ends the process saying why.

The real cell (sim_cell, bridge, netft_node, ff_control as processes). ff_control runs with
the test hook ``FF_CONTROL_FAULT=move_response:N``: handling the N-th move's goal response
raises on ff_control's Move response thread, as rclpy's action client once did in the
executor (issue 17.2); the executor's spin then raises it. The simulated
D71's wire log must show a hold (Com 9) after the last motion command, ff_control must exit
with code 3 and name the exception, and no motion command may reach the D71 after the hold.
"""

from __future__ import annotations

import time

import pytest

from ff_tools.operator import Operator
from ff_tools.simcell import Cell

pytestmark = pytest.mark.integration

FAULT_AT = 5
HOLD = 9


@pytest.fixture
def crashing_cell(tmp_path, ros_domain_id):
    cell = Cell(tmp_path, env={"FF_CONTROL_FAULT": f"move_response:{FAULT_AT}"}).start()
    try:
        yield cell
    finally:
        cell.stop()


def test_a_crash_in_the_goal_path_holds_and_exits_3(crashing_cell):
    cell = crashing_cell
    op = Operator()
    try:
        op.wait_ready()
        t_start = time.monotonic()
        proc = cell.procs["ff_control"]
        deadline = time.monotonic() + 60.0
        # Goals under a push until the N-th increment's response: a goal may end first on a
        # loaded machine (SENSOR_STALE by stamp), then the next one carries on counting.
        while proc.alive() and time.monotonic() < deadline:
            run = op.start_goal(0)
            while proc.alive() and not run.done.is_set() and time.monotonic() < deadline:
                op.apply(force=(15.0, 0.0, 0.0))    # push: the loop sends increments
                time.sleep(0.1)
            time.sleep(0.2)
        op.release()
        assert not proc.alive(), "ff_control did not exit after the injected fault"
        out = proc.output()
        code = proc.stop()
    finally:
        op.close()
    assert code == 3, out
    # Raised on the Move client's thread, out of the executor's spin (node.ControlNode.fail).
    assert ("ff_control crashed: RuntimeError: the Move response thread died: "
            "InjectedFault") in out, out
    assert "emergency hold at once: hold sent on /kawasaki/hold: ok" in out, out
    time.sleep(0.5)             # the wire log is flushed by the emulator as it goes
    motion = cell.commands(since=t_start)
    holds = cell.commands(since=t_start, coms=(HOLD,))
    assert len(motion) >= FAULT_AT - 1, motion
    assert holds, f"no Com 9 on the wire after the crash; motion {motion}"
    assert holds[-1][0] > motion[-1][0], (holds, motion)
