"""CP blending, ACCURACY and completion in the AS interpreter's motion model (as_lang.motion,
robot.SimRobot.blend_path): real interpreter tasks moving the simulated robot."""

import contextlib
import time

import numpy as np
import pytest
from as_robot import braked_from_pc, main_program, robot_interpreter
from flange_motion import FlangeSampler, moving_window, stops

from support import wait_until

# Three collinear 20 mm steps along X at 100 mm/s (each move reaches its cruise speed and
# decelerates over its last 5 mm: ACCURACY 10 blends from the deceleration start).
STEPS = """
  HERE p0
  SPEED 100 MM/S ALWAYS
  ACCURACY 10 ALWAYS
  LMOVE SHIFT(p0 BY 20, 0, 0)
  LMOVE SHIFT(p0 BY 40, 0, 0)
  LMOVE SHIFT(p0 BY 60, 0, 0)
  BREAK
  done = 1
"""


def run(body: str, latency: float = 0.0, overhead: float = 0.0, sample: bool = False):
    interp, robot = robot_interpreter(main_program(body), latency=latency, overhead=overhead)
    sampler = FlangeSampler(robot)
    with sampler if sample else contextlib.nullcontext():
        task = interp.execute("main")
        task.thread.join(20.0)
    assert not task.running()
    assert not interp.errors, interp.errors
    return interp, robot, sampler


@pytest.mark.parametrize("latency", [0.0, 0.05])
def test_with_cp_on_the_flange_never_stops_between_blended_moves(latency):
    interp, robot, sampler = run(STEPS, latency=latency, overhead=0.05, sample=True)
    speeds = moving_window(sampler.speeds())
    assert speeds.min() > 0.5 * speeds.max(), speeds.min()
    p0 = interp.locs["p0"].position_m()
    assert np.allclose(robot.controller_pose()[1], p0 + [0.06, 0, 0], atol=1e-6)


def test_with_cp_off_the_robot_stops_at_each_target():
    interp, robot, sampler = run("  SWITCH CP = OFF\n" + STEPS, overhead=0.05, sample=True)
    speeds = moving_window(sampler.speeds())
    assert stops(speeds) == 2, speeds  # at the 20 mm and the 40 mm targets
    assert interp.get("done") == 1


def test_a_move_that_comes_after_the_blend_point_stops_at_the_target():
    # A 20 mm move at 100 mm/s lasts 0.3 s; with ACCURACY 1 its blend point is 1 mm before
    # the target, 0.255 s after its start. The second LMOVE, reached 0.28 s after the
    # first, is too late: the robot stops at the first target.
    body = """
  HERE p0
  SPEED 100 MM/S ALWAYS
  LMOVE SHIFT(p0 BY 20, 0, 0)
  TWAIT 0.28
  LMOVE SHIFT(p0 BY 40, 0, 0)
  BREAK
"""
    _, _, sampler = run(body, overhead=0.05, sample=True)
    speeds = moving_window(sampler.speeds())
    assert speeds.min() < 1e-4
    # and in time, it blends
    _, _, sampler = run(body.replace("TWAIT 0.28", "TWAIT 0.02"), overhead=0.05, sample=True)
    assert moving_window(sampler.speeds(), 0.2).min() > 0.2 * sampler.speeds().max()


def corner_run(accuracy_mm: float):
    """A 20 mm move along X then one along Y, blended with ``accuracy_mm``; returns the
    closest approach [m] of the planned path to the corner and its lowest speed [m/s]."""
    body = f"""
  HERE p0
  SPEED 100 MM/S ALWAYS
  ACCURACY {accuracy_mm} ALWAYS
  TIMER 1 = 0
  LMOVE SHIFT(p0 BY 20, 0, 0)
  LMOVE SHIFT(p0 BY 20, 20, 0)
  t1 = TIMER(1)
  BREAK
"""
    t0 = time.monotonic()
    interp, robot, _ = run(body)
    corner = interp.locs["p0"].position_m() + [0.02, 0, 0]
    # the plan of the blended pair, evaluated on the robot's clock (deterministic)
    ts = np.arange(t0, robot.now(), 0.001)
    pos = np.array([robot.nominal.forward(robot.joints_at(t))[1] for t in ts])
    speeds = np.linalg.norm(np.diff(pos, axis=0), axis=1) / 0.001
    return float(np.min(np.linalg.norm(pos - corner, axis=1))), moving_window(speeds).min()


