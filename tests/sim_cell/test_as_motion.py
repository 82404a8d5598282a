"""AS motion and location statements on the simulated robot (as_lang.motion, values)."""

import math
import time

import numpy as np
import pytest
from as_robot import START_DEG, braked_from_pc, main_program, robot_interpreter

from sim_cell.as_lang.values import JointVals, Trans
from sim_cell.robot import SimRobot


def run(body: str, extra: str = "", start=START_DEG, timeout: float = 10.0):
    interp, robot = robot_interpreter(main_program(body, extra), start=start)
    task = interp.execute("main")
    task.thread.join(timeout)
    assert not task.running()
    return interp, robot


def ok(body: str, **kw):
    interp, robot = run(body, **kw)
    assert not interp.errors, interp.errors
    return interp, robot


def test_trans_round_trip_compose_inverse_shift():
    t = Trans.from_xyzoat([100, 200, 300, 10, 20, 30])
    assert np.allclose(t.xyzoat(), [100, 200, 300, 10, 20, 30])
    assert np.allclose(t.compose(t.inverse()).matrix, np.eye(4), atol=1e-12)
    assert np.allclose(t.shifted(1, 2, 3).xyzoat()[:3], [101, 202, 303])
    assert np.allclose(JointVals.from_values([1, 2]).deg, [1, 2, 0, 0, 0, 0])


def test_here_point_decompose_and_location_arithmetic():
    interp, robot = ok("""
  HERE p
  HERE #j
  DECOMPOSE a[0] = p
  DECOMPOSE b[1] = #j
  POINT q = SHIFT(p BY 10, , -5)
  DECOMPOSE c[0] = q
  POINT r = p + TRANS(0, 0, 20)
  POINT s = -p + p
  DECOMPOSE e[0] = s
  dist = DISTANCE(p, q)
  x = DX(p)
  POINT #k = #PPOINT(1, 2, 3, 4, 5, 6)
  DECOMPOSE f[1] = #k""")
    xyzoat = robot.controller_xyzoat()
    g = interp.get
    assert [g("a", i) for i in range(3)] == pytest.approx(list(xyzoat[:3] * 1000), abs=1e-6)
    assert [g("a", i) for i in range(3, 6)] == \
        pytest.approx([math.degrees(v) for v in xyzoat[3:]], abs=1e-6)
    assert [g("b", i) for i in range(1, 7)] == pytest.approx(START_DEG, abs=1e-9)
    assert g("c", 0) == pytest.approx(g("a", 0) + 10)
    assert g("c", 2) == pytest.approx(g("a", 2) - 5)
    assert [g("e", i) for i in range(3)] == pytest.approx([0, 0, 0], abs=1e-9)
    assert g("dist") == pytest.approx(math.hypot(10, 5))
    assert g("x") == pytest.approx(g("a", 0))
    assert [g("f", i) for i in range(1, 7)] == [1, 2, 3, 4, 5, 6]


def test_jmove_then_break_reaches_the_joints():
    interp, robot = ok("""
  JMOVE #PPOINT(10, 25, -60, 5, -80, 15)
  BREAK
  HERE #j
  DECOMPOSE q[1] = #j""")
    assert np.allclose(np.degrees(robot.joints()), [10, 25, -60, 5, -80, 15], atol=1e-6)
    assert interp.get("q", 1) == pytest.approx(10)


def test_lmove_trans_is_a_straight_line():
    robot = SimRobot(np.radians(START_DEG))
    x, y, z, o, a, t = robot.controller_xyzoat()
    target = [x * 1000 + 30, y * 1000 - 20, z * 1000 - 40] + [math.degrees(v) for v in (o, a, t)]
    interp, robot = ok("  LMOVE TRANS(" + ", ".join(f"{v:.6f}" for v in target) + ")\n  BREAK")
    got = robot.controller_xyzoat()
    assert np.allclose(got[:3] * 1000, target[:3], atol=1e-3)


def test_program_runs_on_while_the_robot_moves_and_break_waits():
    interp, robot = ok("""
  SPEED 10 ALWAYS
  JMOVE #PPOINT(40, 20, -70, 0, -90, 0)
  t0 = TIMER(1)
  moving = 1
  BREAK
  t1 = TIMER(1)""")
    assert interp.get("t1") - interp.get("t0") > 0.1
    assert np.degrees(robot.joints()[0]) == pytest.approx(40, abs=1e-6)


