"""The simulated arm's hold (Com 9 -> BRAKE): an instant stop, or braking at a deceleration.

A real arm brakes along its path: from speed v at a deceleration a it travels v^2 / (2 a)
and takes v / a (issue 16: release travel). With a = 0 (the ``ideal`` profile) it stands at
once. A fake clock drives the robot, so every figure is exact, not timed.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim_cell.d71_backend import make_d71
from sim_cell.d71_config import D71Config
from sim_cell.errors import MotionError
from sim_cell.robot import STATUS_MOVING, SimRobot, SpeedSettings
from support import ROOT

HOME = np.radians([0.0, 20.0, -70.0, 0.0, -90.0, 0.0])
V = 0.1          # [m/s] cruise: 1 m/s mechanical speed x 10 %
LENGTH = 0.1     # [m] the move: +100 mm along X


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def cruising(decel: float) -> tuple[SimRobot, Clock]:
    """A robot 0.5 s into a 100 mm linear move at 0.1 m/s (cruising since 0.1 s)."""
    clock = Clock()
    robot = SimRobot(HOME, clock=clock)
    robot.set_speed(SpeedSettings(speed_percent=10.0))
    robot.set_hold_decel(decel)
    rotation, position = robot.controller_pose()
    robot.move_linear(rotation, position + np.array([LENGTH, 0.0, 0.0]))
    clock.t += 0.5
    return robot, clock


def flange(robot: SimRobot) -> np.ndarray:
    return robot.controller_pose()[1].copy()


def speed(robot: SimRobot, clock: Clock, h: float = 1e-4) -> float:
    a = robot.nominal.forward(robot.joints_at(clock.t - h))[1]
    b = robot.nominal.forward(robot.joints_at(clock.t))[1]
    return float(np.linalg.norm(b - a)) / h


def test_without_a_hold_deceleration_the_arm_stands_at_once():
    robot, clock = cruising(0.0)
    assert speed(robot, clock) == pytest.approx(V, rel=1e-3)
    at = flange(robot)
    robot.hold()
    assert not robot.moving() and not robot.status_bits() & STATUS_MOVING
    clock.t += 1.0
    assert np.linalg.norm(flange(robot) - at) < 1e-9


@pytest.mark.parametrize("decel", [2.5, 10.0])
def test_a_hold_brakes_along_the_path_over_v2_over_2a(decel):
    robot, clock = cruising(decel)
    at, t_hold = flange(robot), clock.t
    robot.hold()
    stop_time = V / decel
    travel = V * V / (2.0 * decel)
    speeds = []
    while clock.t < t_hold + stop_time - 1e-3:       # braking: moving, slower and slower
        clock.t += 1e-3
        assert robot.moving() and robot.status_bits() & STATUS_MOVING
        speeds.append(speed(robot, clock))
    assert all(b < a for a, b in zip(speeds, speeds[1:], strict=False))
    assert speeds[0] == pytest.approx(V - decel * 1e-3, rel=0.02)   # 1 ms into the stop
    clock.t = t_hold + stop_time + 1e-6
    assert not robot.moving()
    stopped = flange(robot)
    clock.t += 1.0
    assert np.linalg.norm(flange(robot) - stopped) < 1e-9      # and stays there
    moved = stopped - at
    assert np.linalg.norm(moved) == pytest.approx(travel, rel=0.02)
    # along the move's direction (+X), not off the path
    assert moved[0] == pytest.approx(travel, rel=0.02)
    assert np.linalg.norm(moved[1:]) < 0.02 * travel


@pytest.mark.parametrize("decel", [0.0, 2.5])
def test_a_hold_taken_late_brakes_from_the_time_it_was_taken(decel):
    """The emulator's thread may come to a hold after the PC scan that took it (a busy
    machine): the arm brakes from the scan, as the controller it emulates would have."""
    on_time, clock_a = cruising(decel)
    t_scan = clock_a.t
    on_time.hold()
    clock_a.t += 1.0
    late, clock_b = cruising(decel)
    clock_b.t += 0.009                              # the thread comes 9 ms late
    late.hold(at=t_scan)
    clock_b.t += 1.0
    np.testing.assert_allclose(flange(late), flange(on_time), atol=1e-9)
    # never from the future, nor from before the motion's last change
    ahead, clock_c = cruising(decel)
    ahead.hold(at=clock_c.t + 1.0)
    clock_c.t += 2.0
    np.testing.assert_allclose(flange(ahead), flange(on_time), atol=1e-9)
    early, clock_d = cruising(decel)
    start = early.nominal.forward(early.joints_at(clock_d.t - 0.5))[1]
    early.hold(at=clock_d.t - 10.0)                 # before the move began: stands at its start
    clock_d.t += 1.0
    assert np.linalg.norm(flange(early) - start) < 1e-6


def test_the_held_move_never_completes_and_a_second_hold_does_not_go_further():
    robot, clock = cruising(2.5)
    held, at = robot._motion, flange(robot)
    robot.hold()
    assert held.held and not robot.wait(held, timeout=0.0)
    clock.t += 0.01                                 # a quarter into the 40 ms stop
    robot.hold()
    clock.t += 1.0
    assert not robot.moving()
    assert np.linalg.norm(flange(robot) - at) <= V * V / (2.0 * 2.5) * 1.02


def test_a_hold_braking_slower_than_the_move_never_carries_the_arm_past_its_target():
    """Near its target a move decelerates harder than a weak hold would: the arm stops
    where the move ends, never beyond (a real controller's stop stays on the path)."""
    clock = Clock()
    robot = SimRobot(HOME, clock=clock)
    robot.set_speed(SpeedSettings(speed_percent=10.0))      # its own decel: 1 m/s^2
    robot.set_hold_decel(0.2)                              # braking 25 mm from 0.1 m/s
    rotation, position = robot.controller_pose()
    target = position + np.array([LENGTH, 0.0, 0.0])
    motion = robot.move_linear(rotation, target)
    clock.t = motion.end - 0.05                            # 1.25 mm before the target
    robot.hold()
    assert robot.moving()
    clock.t += 2.0
    assert not robot.moving() and not robot.wait(motion, timeout=0.0)   # held: never done
    assert np.linalg.norm(flange(robot) - target) < 1e-6


def test_a_move_started_while_braking_starts_where_the_arm_is():
    robot, clock = cruising(2.5)
    robot.hold()
    clock.t += 0.02
    here = robot.joints()
    motion = robot.move_joints(HOME)
    assert np.allclose(motion.waypoints[0], here)
    assert np.allclose(robot.joints(), here)


def test_a_hold_at_rest_changes_nothing_and_bad_decelerations_are_refused():
    clock = Clock()
    robot = SimRobot(HOME, clock=clock)
    robot.set_hold_decel(2.5)
    robot.hold()
    assert not robot.moving() and np.allclose(robot.joints(), HOME)
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(MotionError, match="hold deceleration"):
            robot.set_hold_decel(bad)
    assert robot.hold_decel == 2.5


@pytest.mark.parametrize("backend", ["python", "as"])
@pytest.mark.parametrize("name,decel", [("ideal", 0.0), ("conservative", 2.5)])
def test_both_backends_take_the_hold_deceleration_from_the_timing_file(backend, name, decel):
    robot = SimRobot(HOME)
    robot.set_hold_decel(7.0)
    d71 = make_d71(backend, robot, "127.0.0.1", 0, D71Config(),
                   timing_file=str(ROOT / "config" / f"d71_timing_{name}.yaml"))
    try:
        assert robot.hold_decel == decel
    finally:
        d71.stop()
