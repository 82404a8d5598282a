"""Test helper: an AS interpreter whose motion statements move a simulated robot.

The common set-up of the AS motion, blending and runtime tests (tests/sim_cell/): a
:class:`~sim_cell.robot.SimRobot` standing at :data:`START_DEG`, bound to a fresh
:class:`~sim_cell.as_lang.runtime.Interpreter` of one program file, output discarded.
"""

from __future__ import annotations

import numpy as np

from sim_cell.as_lang import parse
from sim_cell.as_lang.motion import RobotBinding
from sim_cell.as_lang.runtime import Interpreter
from sim_cell.robot import SimRobot
from support import wait_until

#: The arm's pose at the start of every test [deg]: clear of limits and singularities.
START_DEG = [0.0, 20.0, -70.0, 0.0, -90.0, 0.0]


def main_program(body: str, extra: str = "") -> str:
    """AS text of ``.PROGRAM main()`` with ``body`` (then ``extra``: more programs)."""
    return ".PROGRAM main()\n" + body + "\n.END\n" + extra


def robot_interpreter(text: str, start=START_DEG, latency: float = 0.0,
                      overhead: float = 0.0) -> tuple[Interpreter, SimRobot]:
    """Return (interpreter of the AS file ``text``, the robot its motion statements move).

    Args:
        text: the whole AS file (parsed as ``m.as``).
        start: the robot's joints at the start [deg].
        latency: the binding's start_latency [s] (planner-to-servo delay of each move).
        overhead: the binding's completion_overhead [s] (arrival to completion).
    """
    robot = SimRobot(np.radians(start))
    binding = RobotBinding(robot)
    binding.start_latency, binding.completion_overhead = latency, overhead
    return Interpreter(parse(text, "m.as"), motion=binding, output=lambda s: None), robot


#: A PC program that brakes the robot (BRAKE) 0.3 s after it starts.
STOPPER = ".PROGRAM stopper()\n  TWAIT 0.3\n  BRAKE\n.END\n"


def braked_from_pc(body: str) -> tuple[Interpreter, SimRobot]:
    """Run ``.PROGRAM main()`` with ``body`` and :data:`STOPPER` as PC task 1 beside it;
    return once main has set ``after`` (the caller stops the interpreter).

    Raises:
        AssertionError: ``after`` not set within 5 s.
    """
    interp, robot = robot_interpreter(main_program(body, STOPPER))
    interp.execute("main")
    interp.pcexecute("stopper", 1)
    assert wait_until(lambda: "after" in interp.vals, 5.0), interp.errors
    return interp, robot
