"""Closed loop on the simulated cell: every node a process, driven by an operator node.

(a) hand guiding, (b) contact with a table, (c) orientation mode, (d) every end reason, and
the compensation at rest across 20 poses. One cell for the module (tests/cells.py); the
hand guiding and cancel cases run on both D71 backends (the Python emulator and the shipped
ffcell.as under the AS interpreter); each test starts from the work pose (tool pointing
down) and leaves the hand released.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from ff_interfaces.action import ForceFeedback
from ff_tools.simcell import WORK_JOINTS
from support import ROOT

R = ForceFeedback.Result
POSITION, ORIENTATION = 0, 1
TABLE_GAP = 0.005     # [m] tool tip above the table at the work pose
# Samples can pause for over 0.25 s when the 2-core machine is loaded: the functional
# deadline gets some margin here (the stale test still checks the end within 1.5 s).
FF_PARAMS = {"sensor_timeout": 0.5}
# Issue 16: the closed-loop tests run on the conservative controller timing (command
# latency, completion overhead, 50 Hz states), not on the ideal D71 that answers at once.
TIMING = {"d71_timing_file": str(ROOT / "config" / "d71_timing_conservative.yaml")}
BOTH_BACKENDS = pytest.mark.parametrize("cell", ["python", "as"], indirect=True)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600),
              pytest.mark.cell(ff=FF_PARAMS, sim=TIMING)]


@pytest.fixture
def at_work(operator):
    operator.release()
    operator.move_joints(WORK_JOINTS)
    yield operator
    operator.release()


def finish(operator, run, timeout=15.0):
    assert run.done.wait(timeout), "goal did not end"
    return run.result


def stop(operator, run):
    if not run.done.is_set():
        operator.cancel(run)
        finish(operator, run)


def assert_no_move_after(cell, run, span=1.0, states_from=None, held=True):
    """No motion command reaches the D71 after the goal ended, and the robot is held still
    (judged from the simulated D71's own state packets: no DDS delay).

    ``states_from``: monotonic time the still states are judged from (default 0.5 s after
    the end; a test whose fault silences the states gives the time the link came back).
    ``held``: the end holds, so the last command the D71 received is a hold (wire order,
    which needs no clock: a move that overtook the end's first hold is followed by another).
    """
    start = run.end_time + 0.5 if states_from is None else states_from
    time.sleep(max(0.0, start + span - time.monotonic()))
    late = cell.commands(since=run.end_time)
    assert not late, f"motion commands after the end at {run.end_time:.3f}: {late}"
    if held:
        last = cell.commands(coms=(1, 2, 3, 8, 9))[-3:]
        assert last and last[-1][1] == 9, f"the goal's last command is no hold: {last}"
    t, q = cell.states(21, start, start + span)
    assert len(t) > 10
    assert np.max(np.ptp(q, axis=0)) < 1e-4, f"joints moved after the end: {np.ptp(q, axis=0)}"


def sim_pose(cell, t: float) -> np.ndarray:
    """The simulated flange position [m] at (or just before) monotonic time t."""
    times, poses = cell.states(20, t - 1.0, t)
    assert len(times), "no state packets from the simulated D71"
    return poses[-1, :3]


def test_compensation_at_rest_across_20_poses(at_work):
    op = at_work
    rng = np.random.default_rng(7)
    worst_f = worst_m = 0.0
    for _ in range(20):
        q = WORK_JOINTS + np.radians(rng.uniform([-40, -20, -20, -90, -40, -90],
                                                 [40, 20, 20, 90, 40, 90]))
        op.move_joints(q)

        def mean_at_rest():
            _, w = op.wrench_base.tail(0.3)
            return w.mean(axis=0) if len(w) > 5 else np.full(6, np.inf)
        # On a loaded machine samples can queue behind the joints for a while: wait for the
        # compensated wrench of the new pose (up to 5 s), then judge it.
        op.wait(lambda: np.linalg.norm(mean_at_rest()[:3]) < 1.0
                and np.linalg.norm(mean_at_rest()[3:]) < 0.05, 5.0, interval=0.1)
        mean = mean_at_rest()
        worst_f = max(worst_f, float(np.linalg.norm(mean[:3])))
        worst_m = max(worst_m, float(np.linalg.norm(mean[3:])))
    assert worst_f < 1.0 and worst_m < 0.05, (worst_f, worst_m)


@BOTH_BACKENDS
def test_a_hand_guiding(cell, at_work):
    op = at_work
    run = op.start_goal(POSITION)
    try:
        time.sleep(0.5)
        t_push = time.monotonic()
        op.apply(force=(20.0, 0.0, 0.0))
        time.sleep(2.0)
        op.release()
        t_release = time.monotonic()
        time.sleep(3.0)
        assert not run.done.is_set(), run.result
        assert op.wrench_base.wait_until(t_release + 3.0)
        moved = sim_pose(cell, t_release) - sim_pose(cell, t_push)
        assert moved[0] > 0.003, f"flange moved {moved} m while pushed +X"
        assert abs(moved[1]) < 0.2 * moved[0] and abs(moved[2]) < 0.2 * moved[0]
        # At rest within 1 s of release, and stays there (no sustained oscillation).
        _, p = cell.states(20, t_release + 1.0)
        assert np.max(np.ptp(p[:, :3], axis=0)) < 0.5e-3, \
            f"still moving: {np.ptp(p[:, :3], axis=0)} m"
        _, w = op.wrench_base.window(t_release + 2.0)
        assert len(w) and np.max(np.linalg.norm(w[:, :3], axis=1)) < 2.0
        assert len(run.feedback) > 10
    finally:
        stop(op, run)


def test_b_contact_with_table(cell, at_work):
    op = at_work
    tip_z = sim_pose(cell, time.monotonic())[2] - 0.15    # tool tip 0.15 m below the flange
    with op.table(tip_z - TABLE_GAP):
        t0 = time.monotonic()
        run = op.start_goal(POSITION, force=(0.0, 0.0, -10.0))
        try:
            time.sleep(10.5)
            assert op.wrench_base.wait_until(t0 + 10.5)
            assert not run.done.is_set(), run.result.message
            # 0.1 s means of F*z (the tool presses with 10 N: the table pushes back +10 N);
            # the first moment from which every mean stays within 1 N for 5 s.
            t, w = op.wrench_base.window(t0, t0 + 10.5)
            starts = np.arange(t0, t0 + 10.4, 0.1)
            means = [(a, w[(t >= a) & (t < a + 0.1), 2].mean()) for a in starts
                     if np.any((t >= a) & (t < a + 0.1))]
            good = [abs(m - 10.0) < 1.0 for _, m in means]
            t_settled = next((a for i, (a, _) in enumerate(means)
                              if all(good[i:]) and means[-1][0] - a >= 5.0), None)
            assert t_settled is not None, [round(m, 2) for _, m in means]
            assert t_settled - t0 < 5.0, f"settled after {t_settled - t0:.2f} s"
            # The contact law's approach reaches at most one deadbeat step of the assumed
            # 5 kN/m beyond the reported pose: never past the set point, however late the
            # touch is seen (ff_control.contact; overshoot <= 1 N, issue 16).
            assert max(m for _, m in means) <= 11.0, [round(m, 2) for _, m in means]
        finally:
            stop(op, run)


def means_of(t, values, t0, t1, span=0.1):
    """0.1 s means of ``values`` from t0 to t1 (the windows that hold samples)."""
    return [values[(t >= a) & (t < a + span)].mean() for a in np.arange(t0, t1, span)
            if np.any((t >= a) & (t < a + span))]


def test_b_contact_under_streaming_runs_the_contact_law(cell, at_work):
    """loop_mode streaming with a force set point presses with the contact law: the streamed
    admittance law (for hand guiding, a zero set point) pressed ~50 N past the 10 N."""
    op = at_work
    assert op.set_parameters("ff_control", {"loop_mode": "streaming"})[0].successful
    try:
        tip_z = sim_pose(cell, time.monotonic())[2] - 0.15
        with op.table(tip_z - TABLE_GAP):
            t0 = time.monotonic()
            run = op.start_goal(POSITION, force=(0.0, 0.0, -10.0))
            try:
                def pressed():
                    _, w = op.wrench_base.tail(0.1)
                    return len(w) > 5 and w[:, 2].mean() >= 9.0
                assert op.wait(pressed, 20.0), op.wrench_base.tail(0.5)[1][-5:, 2]
                t1 = time.monotonic() + 1.0        # and a second on: no pressing on past it
                assert op.wrench_base.wait_until(t1, 15.0)
                assert not run.done.is_set(), run.result.message
                t, w = op.wrench_base.window(t0, t1)
                means = means_of(t, w[:, 2], t0, t1)
                assert max(means) <= 11.0, [round(m, 2) for m in means]
                assert abs(means[-1] - 10.0) < 1.0, [round(m, 2) for m in means]
            finally:
                stop(op, run)
    finally:
        assert op.set_parameters("ff_control", {"loop_mode": "auto"})[0].successful


def test_c_orientation_mode(cell, at_work):
    op = at_work
    run = op.start_goal(ORIENTATION)
    try:
        time.sleep(0.5)
        tool_axis = np.array([0.0, 0.0, -1.0])          # sensor z at the work pose
        t_push = time.monotonic()
        op.apply(torque=2.0 * tool_axis)
        time.sleep(2.0)
        op.release()
        t_release = time.monotonic()
        time.sleep(3.0)
        assert op.reduced.wait_until(t_release + 3.0)
        t, m = op.reduced.window(t_push, t_release + 1.0)
        seen = max(m[(t >= a) & (t < a + 0.2), 5].mean() for a in np.arange(t_push, t_release,
                                                                                0.2)
                   if np.any((t >= a) & (t < a + 0.2)))
        assert seen > 1.5, "the moment about the tool axis is not seen as m6"
        _, q = cell.states(21, t_push - 0.5)
        turned = q[-1] - q[0]
        assert turned[5] > math.radians(1.0), f"JT6 did not turn: {np.degrees(turned)}"
        assert np.all(np.abs(turned[:2]) < 1e-4), "JT1/JT2 must not move in orientation mode"
        _, m = op.reduced.window(t_release + 1.5)
        assert len(m) and np.max(np.abs(m[:, 2:6].mean(axis=0))) < 0.2, m[:, 2:6].mean(axis=0)
        assert np.max(np.abs(m[:, 2:6])) < 0.2 + 0.1, "moment spikes after the release"
        _, q = cell.states(21, t_release + 2.0)
        assert np.max(np.ptp(q, axis=0)) < math.radians(0.5), "wrist still turning"
    finally:
        stop(op, run)


# -- (d) end reasons --------------------------------------------------------------------


@BOTH_BACKENDS
def test_d_cancel_holds_and_stops(cell, at_work):
    op = at_work
    run = op.start_goal(POSITION)
    op.apply(force=(15.0, 0.0, 0.0))
    time.sleep(0.8)
    op.cancel(run)
    result = finish(op, run)
    op.release()
    assert result.reason == R.REASON_CANCELLED, result.message
    assert result.cycles > 0
    assert_no_move_after(cell, run)


def test_d_duration(at_work):
    op = at_work
    t0 = time.monotonic()
    run = op.start_goal(POSITION, duration=1.0)
    result = finish(op, run)
    assert result.reason == R.REASON_DURATION, result.message
    assert 0.9 < run.end_time - t0 < 3.0


def test_d_second_goal_rejected_with_reason(at_work):
    op = at_work
    first = op.start_goal(POSITION)
    try:
        second = op.start_goal(ORIENTATION)
        # Refused by the goal callback (rclpy passes no reason: ff_control logs it).
        assert second.done.wait(5.0) and not second.handle.accepted
        assert second.result is None
        time.sleep(0.3)
        assert not first.done.is_set()
    finally:
        stop(op, first)


@pytest.mark.parametrize("push, reason", [
    ({"force": (250.0, 0.0, 0.0)}, R.REASON_FORCE_LIMIT),
    ({"torque": (0.0, 0.0, 25.0)}, R.REASON_MOMENT_LIMIT),
])
def test_d_wrench_limits(cell, at_work, push, reason):
    op = at_work
    run = op.start_goal(POSITION)
    time.sleep(0.5)
    op.apply(**push)
    result = finish(op, run, timeout=5.0)
    op.release()
    assert result.reason == reason, result.message
    assert_no_move_after(cell, run)


def test_d_joint_limit(cell, at_work):
    op = at_work
    near = WORK_JOINTS.copy()
    near[5] = math.radians(358.0)                     # JT6 limit 360°, margin 1°
    op.move_joints(near)
    run = op.start_goal(ORIENTATION)
    op.apply(torque=(0.0, 0.0, -3.0))                  # about the tool axis: JT6 +
    result = finish(op, run, timeout=10.0)
    op.release()
    assert result.reason == R.REASON_JOINT_LIMIT and "joint_6" in result.message, \
        result.message
    assert_no_move_after(cell, run)
    _, q = cell.states(21, run.end_time - 10.0)
    assert np.max(q[:, 5]) <= math.radians(359.0) + 1e-6


def test_d_sensor_stale(cell, at_work):
    op = at_work
    run = op.start_goal(POSITION)
    op.apply(force=(10.0, 0.0, 0.0))
    time.sleep(0.5)
    t_fault = time.monotonic()
    op.set_parameters("sim_cell", {"fault.netft_stop": True})
    try:
        result = finish(op, run, timeout=5.0)
        assert result.reason == R.REASON_SENSOR_STALE, result.message
        assert run.end_time - t_fault < 1.5
        op.release()
        assert_no_move_after(cell, run)
    finally:
        op.release()
        op.set_parameters("sim_cell", {"fault.netft_stop": False})
        op.wait(lambda: op.wrench_base.latest_time() > time.monotonic() - 1.0, 10.0)


def test_d_controller_lost(cell, at_work):
    op = at_work
    run = op.start_goal(POSITION)
    op.apply(force=(10.0, 0.0, 0.0))
    time.sleep(0.5)
    t_fault = time.monotonic()
    op.set_parameters("sim_cell", {"fault.drop_state": True})
    try:
        result = finish(op, run, timeout=5.0)
        assert result.reason == R.REASON_CONTROLLER_LOST, result.message
        assert run.end_time - t_fault < 2.0
    finally:
        op.release()
        op.set_parameters("sim_cell", {"fault.drop_state": False})
        assert op.wait(lambda: op.connected, 15.0), "bridge did not reconnect"
    # The fault silenced the D71's states until it was cleared: judge them once it is back.
    assert_no_move_after(cell, run, states_from=time.monotonic(), held=False)


# -- parameters and diagnostics ------------------------------------------------------------


def test_gains_change_live_structural_refused_while_running(at_work):
    op = at_work
    run = op.start_goal(POSITION)
    try:
        time.sleep(0.3)
        live = op.set_parameters("ff_control", {"kp_force": [1e-4, 1e-4, 1e-4]})
        assert live[0].successful, live[0].reason
        refused = op.set_parameters("ff_control", {"pose_source": "controller"})
        assert not refused[0].successful and "structural" in refused[0].reason
        bad = op.set_parameters("ff_control", {"force_limit": 1e6})
        assert not bad[0].successful and "Max: 2000.0" in bad[0].reason, bad[0].reason
        assert not run.done.is_set()
    finally:
        stop(op, run)
        op.set_parameters("ff_control", {"kp_force": [1.5e-4, 1.5e-4, 1.5e-4]})
    # Without a goal the structural change is taken (and undone).
    assert op.set_parameters("ff_control", {"pose_source": "controller"})[0].successful
    assert op.set_parameters("ff_control", {"pose_source": "joints"})[0].successful


def test_pose_sources_agree_on_the_nominal_cell(at_work):
    op = at_work
    assert op.wait(lambda: "ff_control: pose sources" in op.diagnostics, 5.0)
    time.sleep(1.5)
    status = op.diagnostics["ff_control: pose sources"]
    assert status.level == DiagnosticStatus.OK, status.message
    values = {kv.key: float(kv.value) for kv in status.values}
    assert values["position difference [mm]"] < 1.0
    assert values["angle difference [deg]"] < 0.1


@pytest.mark.cell(ff=FF_PARAMS, sim={**TIMING, "true_base_yaw_deg": 0.5}, fresh=True)
def test_pose_source_disagreement_warns(cell, operator):
    """An arm whose base is yawed 0.5° against the model: the controller's XYZOAT and the
    kinematics disagree by more than 1 mm / 0.1°, and the diagnostics say so."""
    op = operator

    def warned():
        status = op.diagnostics.get("ff_control: pose sources")
        return status is not None and status.level == DiagnosticStatus.WARN
    assert op.wait(warned, 10.0)
    status = op.diagnostics["ff_control: pose sources"]
    assert "disagree" in status.message
    values = {kv.key: float(kv.value) for kv in status.values}
    assert values["angle difference [deg]"] == pytest.approx(0.5, abs=0.05)


def test_controller_side_loop(cell, at_work):
    """loop_location: controller: the wrench error streams as Com 4, the D71 runs the PI
    (Com 6 gains, Com 7 start); cancelling stops that loop and holds."""
    op = at_work
    assert op.set_parameters("ff_control", {"loop_location": "controller"})[0].successful
    run = None
    try:
        run = op.start_goal(POSITION)
        assert op.wait(lambda: op.loops_on[0], 5.0), "controller-side loop not started"
        t_push = time.monotonic()
        op.apply(force=(20.0, 0.0, 0.0))
        time.sleep(1.0)
        op.release()
        time.sleep(0.5)
        moved = sim_pose(cell, time.monotonic()) - sim_pose(cell, t_push)
        assert moved[0] > 0.005, f"flange moved {moved} m"
        op.cancel(run)
        result = finish(op, run)
        assert result.reason == R.REASON_CANCELLED, result.message
        assert op.wait(lambda: not op.loops_on[0], 5.0), "controller-side loop still on"
        # The loop ran on the controller: no motion command came from the PC.
        assert not cell.commands(since=t_push - 1.0, coms=(3, 8))
    finally:
        op.release()
        if run is not None:
            stop(op, run)
        assert op.set_parameters("ff_control", {"loop_location": "pc"})[0].successful


def test_without_waiting_for_completion(cell, at_work):
    """wait_for_completion false: increments are not waited for, never stacked either."""
    op = at_work
    # a waiting-mode option: the default (auto) streams hand guiding
    assert all(r.successful for r in op.set_parameters(
        "ff_control", {"wait_for_completion": False, "loop_mode": "waiting"}))
    run = None
    try:
        run = op.start_goal(POSITION)
        time.sleep(0.3)
        t_push = time.monotonic()
        op.apply(force=(20.0, 0.0, 0.0))
        time.sleep(1.5)
        op.release()
        time.sleep(0.5)
        moved = sim_pose(cell, time.monotonic()) - sim_pose(cell, t_push)
        assert moved[0] > 0.005, f"flange moved {moved} m"
        op.cancel(run)
        assert finish(op, run).reason == R.REASON_CANCELLED
        assert_no_move_after(cell, run)
    finally:
        op.release()
        if run is not None:
            stop(op, run)
        assert all(r.successful for r in op.set_parameters(
            "ff_control", {"wait_for_completion": True, "loop_mode": "auto"}))


def test_jacobian_projection_of_a_torque_about_the_tool(at_work):
    """moment_projection: jacobian (τ = Jᵀ·w): a pure 2 N·m about the tool axis is τ6 = 2."""
    op = at_work
    assert op.set_parameters("ff_control", {"moment_projection": "jacobian"})[0].successful
    try:
        op.apply(torque=(0.0, 0.0, -2.0))
        t0 = time.monotonic()

        def seen():
            _, m = op.reduced.tail(0.3)
            return op.projection == 1 and len(m) > 5 and abs(m[:, 5].mean() - 2.0) < 0.1
        assert op.wait(seen, 10.0), op.reduced.window(t0)[1][-5:]
    finally:
        op.release()
        assert op.set_parameters("ff_control", {"moment_projection": "seed"})[0].successful
