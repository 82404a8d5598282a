"""AS motion and location statements bound to the simulated robot (:class:`SimRobot`).

Motion semantics of AS as modelled here:

- A motion statement (JMOVE, LMOVE) hands its move to the motion planner and the robot
  program goes on at once (look-ahead): the step after it runs while the robot moves.
  The arm starts ``start_latency`` [s] after the planner took the move (a profile's
  command latency: the delay from the planner to the moving arm).
- The next motion statement waits for the running move. With the CP switch ON
  (``SWITCH CP = ON``, the default) a move already waiting when the running one reaches
  its blend point is blended into it: it starts there, the two overlap and the arm does
  not stop. The blend point is where the running move begins to decelerate, or later,
  where its remaining path is down to the ACCURACY distance [mm] (a small ACCURACY makes
  the arm slow down more and pass closer to the target). The statement returns when the
  planner takes the move, ``start_latency`` before the arm reaches that point: the move
  before it counts as done there.
- With CP OFF, or a move that comes too late (after the blend point less the latency),
  the arm stops at the target: the running move is complete ``completion_overhead`` [s]
  (the deceleration's settling and the controller's completion check) after its time
  law ends, and the next starts no earlier than that.
- BREAK waits until the current move is complete (with the overhead), DRIVE / DRAW /
  TDRAW (relative to where the arm is) likewise before they start. BRAKE stops the robot
  at once (also from a PC program) and drops a move waiting to blend.

SPEED / ACCEL / DECEL / ACCURACY apply to the next move only unless ALWAYS is given; a
move's ACCURACY sets how a following move blends into it. Kinematics and the motion model
are the robot's (:mod:`sim_cell.fs06n`, :mod:`sim_cell.robot`); locations are in mm and
degrees, converted at this boundary.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from sim_cell import fs06n
from sim_cell.as_lang import ast as A
from sim_cell.as_lang import values as V
from sim_cell.as_lang.access import element_after
from sim_cell.as_lang.builtins import as_int
from sim_cell.as_lang.errors import ASHalt, ASRuntimeError
from sim_cell.errors import MotionError
from sim_cell.robot import STATUS_MOTOR_POWER

log = logging.getLogger(__name__)

WAIT_SLICE = 0.05  # [s]


class NoRobot:
    """Motion binding of an interpreter without a robot: every motion statement fails."""

    def _none(self, *args, **kwargs):
        raise ASRuntimeError("motion statement without a robot: no robot is bound "
                             "(python -m sim_cell.as_lang run --robot binds a simulated one)")

    here = here_joints = destination = inrange = move = drive = draw = _none
    wait_done = set_speed = set_accel = set_decel = set_accuracy = _none
    cp = True

    def brake(self) -> None:
        pass

    brake_for_hold = brake


class RobotBinding:
    """Motion statements of one interpreter acting on one :class:`SimRobot`.

    Args:
        robot: the simulated robot.
        mech_speed: linear speed [m/s] of LMOVE at SPEED 100 (the D71's setting; Com 5
            changes it through the program's SPEED ... MM/S).
    """

    def __init__(self, robot, mech_speed: float = 1.0) -> None:
        from sim_cell.robot import SpeedSettings

        self._settings_cls = SpeedSettings
        self.robot = robot
        self.mech_speed = mech_speed
        self._motion = None
        self._dest: V.JointVals | None = None
        self.always = {"speed": 100.0, "accel": 100.0, "decel": 100.0, "mm_s": None}
        self.once: dict[str, float] = {}
        self.accuracy = 1.0  # [mm] ACCURACY ... ALWAYS
        self._acc_once: float | None = None  # ACCURACY without ALWAYS: the next move only
        self._acc_current = 1.0  # [mm] accuracy of the current move (its blend point)
        self.cp = True  # the CP switch: blend a waiting move into the running one
        # [s] planner -> arm delay outside the program (a timing profile's command
        # latency): the arm starts a move this long after the planner took it.
        self.start_latency = 0.0
        # [s] a move that stops is complete this long after its time law ends (settling
        # and the completion check; a timing profile's completion overhead).
        self.completion_overhead = 0.0
        self._redo = None  # restarts the current move (CONTINUE after HOLD)
        self._resume = False  # the current move was held by HOLD: CONTINUE resumes it

    # --- locations --------------------------------------------------------------------
    def here(self) -> V.Trans:
        rot, pos = self.robot.controller_pose()
        return V.Trans.from_pose(rot, pos)

    def here_joints(self) -> V.JointVals:
        return V.JointVals(np.degrees(self.robot.joints()))

    def destination(self, joints: bool):
        dest = self._dest or self.here_joints()
        if joints:
            return dest
        rot, pos = self.robot.nominal.forward(dest.radians())
        return V.Trans.from_pose(rot, pos)

    def inrange(self, loc) -> float:
        """INRANGE: 0 when ``loc`` is reachable within the joint limits, else 1."""
        try:
            self._joints_for(loc)
        except ASRuntimeError:
            return 1.0
        return 0.0

    def _joints_for(self, loc) -> np.ndarray:
        if isinstance(loc, V.JointVals):
            q = loc.radians()
            violation = fs06n.limit_violation(q)
            if violation:
                raise ASRuntimeError(f"destination out of motion range: {violation}",
                                     values={"destination": loc})
            return q
        try:
            return self.robot.nominal.inverse(loc.rotation(), loc.position_m(),
                                              self.robot.joints())
        except fs06n.KinematicsError as err:
            raise ASRuntimeError(f"destination out of motion range: {err}",
                                 values={"destination": loc}) from None

    # --- speed settings ---------------------------------------------------------------
    def set_speed(self, value: float, unit: str, always: bool) -> None:
        if unit == "%":
            if not 0.0 < value <= 100.0:
                raise ASRuntimeError(f"SPEED {value} outside (0, 100] %")
            key, v = "speed", value
        elif unit in ("MM/S", "MM/MIN"):
            mm_s = value / 60.0 if unit == "MM/MIN" else value
            if not 0.0 < mm_s <= fs06n.MAX_LINEAR_SPEED * 1000.0:
                raise ASRuntimeError(f"SPEED {value} {unit} outside (0, "
                                     f"{fs06n.MAX_LINEAR_SPEED * 1000:.0f}] mm/s")
            key, v = "mm_s", mm_s
        else:
            raise ASRuntimeError(f"SPEED in {unit} is not supported")
        if always:
            self.always[key] = v
            if key == "speed":
                self.always["mm_s"] = None
        else:
            self.once[key] = v

    def _set_percent(self, key: str, value: float, always: bool) -> None:
        if not 1.0 <= value <= 100.0:
            raise ASRuntimeError(f"{key.upper()} {value} outside [1, 100] %")
        if always:
            self.always[key] = value
        else:
            self.once[key] = value

    def set_accel(self, value: float, always: bool) -> None:
        self._set_percent("accel", value, always)

    def set_decel(self, value: float, always: bool) -> None:
        self._set_percent("decel", value, always)

    def set_accuracy(self, value: float, always: bool) -> None:
        if value < 0:
            raise ASRuntimeError(f"ACCURACY {value} mm < 0")
        if always:
            self.accuracy, self._acc_once = value, None
        else:
            self._acc_once = value

    def _apply_settings(self) -> None:
        s = {**self.always, **self.once}
        self.once = {}
        speed, mech = s["speed"], self.mech_speed
        if s["mm_s"] is not None:
            speed, mech = 100.0, s["mm_s"] / 1000.0
        try:
            self.robot.set_speed(self._settings_cls(
                speed_percent=max(1.0, speed), accel_percent=s["accel"],
                decel_percent=s["decel"], mech_speed=mech))
        except MotionError as err:
            raise ASRuntimeError(f"speed settings refused: {err}") from None

    # --- moves ------------------------------------------------------------------------
    def _sleep_until(self, deadline: float, task) -> None:
        """Sleep until the robot's clock reads ``deadline`` (ASHalt if the task aborts)."""
        while True:
            left = deadline - self.robot.now()
            if left <= 0.0:
                return
            if task.aborted:
                raise ASHalt()
            time.sleep(min(WAIT_SLICE, left))

    def wait_done(self, task) -> None:
        """Block ``task`` until the current move is complete (BREAK, or before a move that
        does not blend): arrived, plus the completion overhead. A move held by the
        operator's HOLD resumes after CONTINUE, as on the controller."""
        while True:
            motion = self._motion
            if motion is None:
                return
            while not self.robot.wait(motion, WAIT_SLICE):
                if task.aborted:
                    raise ASHalt()
                if motion.held or not self.robot.moving():
                    break
            if self._motion is not motion:
                continue  # resumed by CONTINUE (a new move to the same destination), braked
            interp = getattr(task, "interp", None)
            if motion.held and self._resume and interp is not None and self._redo is not None:
                interp.wait_continue(task)
                self.resume_held()
                continue
            if not motion.held and motion.law is not None and self.completion_overhead > 0:
                self._sleep_until(motion.end + self.completion_overhead, task)
            break
        if self._motion is motion:
            self._motion = None
        if motion.held and not self.robot.status_bits() & STATUS_MOTOR_POWER:
            # As on the controller: losing motor power mid-move stops the robot program.
            raise ASRuntimeError("motion stopped: motor power went off during the move")

    def check_fault(self) -> None:
        """Raise the motion error of a move the controller stopped: motor power lost."""
        m = self._motion
        if m is not None and m.held and not self.robot.status_bits() & STATUS_MOTOR_POWER:
            self._motion = None
            raise ASRuntimeError("motion stopped: motor power went off during the move")

    def resume_held(self) -> None:
        """CONTINUE (:meth:`Interpreter.cont`): the move held by HOLD goes on to its
        destination."""
        if self._resume and self._redo is not None:
            self._resume = False
            self._redo()

    def brake_for_hold(self) -> None:
        """HOLD: stop the robot now; the move is resumed by CONTINUE (see wait_done)."""
        self._resume = self._motion is not None and self.robot.moving()
        self.robot.hold()

    def _plan(self, kind: str, loc, start: np.ndarray):
        """(waypoints, linear length [m], destination joints [deg]) of a move from
        ``start`` joints [rad] to ``loc``; ASRuntimeError when it cannot be reached."""
        try:
            if kind == "J":
                q = self._joints_for(loc)
                return np.vstack([start, q]), 0.0, q
            if isinstance(loc, V.JointVals):
                rot, pos = self.robot.nominal.forward(self._joints_for(loc))
                loc = V.Trans.from_pose(rot, pos)
            wp, length = self.robot.plan_linear(loc.rotation(), loc.position_m(), start)
            return wp, length, wp[-1]
        except MotionError as err:
            raise ASRuntimeError(f"motion error: {err}", values={"destination": loc}) from None

    def _blend(self, kind: str, loc, t_stmt: float, task) -> bool:
        """Blend the move into the running one if it is in time (CP on); return True if
        it was (the statement then returns when the planner takes it)."""
        prev = self._motion
        if not self.cp or prev is None or prev.held or prev.law is None:
            return False
        at = self.robot.blend_time(prev, self._acc_current / 1000.0)
        if at is None or t_stmt + self.start_latency > at:
            return False  # too late: the arm stops at the target first
        wp, length, q = self._plan(kind, loc, prev.target)
        try:
            motion = self.robot.blend_path(wp, length, at, prev)
        except MotionError as err:
            log.debug("no blend (%s): the arm stops at the target", err)
            return False
        self._set_current(motion, kind, loc, q)
        self._sleep_until(at - self.start_latency, task)
        return True

    def _set_current(self, motion, kind: str, loc, q: np.ndarray) -> None:
        self._motion = motion
        self._dest = V.JointVals(np.degrees(q))
        if kind == "J":
            self._redo = lambda: setattr(self, "_motion", self.robot.move_joints(q))
        else:
            rot, pos = self.robot.nominal.forward(q)
            self._redo = lambda: setattr(self, "_motion", self.robot.move_linear(rot, pos))

    def move(self, kind: str, loc, task) -> None:
        """JMOVE (kind "J") or LMOVE ("L") to ``loc``: blended into the running move or
        after it (see the module docstring)."""
        if not isinstance(loc, (V.Trans, V.JointVals)):
            raise ASRuntimeError(f"{kind}MOVE needs a location, got {loc!r}")
        t_stmt = self.robot.now()
        self._apply_settings()  # the settings of this move (the running one keeps its own)
        accuracy = self.accuracy if self._acc_once is None else self._acc_once
        self._acc_once = None
        if self._blend(kind, loc, t_stmt, task):
            self._acc_current = accuracy
            return
        self.wait_done(task)
        wp, length, q = self._plan(kind, loc, self.robot.joints())
        try:
            motion = self.robot.start_path(wp, length, at=max(self.robot.now(),
                                                              t_stmt + self.start_latency))
        except MotionError as err:
            raise ASRuntimeError(f"motion error: {err}", values={"destination": loc}) from None
        self._set_current(motion, kind, loc, q)
        self._acc_current = accuracy

    def drive(self, joint: int, delta_deg: float, speed: float | None, task) -> None:
        """DRIVE joint, angle[, speed %]: move one joint by ``delta_deg``."""
        if not 1 <= joint <= 6:
            raise ASRuntimeError(f"DRIVE joint {joint} outside 1..6")
        self.wait_done(task)
        if speed is not None:
            self.set_speed(speed, "%", False)
        q = np.degrees(self.robot.joints())
        q[joint - 1] += delta_deg
        self.move("J", V.JointVals(q), task)

    def draw(self, deltas: list[float], speed: float | None, tool: bool, task) -> None:
        """DRAW (base axes) / TDRAW (tool axes): move linearly by X, Y, Z [mm], O, A, T."""
        self.wait_done(task)
        if speed is not None:
            self.set_speed(speed, "%", False)
        d = list(deltas) + [0.0] * (6 - len(deltas))
        here = self.here()
        if tool:
            target = here.compose(V.Trans.from_xyzoat(d))
        else:
            x = here.xyzoat()
            target = V.Trans.from_xyzoat([a + b for a, b in zip(x, d, strict=True)])
        self.move("L", target, task)

    def brake(self) -> None:
        self.robot.hold()
        self._motion = None
        self._resume = False


# --- statements -----------------------------------------------------------------------
def _robot_only(fr, name: str) -> None:
    if fr.task.number != 0:
        raise ASRuntimeError(f"{name} is a robot program statement; a PC program cannot "
                             "move the robot")


def _c_move(c, st: A.Cmd):
    kind = st.keyword[0]
    loc = c.loc(st.args[0])
    motion = c.interp.motion
    name = st.keyword

    def move(fr):
        _robot_only(fr, name)
        motion.move(kind, loc(fr), fr.task)
    return move


def _c_drive(c, st: A.Cmd):
    joint, angle = c.expr(st.args[0]), c.expr(st.args[1])
    speed = c.expr(st.args[2]) if len(st.args) > 2 else None
    motion = c.interp.motion

    def drive(fr):
        _robot_only(fr, "DRIVE")
        motion.drive(as_int("DRIVE joint", joint(fr)), float(angle(fr)),
                     float(speed(fr)) if speed else None, fr.task)
    return drive


def _c_draw(c, st: A.Cmd):
    parts = [c.expr(a) for a in st.args]
    motion = c.interp.motion
    tool = st.keyword == "TDRAW"

    def draw(fr):
        _robot_only(fr, st.keyword)
        values = [float(p(fr)) for p in parts]
        speed = values[6] if len(values) > 6 else None
        motion.draw(values[:6], speed, tool, fr.task)
    return draw


def _c_break(c, st: A.Cmd):
    motion = c.interp.motion

    def break_(fr):
        if fr.task.number == 0:
            motion.wait_done(fr.task)
    return break_


def _c_brake(c, st: A.Cmd):
    motion = c.interp.motion
    return lambda fr: motion.brake()


def _c_setting(c, st: A.Cmd):
    value = c.expr(st.args[0])
    motion = c.interp.motion
    always = st.opts.get("always", False)
    unit = st.opts.get("unit", "%")
    kw = st.keyword

    def setting(fr):
        v = value(fr)
        if isinstance(v, str):
            raise ASRuntimeError(f"{kw} needs a number, got {v!r}")
        if kw == "SPEED":
            motion.set_speed(float(v), unit, always)
        elif kw == "ACCEL":
            motion.set_accel(float(v), always)
        elif kw == "DECEL":
            motion.set_decel(float(v), always)
        else:
            motion.set_accuracy(float(v), always)
    return setting


def _c_here(c, st: A.Cmd):
    target = st.args[0]
    ref = c.loc_ref(target)
    motion = c.interp.motion
    joints = target.is_joints

    def here(fr):
        d, key = ref(fr)
        d[key] = motion.here_joints() if joints else motion.here()
    return here


def _c_point(c, st: A.Cmd):
    target, value = st.args
    ref = c.loc_ref(target)
    loc = c.loc(value)
    want_joints = target.is_joints

    def point(fr):
        v = loc(fr)
        if isinstance(v, V.JointVals) != want_joints:
            raise ASRuntimeError(f"POINT {target.name}: "
                                 f"{'joint values' if want_joints else 'a transformation'}"
                                 f" needed, got {v!r}")
        d, key = ref(fr)
        d[key] = v
    return point


def _c_decompose(c, st: A.Cmd):
    target, value = st.args
    if not target.index:
        raise ASRuntimeError("DECOMPOSE stores into an array element (a[0])")
    ref = c.ref(target)
    loc = c.loc(value)

    def decompose(fr):
        v = loc(fr)
        parts = v.xyzoat() if isinstance(v, V.Trans) else list(map(float, v.deg))
        d, key = ref(fr)
        for k, x in enumerate(parts):
            d[element_after(key, k)] = float(x)
    return decompose


def _c_tool_base(c, st: A.Cmd):
    loc = c.loc(st.args[0])
    kw = st.keyword

    def tool_base(fr):
        v = loc(fr)
        if not isinstance(v, V.Trans) or not np.allclose(v.matrix, np.eye(4)):
            raise ASRuntimeError(f"{kw}: only NULL is simulated (the flange is the tool "
                                 "point and base_link the base)", values={"value": v})
    return tool_base


def _c_home(c, st: A.Cmd):
    def home(fr):
        raise ASRuntimeError("HOME: no home pose is taught in the simulated cell")
    return home


def _c_switch(c, st: A.Cmd):
    names, on = st.opts["names"], st.opts["on"]
    motion = c.interp.motion
    for name in names:
        if name != "CP":
            raise ASRuntimeError(f"SWITCH {name} = ...: only the CP switch can be set in "
                                 "this interpreter")

    def switch(fr):
        motion.cp = on
    return switch


COMMANDS = {
    "JMOVE": _c_move, "LMOVE": _c_move, "DRIVE": _c_drive, "DRAW": _c_draw,
    "TDRAW": _c_draw, "BREAK": _c_break, "BRAKE": _c_brake, "SPEED": _c_setting,
    "ACCEL": _c_setting, "DECEL": _c_setting, "ACCURACY": _c_setting, "HERE": _c_here,
    "POINT": _c_point, "DECOMPOSE": _c_decompose, "TOOL": _c_tool_base,
    "BASE": _c_tool_base, "HOME": _c_home, "SWITCH": _c_switch,
}

__all__ = ["COMMANDS", "NoRobot", "RobotBinding"]