def test_accuracy_sets_how_close_the_blended_path_passes_the_target():
    near, slow = corner_run(1.0)
    far, fast = corner_run(10.0)
    # a small ACCURACY: the robot decelerates into the 1 mm zone before it turns
    assert near <= 0.001 + 1e-4
    assert far > 2 * near
    assert 0 < slow < fast  # never stops, slows down more with the small ACCURACY


def test_completion_of_a_stopping_move_comes_completion_overhead_after_arrival():
    interp, robot = robot_interpreter("""
.PROGRAM main()
  JMOVE #PPOINT(10, 20, -70, 0, -90, 0)
  BREAK
  done = 1
.END
""", overhead=1.0)
    interp.execute("main")
    assert wait_until(lambda: np.degrees(robot.joints()[0]) > 10 - 1e-9, 5.0)
    assert not robot.moving()
    assert "done" not in interp.vals  # arrived, but the completion check still runs
    assert wait_until(lambda: "done" in interp.vals, 5.0)
    interp.stop()


def test_a_blended_move_takes_over_without_the_completion_overhead():
    # Overhead 1 s: were the first move completed by stopping, the second LMOVE would
    # return at least 1 s after the first arrived; blended, it returns before the first
    # move's target is reached.
    interp, robot = robot_interpreter("""
.PROGRAM main()
  JMOVE #PPOINT(10, 20, -70, 0, -90, 0)
  JMOVE #PPOINT(20, 20, -70, 0, -90, 0)
  HERE #at
  BREAK
.END
""", overhead=1.0)
    task = interp.execute("main")
    task.thread.join(10.0)
    assert not interp.errors, interp.errors
    assert interp.locs["#at"].deg[0] < 10.0
    assert np.degrees(robot.joints()[0]) == pytest.approx(20.0, abs=1e-6)


def test_brake_drops_a_move_waiting_to_blend():
    interp, robot = braked_from_pc("""
  SPEED 5 ALWAYS
  JMOVE #PPOINT(30, 20, -70, 0, -90, 0)
  JMOVE #PPOINT(60, 20, -70, 0, -90, 0)
  after = 1
  BREAK""")
    q = np.degrees(robot.joints()[0])
    time.sleep(0.2)
    assert not robot.moving()
    assert np.degrees(robot.joints()[0]) == pytest.approx(q) and 0 < q < 30
    interp.stop()


def test_switch_cp_reads_back_and_only_cp_can_be_set():
    interp, _, _ = run("  a = SWITCH(CP)\n  SWITCH CP = OFF\n  b = SWITCH(CP)")
    assert (interp.get("a"), interp.get("b")) == (-1, 0)
    with pytest.raises(Exception, match="only the CP switch"):
        robot_interpreter(main_program("  SWITCH POWER = OFF"))


def test_accuracy_without_always_applies_to_the_next_move_only():
    # ACCURACY 10 for the first move only: the turn at its target is cut wide, the turn
    # at the second target (ACCURACY 1 ALWAYS) passes within 1 mm.
    body = """
  HERE p0
  SPEED 100 MM/S ALWAYS
  ACCURACY 1 ALWAYS
  ACCURACY 10
  LMOVE SHIFT(p0 BY 20, 0, 0)
  LMOVE SHIFT(p0 BY 20, 20, 0)
  LMOVE SHIFT(p0 BY 40, 20, 0)
  BREAK
"""
    t0 = time.monotonic()
    interp, robot, _ = run(body)
    p0 = interp.locs["p0"].position_m()
    ts = np.arange(t0, robot.now(), 0.001)
    pos = np.array([robot.nominal.forward(robot.joints_at(t))[1] for t in ts])
    first = np.min(np.linalg.norm(pos - (p0 + [0.02, 0, 0]), axis=1))
    second = np.min(np.linalg.norm(pos - (p0 + [0.02, 0.02, 0]), axis=1))
    assert second <= 0.001 + 1e-4, second
    assert first > 1.5 * second, (first, second)
