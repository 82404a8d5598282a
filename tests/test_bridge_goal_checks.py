"""Move goals the bridge must refuse, and goals the controller fails (issue 17 items 8, 9).

The bridge and the simulated D71 as real processes, the D71's wire log as the witness:

- every goal field is validated: a negative, NaN, infinite or too long ``timeout`` and an
  unknown kind are refused before the wire, naming value and limit;
- pose (kind 1) and flange-relative (kind 8) targets are checked against the joint limits
  with the FS06N's inverse kinematics: with JT1 at 159.5 deg, a kind 8 move needing
  JT1 = 161 deg and a kind 1 pose needing JT1 = 165 deg never reach the wire, while one
  needing 159.9 deg does and runs;
- when the controller refuses anyway (reply 2), the result names a joint and its value;
- a motion error after the controller's "ok" (status bit 8 while the move runs) ends the
  goal at once with reply code 3;
- a bridge stopped (SIGSTOP) longer than the controller's watchdog ends its running goal as
  soon as it runs again (SIGCONT), without waiting for the goal's timeout, and reconnects.
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from bridge_probe import Probe, bridge_cell, wire_commands
from fault_kit import motions_rx, report

from ff_interfaces.action import Move
from kawasaki_bridge import fs06n

pytestmark = [pytest.mark.integration, pytest.mark.timeout(300)]

HOME_DEG = [0.0, 20.0, -70.0, 0.0, -90.0, 0.0]
NEAR_LIMIT_DEG = [159.5, 20.0, -70.0, 0.0, -90.0, 0.0]
G = Move.Goal


@pytest.fixture
def cell(processes, rclpy_context, tmp_path: Path):
    with bridge_cell(processes, rclpy_context, tmp_path) as c:
        yield c


@pytest.fixture(params=["python", "as"])
def any_cell(request, processes, rclpy_context, tmp_path: Path):
    with bridge_cell(processes, rclpy_context, tmp_path, {"d71_backend": request.param},
                     {"speed_percent": 10}) as c:
        yield c


def set_sim(probe: Probe, values: dict) -> None:
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(probe.node, "sim_cell")
    assert client.wait_for_services(timeout_sec=10.0)
    response = probe.wait_future(
        client.set_parameters([Parameter(k, value=v) for k, v in values.items()]), 5.0)
    assert all(r.successful for r in response.results), response.results


def pose_of(joints_deg) -> np.ndarray:
    """X, Y, Z [m], O, A, T [rad] of the flange at ``joints_deg`` (DESIGN.md's model)."""
    return fs06n.FS06N().forward_xyzoat(np.radians(joints_deg))


def test_bad_timeouts_kinds_and_out_of_limit_poses_never_reach_the_wire(cell):
    probe: Probe = cell["probe"]
    res = probe.run_move(G.KIND_JOINTS_ABSOLUTE, np.radians(NEAR_LIMIT_DEG), timeout=20.0)
    assert res.success, res.message
    before = len(wire_commands(cell["wire_log"]))
    t0 = time.monotonic()

    small = np.radians([0.0, 0.5, 0.0, 0.0, 0.0, 0.0])
    for timeout, text in ((-1.0, "timeout = -1.0 s outside [0, 3600] s"),
                          (math.nan, "timeout = nan s"), (math.inf, "timeout = inf s"),
                          (4000.0, "timeout = 4000.0 s outside [0, 3600] s")):
        res = probe.run_move(G.KIND_JOINTS_RELATIVE, small, timeout=timeout)
        assert not res.success and res.reply_code == Move.Result.REPLY_NONE, res.message
        assert text in res.message, res.message
    for kind in (0, 4, 9, 255):
        res = probe.run_move(kind, [0.0] * 6)
        assert not res.success and f"unknown move kind {kind}" in res.message, res.message

    # Kind 8: turning the whole arm about the base z axis by 1.5 deg is a flange move of
    # (dX, dY, 0) with dO = 1.5 deg; from JT1 = 159.5 it needs JT1 = 161 deg.
    here = pose_of(NEAR_LIMIT_DEG)
    beyond = pose_of([161.0] + NEAR_LIMIT_DEG[1:])
    delta = [*(beyond[:3] - here[:3]), math.radians(1.5), 0.0, 0.0]
    res = probe.run_move(G.KIND_FLANGE_RELATIVE, delta)
    assert not res.success and res.reply_code == Move.Result.REPLY_NONE, res.message
    assert "joint_1 = " in res.message and "161.0" in res.message, res.message
    assert "[-160, 160]" in res.message, res.message
    # Kind 1: the pose of JT1 = 165 deg, within reach, not within the joint limits.
    res = probe.run_move(G.KIND_POSE_ABSOLUTE, pose_of([165.0] + NEAR_LIMIT_DEG[1:]))
    assert not res.success and "joint_1 = " in res.message and "165.0" in res.message, \
        res.message
    probe.spin_until(lambda: False, 0.3)
    assert len(wire_commands(cell["wire_log"])) == before, "a refused goal reached the wire"
    assert not motions_rx(cell["wire_log"], since=t0)

    # The same kinds within the limits do go out and run (the check is not a blanket no).
    inside = pose_of([159.9] + NEAR_LIMIT_DEG[1:])
    res = probe.run_move(G.KIND_FLANGE_RELATIVE,
                         [*(inside[:3] - here[:3]), math.radians(0.4), 0.0, 0.0])
    assert res.success, res.message
    assert probe.spin_until(lambda: abs(math.degrees(probe.joints[0]) - 159.9) < 0.05, 3.0)
    res = probe.run_move(G.KIND_POSE_ABSOLUTE, pose_of(NEAR_LIMIT_DEG))
    assert res.success, res.message
    assert [c[1] for c in wire_commands(cell["wire_log"])[before:]] == [8, 1]


def test_a_controller_refusal_names_the_joint_and_its_value(cell):
    probe: Probe = cell["probe"]
    set_sim(probe, {"fault.reply_code": 2})  # the D71 refuses every motion command
    try:
        target = np.radians([10.0, 25.0, -65.0, 5.0, -85.0, 15.0])
        res = probe.run_move(G.KIND_JOINTS_ABSOLUTE, target)
        assert not res.success and res.reply_code == Move.Result.REPLY_OUT_OF_LIMITS
        assert "nearest its limit: joint_" in res.message and " deg (limits [" in res.message, \
            res.message
        res = probe.run_move(G.KIND_FLANGE_RELATIVE, [0.01, 0.0, 0.0, 0.0, 0.0, 0.0])
        assert res.reply_code == Move.Result.REPLY_OUT_OF_LIMITS
        assert "nearest its limit: joint_" in res.message, res.message
    finally:
        set_sim(probe, {"fault.reply_code": -1})


def test_a_motion_error_after_ok_ends_the_goal_with_reply_3(cell):
    probe: Probe = cell["probe"]
    set_sim(probe, {"fault.motion_error": True})
    t0 = time.monotonic()
    res = probe.run_move(G.KIND_JOINTS_ABSOLUTE,
                         np.radians([60.0, 20.0, -70.0, 0.0, -90.0, 0.0]), timeout=60.0)
    ended = time.monotonic() - t0
    assert not res.success and res.reply_code == Move.Result.REPLY_MOTION_ERROR, res.message
    assert "motion error" in res.message and "status bit 8" in res.message, res.message
    assert ended < 20.0, f"the goal waited {ended:.1f} s (its timeout is 60 s)"
    res = probe.run_move(G.KIND_JOINTS_ABSOLUTE, np.radians(HOME_DEG))
    assert res.success, res.message  # the next move clears the error and runs
    report("motion error after ok", goal_end_after_start_s=ended)


def test_a_stopped_bridge_ends_its_goal_when_it_runs_again(any_cell):
    probe: Probe = any_cell["probe"]
    bridge = any_cell["bridge"]
    far = np.radians([60.0, 20.0, -70.0, 0.0, -90.0, 0.0])  # ~4 s at 10 %
    handle = probe.send_move(G.KIND_JOINTS_ABSOLUTE, far, timeout=120.0)
    result_future = handle.get_result_async()
    assert probe.spin_until(lambda: probe.status is not None and probe.status.moving, 10.0)
    bridge.signal(signal.SIGSTOP)
    t_stop = time.monotonic()
    time.sleep(1.5)  # three times the controller's watchdog
    bridge.signal(signal.SIGCONT)
    t_cont = time.monotonic()
    result = probe.wait_future(result_future, 30.0).result  # its timeout is 120 s
    t_result = time.monotonic()
    assert not result.success, result.message
    # Its own clock tells it (nothing sent, no state for that long), not the controller.
    assert "nothing sent for" in result.message or "no state for" in result.message, \
        result.message
    assert probe.spin_until(lambda: probe.connected() and probe.status.connections >= 2, 20.0)
    probe.spin_until(lambda: False, 0.5)
    assert not motions_rx(any_cell["wire_log"], since=t_stop + 0.1), "the move was re-sent"
    back = probe.run_move(G.KIND_JOINTS_ABSOLUTE, np.radians(HOME_DEG), timeout=60.0)
    assert back.success, back.message
    report(f"bridge SIGSTOP 1.5 s ({any_cell['backend']} D71)",
           goal_end_after_sigcont_s=t_result - t_cont, message=result.message[:70])