def test_speed_accel_decel_apply_to_the_move():
    fast, _ = ok("  TIMER 1 = 0\n  JMOVE #PPOINT(30, 20, -70, 0, -90, 0)\n  BREAK\n  t = TIMER(1)")
    slow, robot = ok("  SPEED 20\n  ACCEL 50 ALWAYS\n  DECEL 50\n  ACCURACY 1 ALWAYS\n"
                     "  TIMER 1 = 0\n  JMOVE #PPOINT(30, 20, -70, 0, -90, 0)\n  BREAK\n"
                     "  t = TIMER(1)")
    assert slow.get("t") > 2 * fast.get("t")
    assert robot.settings.speed_percent == 20 and robot.settings.accel_percent == 50


def test_speed_mm_s_sets_the_linear_speed():
    interp, robot = ok("""
  HERE p
  SPEED 50 MM/S
  TIMER 1 = 0
  LMOVE SHIFT(p BY 50, 0, 0)
  BREAK
  t = TIMER(1)""")
    assert 1.0 <= interp.get("t") < 1.6  # 50 mm at 50 mm/s plus ramps
    assert robot.settings.mech_speed == pytest.approx(0.05)


def test_drive_and_draw():
    interp, robot = ok("""
  DRIVE 1, 15
  BREAK
  HERE p0
  DRAW 0, 0, -20
  BREAK
  HERE p1
  d = DZ(p1) - DZ(p0)""")
    assert np.degrees(robot.joints()[0]) == pytest.approx(15, abs=1e-6)
    assert interp.get("d") == pytest.approx(-20, abs=1e-3)


def test_brake_from_a_pc_task_stops_the_robot():
    interp, robot = braked_from_pc("""
  SPEED 5 ALWAYS
  JMOVE #PPOINT(90, 20, -70, 0, -90, 0)
  BREAK
  after = 1""")
    assert not robot.moving()
    assert 1 < np.degrees(robot.joints()[0]) < 60
    interp.stop()


def test_inrange_and_out_of_range_motion_stops_the_program():
    interp, robot = run("""
  a = INRANGE(#PPOINT(0, 20, -70, 0, -90, 0))
  b = INRANGE(#PPOINT(200, 0, 0, 0, 0, 0))
  c = INRANGE(TRANS(3000, 0, 0, 0, 0, 0))
  JMOVE #PPOINT(200, 0, 0, 0, 0, 0)
  never = 1""")
    assert (interp.get("a"), interp.get("b"), interp.get("c")) == (0, 1, 1)
    err = interp.errors[0]
    assert "out of motion range" in str(err) and "joint_1" in str(err)
    assert err.line == 6 and "destination" in err.values
    assert "never" not in interp.vals


def test_pc_programs_cannot_move_the_robot():
    interp, _ = robot_interpreter(".PROGRAM pc()\n  JMOVE #PPOINT(1, 20, -70, 0, -90, 0)\n.END\n")
    interp.pcexecute("pc", 1).thread.join(2)
    assert "PC program cannot move the robot" in str(interp.errors[0])


@pytest.mark.parametrize("body, message", [
    ("  SPEED 0", "outside (0, 100]"),
    ("  ACCEL 120", "outside [1, 100]"),
    ("  POINT p = #PPOINT(1)", "a transformation needed"),
    ("  LMOVE nowhere", "location variable nowhere is not defined"),
    ("  TOOL TRANS(0, 0, 100)", "only NULL"),
    ("  POINT p = SHIFT(#PPOINT(1) BY 1, 2, 3)", "SHIFT needs a transformation"),
])
def test_location_errors(body, message):
    interp, _ = run(body)
    assert message in str(interp.errors[0])


def test_motor_power_off_is_a_motion_error():
    interp, robot = robot_interpreter(main_program("  JMOVE #PPOINT(1, 20, -70, 0, -90, 0)"))
    robot.set_motor_power(False)
    interp.execute("main").thread.join(2)
    assert "motor power is off" in str(interp.errors[0])
    time.sleep(0.05)
