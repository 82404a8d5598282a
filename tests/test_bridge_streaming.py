"""Relative Move goals queued on the D71 while one runs (issue 16.2, DESIGN.md streaming).

The bridge and the simulated D71 as real processes, the D71's wire log as the witness:

- three relative Move goals at once: two reach the wire (the running move and one waiting),
  the third ends at once with reply code 4 (busy) and never reaches the wire;
- a relative move queued behind another is checked at the target of the one before it (it
  starts there): with JT1 running to 159.9 deg, +0.2 deg more is refused before the wire,
  although from where the arm is now it would fit;
- a hold empties the queue in the bridge too: the next move is checked from the current pose;
- a relative move that rounds to all zeros on the wire is never sent.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from bridge_probe import Probe, bridge_cell
from fault_kit import motions_rx
from std_srvs.srv import Trigger

from ff_interfaces.action import Move

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

G = Move.Goal
R = Move.Result
START_DEG = [140.0, 20.0, -70.0, 0.0, -90.0, 0.0]


@pytest.fixture
def cell(processes, rclpy_context, tmp_path: Path):
    # Slow (10 %): the first move still runs when the next goals arrive.
    with bridge_cell(processes, rclpy_context, tmp_path,
                     bridge_params={"speed_percent": 10}) as c:
        yield c


def send_all(probe: Probe, goals: list[tuple[int, list[float]]]):
    """Send every goal at once (no waiting between them); return their goal handles."""
    futures = [probe.move.send_goal_async(G(kind=k, target=[float(v) for v in t],
                                            timeout=30.0)) for k, t in goals]
    assert probe.spin_until(lambda: all(f.done() for f in futures), 20.0)
    handles = [f.result() for f in futures]
    assert all(h.accepted for h in handles)
    return handles


def results(probe: Probe, handles) -> list:
    futures = [h.get_result_async() for h in handles]
    assert probe.spin_until(lambda: all(f.done() for f in futures), 60.0)
    return [f.result().result for f in futures]


def joint_move(probe: Probe, deg) -> None:
    res = probe.run_move(G.KIND_JOINTS_ABSOLUTE, np.radians(deg), timeout=60.0)
    assert res.success, res.message


def test_a_third_relative_move_while_two_are_on_the_controller_is_busy_and_never_sent(cell):
    probe: Probe = cell["probe"]
    joint_move(probe, START_DEG)
    t0 = time.monotonic()
    step = [0.0, 0.0, -0.01, 0.0, 0.0, 0.0]          # 10 mm down, kind 8
    out = results(probe, send_all(probe, [(G.KIND_FLANGE_RELATIVE, step)] * 3))
    busy = [r for r in out if r.reply_code == R.REPLY_BUSY and "not sent" in r.message]
    assert len(busy) == 1, [(r.reply_code, r.message) for r in out]
    assert "busy: the running motion and one waiting" in busy[0].message
    assert not busy[0].success
    sent = [r for r in out if r is not busy[0]]
    # Today's emulator answers a move arriving while one runs with reply 4 (its queue lands
    # with issue 16.1); the bridge names that too. The first one always completes.
    assert any(r.success for r in sent), [(r.reply_code, r.message) for r in sent]
    for r in sent:
        assert r.success or (r.reply_code == R.REPLY_BUSY and "dropped, not executed"
                             in r.message), r.message
    probe.spin_until(lambda: False, 0.3)
    assert len(motions_rx(cell["wire_log"], t0)) == 2


def test_a_queued_relative_move_is_checked_at_the_target_before_it(cell):
    probe: Probe = cell["probe"]
    joint_move(probe, START_DEG)
    t0 = time.monotonic()
    first = np.radians([19.9, 0, 0, 0, 0, 0])           # to 159.9 deg, a while at 10 %
    more = np.radians([0.2, 0, 0, 0, 0, 0])             # 160.1 after it; 140.2 from here
    handles = send_all(probe, [(G.KIND_JOINTS_RELATIVE, first)])
    handles += send_all(probe, [(G.KIND_JOINTS_RELATIVE, more)])
    out = results(probe, handles)
    assert out[0].success, out[0].message
    assert not out[1].success and out[1].reply_code == R.REPLY_NONE, out[1].message
    assert "after the queued moves" in out[1].message and "joint_1" in out[1].message
    assert "160.10 deg" in out[1].message, out[1].message
    probe.spin_until(lambda: False, 0.3)             # the latest joint states
    assert len(motions_rx(cell["wire_log"], t0)) == 1
    assert math.degrees(probe.joints[0]) == pytest.approx(159.9, abs=0.02)


def test_a_hold_empties_the_queue_so_the_next_move_starts_from_where_the_arm_is(cell):
    probe: Probe = cell["probe"]
    joint_move(probe, START_DEG)
    first = send_all(probe, [(G.KIND_JOINTS_RELATIVE, np.radians([19.9, 0, 0, 0, 0, 0]))])
    assert probe.spin_until(lambda: probe.joints[0] > math.radians(141.0), 20.0)
    future = probe.hold.call_async(Trigger.Request())
    assert probe.wait_future(future, 10.0).success
    held = results(probe, first)[0]
    assert not held.success and "held" in held.message, held.message
    probe.spin_until(lambda: False, 0.5)             # the hold's stop has settled
    here = math.degrees(probe.joints[0])
    assert here < 159.0
    # From the dropped target (159.9) +10 deg would be refused; from here it fits.
    res = probe.run_move(G.KIND_JOINTS_RELATIVE, np.radians([10.0, 0, 0, 0, 0, 0]), 60.0)
    assert res.success, res.message
    assert math.degrees(res.joints[0]) == pytest.approx(here + 10.0, abs=0.05)


def test_a_relative_move_that_is_zero_on_the_wire_is_never_sent(cell):
    probe: Probe = cell["probe"]
    t0 = time.monotonic()
    res = probe.run_move(G.KIND_FLANGE_RELATIVE, [4e-6, -4e-6, 0.0, 0.0, 0.0, 0.0])
    assert res.success and "nothing sent" in res.message, res.message
    res = probe.run_move(G.KIND_JOINTS_RELATIVE, [0.0, 0.0, 0.0, 0.0, 0.0, 1e-5])
    assert res.success and "nothing sent" in res.message, res.message
    probe.spin_until(lambda: False, 0.3)
    assert motions_rx(cell["wire_log"], t0) == []
