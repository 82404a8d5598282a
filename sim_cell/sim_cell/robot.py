"""The simulated FS06N: joints that move like the real arm's, shared by the cell's emulators.

One :class:`SimRobot` is the cell's single source of truth. The D71 emulator commands it and
reports its joints (and the pose the controller computes from them with the *nominal*
geometry); the Net F/T emulator reads :meth:`SimRobot.flange_pose`, the pose of the *true*
robot, for the physics. Both geometries are :class:`~sim_cell.fs06n.KinematicParams`; they
are equal unless a test (calibration) makes the true cell deviate.

Motion model: a move is a path in joint space (straight in joints for JMOVE-like moves,
straight in Cartesian space for LMOVE-like ones, pre-sampled into joint waypoints) run on a
trapezoidal time law whose speed and acceleration are the FS06N's joint limits scaled by the
speed/accel/decel percentages, linear moves also capped by the mechanical speed. Joints are
evaluated lazily from the clock, so reading them costs no thread; :meth:`SimRobot.wait`
blocks a caller (the emulator's robot program) until the move ends or is held.

Continuous path (CP) blending: :meth:`SimRobot.blend_path` starts a move *onto* the running
one at a time ``at`` (:meth:`SimRobot.blend_time`: where the running move begins to
decelerate, or later, where its remaining path is down to the accuracy). The new move's path
starts at the running move's target and the two are superposed in joint space while they
overlap (the running one's deceleration with the new one's acceleration), so the flange
does not stop and its path passes the corner within about the accuracy. Collinear moves of
equal speed settings blended at the deceleration start keep the speed constant.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sim_cell import fs06n
from sim_cell.errors import MotionError
from sim_cell.fs06n import FS06N, KinematicParams

log = logging.getLogger(__name__)

STATUS_MOVING = 1
STATUS_POSITION_LOOP = 2
STATUS_ORIENTATION_LOOP = 4
STATUS_ERROR_LATCHED = 8
STATUS_MOTOR_POWER = 16

ACCEL_TIME = 0.1  # [s] time to reach full joint speed at 100 % acceleration
LINEAR_SAMPLE = 0.002  # [m] Cartesian spacing of waypoints of a linear move
ANGULAR_SAMPLE = math.radians(0.5)  # [rad]
MAX_WAYPOINTS = 400
HOLD_SPEED_STEP = 5e-4  # [s] half the interval the speed at a hold is taken over


@dataclass(frozen=True)
class SpeedSettings:
    """Speed settings of the controller (Com 5).

    Attributes:
        speed_percent: scale of the joint speed limits, 1..100.
        accel_percent: scale of the acceleration, 1..100.
        decel_percent: scale of the deceleration, 1..100.
        mech_speed: linear speed [m/s] of linear moves at 100 % (scaled by speed_percent).
    """

    speed_percent: float = 100.0
    accel_percent: float = 100.0
    decel_percent: float = 100.0
    mech_speed: float = 1.0


class _TimeLaw:
    """Trapezoidal s(t) from 0 to 1 with speed v, acceleration a and deceleration d."""

    def __init__(self, v: float, a: float, d: float) -> None:
        ta, td = v / a, v / d
        if 0.5 * v * (ta + td) > 1.0:  # triangular: the peak speed is never reached
            v = math.sqrt(2.0 / (1.0 / a + 1.0 / d))
            ta, td = v / a, v / d
        self.v, self.a, self.d, self.ta, self.td = v, a, d, ta, td
        self.tc = max(0.0, (1.0 - 0.5 * v * (ta + td)) / v)
        self.duration = ta + self.tc + td

    def s(self, t: float) -> float:
        if t <= 0.0:
            return 0.0
        if t >= self.duration:
            return 1.0
        if t < self.ta:
            return 0.5 * self.a * t * t
        s_a = 0.5 * self.v * self.ta
        if t < self.ta + self.tc:
            return s_a + self.v * (t - self.ta)
        left = self.duration - t
        return 1.0 - 0.5 * self.d * left * left


    def blend_offset(self, accuracy: float) -> float:
        """Return the time [s] before the end at which a following move may blend in: the
        deceleration start, or later when the remaining path (fraction of 1) at that time
        exceeds ``accuracy`` (a fraction of the path, >= 0)."""
        left_at_decel = 0.5 * self.d * self.td * self.td
        if accuracy >= left_at_decel:
            return self.td
        return math.sqrt(2.0 * accuracy / self.d)


class Motion:
    """One move of the robot: joint waypoints on a time law, started at ``t0``.

    Attributes:
        length: path length [m] of the flange (Cartesian, nominal geometry) the
            accuracy of a blend is measured on.
    """

    def __init__(self, waypoints: np.ndarray, law: _TimeLaw | None, t0: float,
                 length: float = 0.0) -> None:
        self.waypoints = waypoints  # (n, 6) joints [rad], n >= 1
        self.law = law
        self.t0 = t0
        self.end = t0 + (law.duration if law else 0.0)
        self.length = length
        self.held = False
        self.done = threading.Event()

    def joints_at(self, t: float) -> np.ndarray:
        if self.law is None or len(self.waypoints) == 1:
            return self.waypoints[-1].copy()
        s = self.law.s(t - self.t0) * (len(self.waypoints) - 1)
        i = min(int(s), len(self.waypoints) - 2)
        f = s - i
        return self.waypoints[i] * (1.0 - f) + self.waypoints[i + 1] * f

    @property
    def duration(self) -> float:
        """Planned duration [s]."""
        return self.end - self.t0

    @property
    def target(self) -> np.ndarray:
        """Joints [rad] at the end of the move."""
        return self.waypoints[-1]


class _Blend(Motion):
    """Moves superposed in joint space: the first one's joints plus, for each later one,
    its displacement from its own start (the target of the move before it)."""

    def __init__(self, first: Motion) -> None:
        self.segments = [first]
        self.t0 = first.t0
        self.done = threading.Event()
        self.held = first.held

    def add(self, motion: Motion, now: float) -> None:
        """Append ``motion``; moves that ended before ``now`` are folded into the next one
        (for t >= its end a move contributes its whole displacement, which the next move's
        start already is), so a long stream keeps a short chain."""
        while len(self.segments) > 1 and self.segments[0].end <= now:
            self.segments.pop(0)
        self.segments.append(motion)

    @property
    def waypoints(self) -> np.ndarray:
        return self.segments[-1].waypoints

    @property
    def law(self):
        return self.segments[-1].law

    @property
    def end(self) -> float:
        return max(m.end for m in self.segments)

    @property
    def length(self) -> float:
        return self.segments[-1].length

    def joints_at(self, t: float) -> np.ndarray:
        q = self.segments[0].joints_at(t)
        for m in self.segments[1:]:
            if t > m.t0:
                q = q + (m.joints_at(t) - m.waypoints[0])
        return q


class _Stop(Motion):
    """A hold's braking: from the joints q0 and joint velocity w [rad/s] at t0, the speed
    falls linearly to 0 over ``duration``: q(t) = q0 + w (tau - tau^2 / (2 T)), tau = t - t0.

    A short stop (a few mm) along the tangent of the held path: its curvature over that
    length is below the 0.1 mm the controller reports. Not a move that can be blended into
    (no time law) nor waited on by a program.
    """

    def __init__(self, q0: np.ndarray, w: np.ndarray, t0: float, duration: float) -> None:
        self._q0, self._w, self._t = q0, w, duration
        end = q0 + w * duration / 2.0
        super().__init__(np.vstack([q0, end]), None, t0)
        self.end = t0 + duration

    @classmethod
    def of(cls, held: Motion, now: float, decel: float, joint_decel: np.ndarray,
           nominal: FS06N) -> Motion:
        """The stop of ``held`` at ``now``: braking at ``decel`` [m/s^2] of the flange (and
        at most ``joint_decel`` [rad/s^2] per joint), or standing at once (decel 0, no
        motion, or a stop that would leave the joint limits)."""
        q = held.joints_at(now)
        stand = Motion(q.reshape(1, 6), None, now)
        stand.done.set()
        if decel <= 0.0:
            return stand
        h = HOLD_SPEED_STEP
        w = (held.joints_at(now + h) - held.joints_at(now - h)) / (2.0 * h)
        v = float(np.linalg.norm(nominal.forward(held.joints_at(now + h))[1]
                                 - nominal.forward(held.joints_at(now - h))[1])) / (2.0 * h)
        duration = max(v / decel, float(np.max(np.abs(w) / joint_decel)))
        if duration <= 0.0 or fs06n.limit_violation(q + w * duration / 2.0):
            return stand
        # Never past where the running moves stop by themselves (their own deceleration to
        # their targets; a move queued to blend is dropped): braking slower than the path
        # decelerates anyway ends there.
        plan = _running_part(held, now)
        left = float(np.linalg.norm(nominal.forward(plan.joints_at(plan.end))[1]
                                    - nominal.forward(q)[1]))
        if v * duration / 2.0 >= left:
            return _PlanEnd(plan, now)
        return cls(q, w, now, duration)

    def joints_at(self, t: float) -> np.ndarray:
        tau = min(max(t - self.t0, 0.0), self._t)
        return self._q0 + self._w * (tau - tau * tau / (2.0 * self._t))


class _PlanEnd(Motion):
    """A hold that the running moves' own deceleration outruns: the arm follows their plan
    to its end (where it would have stopped), reported moving meanwhile."""

    def __init__(self, plan: Motion, t0: float) -> None:
        self._plan = plan
        super().__init__(np.vstack([plan.joints_at(t0), plan.joints_at(plan.end)]), None, t0)
        self.end = plan.end

    def joints_at(self, t: float) -> np.ndarray:
        return self._plan.joints_at(min(t, self.end))


def _running_part(motion: Motion, now: float) -> Motion:
    """``motion`` without the moves blended into it that have not begun by ``now``."""
    if not isinstance(motion, _Blend):
        return motion
    started = [m for m in motion.segments if m.t0 <= now]
    part = _Blend(started[0])
    part.segments = started
    return part


class SimRobot:
    """Thread-safe simulated FS06N.

    Args:
        initial_joints: (6,) start joints [rad].
        nominal: geometry the controller believes (its FK/IK); DESIGN.md's by default.
        true: geometry of the physical arm (what the sensor physics sees); nominal by default.
        clock: monotonic time source [s] (tests may pass a fake one).
    """

    def __init__(self, initial_joints: np.ndarray | None = None,
                 nominal: KinematicParams | None = None, true: KinematicParams | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        q0 = np.zeros(6) if initial_joints is None else np.asarray(initial_joints, float)
        violation = fs06n.limit_violation(q0)
        if violation:
            raise MotionError(f"initial joints: {violation}")
        self._clock = clock
        self._lock = threading.Condition()
        self.nominal = FS06N(nominal)
        self.true = FS06N(true or nominal)
        self._motion = Motion(q0.reshape(1, 6).copy(), None, clock())
        self._motion.done.set()
        #: [s] when the motion last changed: a hold dated earlier is dated then (the motion
        #: before that time is not kept).
        self._changed_at = self._motion.t0
        self._settings = SpeedSettings()
        self._loop_bits = 0
        self._error_latched = False
        self._motor_power = True
        self._hold_decel = 0.0

    # --- state --------------------------------------------------------------------------
    def now(self) -> float:
        """The robot's clock [s] (motion times are on it)."""
        return self._clock()

    def joints(self) -> np.ndarray:
        """Return the joints [rad] (encoder readings) now, shape (6,)."""
        with self._lock:
            return self._motion.joints_at(self._clock())

    def joints_at(self, t: float) -> np.ndarray:
        """Return the joints [rad] the current move gives at clock time ``t`` (its plan:
        for a time before the move started, where the arm stood when it was planned)."""
        with self._lock:
            return self._motion.joints_at(t)

    def flange_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Return (rotation_flange_to_base (3,3), position_flange_in_base (3,) [m]) of the
        true arm now: what the physics (sensor, contact) sees."""
        return self.true.forward(self.joints())

    def controller_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Return the flange pose the controller computes (nominal geometry) now."""
        return self.nominal.forward(self.joints())

    def controller_xyzoat(self, joints: np.ndarray | None = None) -> np.ndarray:
        """Return X, Y, Z [m], O, A, T [rad] of the nominal FK of ``joints`` (default: now)."""
        return self.nominal.forward_xyzoat(self.joints() if joints is None else joints)

    def moving(self) -> bool:
        """Return True while a move is under way."""
        with self._lock:
            return self._clock() < self._motion.end and not self._motion.held

    def status_bits(self) -> int:
        """Return the D71 status bits (DESIGN.md): moving, loops, error latched, motor power."""
        with self._lock:
            bits = self._loop_bits
            if self._clock() < self._motion.end and not self._motion.held:
                bits |= STATUS_MOVING
            if self._error_latched:
                bits |= STATUS_ERROR_LATCHED
            if self._motor_power:
                bits |= STATUS_MOTOR_POWER
            return bits

    @property
    def settings(self) -> SpeedSettings:
        """The current speed settings (Com 5)."""
        with self._lock:
            return self._settings

    # --- settings -----------------------------------------------------------------------
    def set_speed(self, settings: SpeedSettings) -> None:
        """Set speed/accel/decel percentages and mechanical speed for the next moves.

        Raises:
            MotionError: a percentage outside 1..100 or a speed outside (0, 8] m/s.
        """
        for name in ("speed_percent", "accel_percent", "decel_percent"):
            value = getattr(settings, name)
            if not 1.0 <= value <= 100.0:
                raise MotionError(f"{name} = {value} outside [1, 100]")
        if not 0.0 < settings.mech_speed <= fs06n.MAX_LINEAR_SPEED:
            raise MotionError(f"mech_speed = {settings.mech_speed} m/s outside "
                              f"(0, {fs06n.MAX_LINEAR_SPEED}]")
        with self._lock:
            self._settings = settings

    def set_loop_bits(self, position: bool, orientation: bool) -> None:
        """Set the status bits of the controller-side loops."""
        with self._lock:
            self._loop_bits = (STATUS_POSITION_LOOP if position else 0) | \
                (STATUS_ORIENTATION_LOOP if orientation else 0)

    def latch_error(self, latched: bool = True) -> None:
        """Latch (or clear) the controller's error bit."""
        with self._lock:
            self._error_latched = latched

    def set_motor_power(self, on: bool) -> None:
        """Switch the motor power bit; with power off every move is refused."""
        with self._lock:
            self._motor_power = on
        if not on:
            self.hold()

    def set_true_params(self, params: KinematicParams) -> None:
        """Replace the true geometry (e.g. a calibration test's deviations)."""
        with self._lock:
            self.true = FS06N(params)

    def set_joints(self, joints: np.ndarray) -> None:
        """Put the robot at ``joints`` [rad] at once (test set-up); ends any move."""
        q = np.asarray(joints, float).reshape(6)
        _check_limits(q)
        with self._lock:
            self._finish_locked(held=True)
            self._motion = Motion(q.reshape(1, 6).copy(), None, self._clock())
            self._motion.done.set()
            self._changed_at = self._motion.t0
            self._lock.notify_all()

    # --- motion -------------------------------------------------------------------------
    def move_joints(self, target: np.ndarray) -> Motion:
        """Start a joint-interpolated move to ``target`` [rad]; returns at once.

        Raises:
            MotionError: the target is outside the joint limits or the motor power is off.
        """
        q1 = np.asarray(target, float).reshape(6)
        _check_limits(q1)
        with self._lock:
            self._check_power()
            q0 = self._motion.joints_at(self._clock())
            return self._start_locked(np.vstack([q0, q1]), linear_length=0.0)

    def move_linear(self, rotation: np.ndarray, position: np.ndarray) -> Motion:
        """Start a straight-line move of the flange to a pose (nominal geometry).

        Args:
            rotation: (3,3) rotation_flange_to_base of the target.
            position: (3,) position_flange_in_base [m] of the target.

        Raises:
            MotionError: no joint solution along the path within the limits.
        """
        waypoints, length = self.plan_linear(rotation, position)
        return self.start_path(waypoints, length)

    def plan_linear(self, rotation: np.ndarray, position: np.ndarray,
                    start: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        """Return (joint waypoints (n, 6) [rad], path length [m]) of a straight-line move.

        Args:
            rotation: (3,3) rotation_flange_to_base of the target.
            position: (3,) position_flange_in_base [m] of the target.
            start: joints [rad] to start from (default: now).

        Raises:
            MotionError: no joint solution along the path, or a jump through a singularity.
        """
        r1 = np.asarray(rotation, float).reshape(3, 3)
        p1 = np.asarray(position, float).reshape(3)
        q0 = self.joints() if start is None else np.asarray(start, float).reshape(6)
        r0, p0 = self.nominal.forward(q0)
        rotvec = fs06n.rotation_error(r1, r0)  # in base axes: r1 = exp(rotvec) r0
        dist = float(np.linalg.norm(p1 - p0))
        angle = float(np.linalg.norm(rotvec))
        n = int(min(MAX_WAYPOINTS, max(1, math.ceil(dist / LINEAR_SAMPLE),
                                       math.ceil(angle / ANGULAR_SAMPLE))))
        waypoints = [q0]
        seed = q0
        try:
            for k in range(1, n + 1):
                s = k / n
                seed = self.nominal.inverse(_axis_angle(rotvec * s) @ r0, p0 + (p1 - p0) * s,
                                            seed)
                waypoints.append(seed)
        except fs06n.KinematicsError as err:
            raise MotionError(f"linear move: {err}") from err
        wp = np.array(waypoints)
        jump = float(np.max(np.abs(np.diff(wp, axis=0))))
        if jump > 0.35:
            raise MotionError(f"linear move passes a singularity (a joint jumps "
                              f"{math.degrees(jump):.1f} deg between waypoints)")
        return wp, dist

    def start_path(self, waypoints: np.ndarray, linear_length: float = 0.0,
                   at: float | None = None) -> Motion:
        """Start a move along joint ``waypoints`` (n, 6) [rad]; the first is replaced by the
        joints now. ``linear_length`` [m] > 0 caps the speed as a linear move. ``at``: the
        clock time the arm starts moving (>= now; default now): until then it stands still
        (a controller's planner-to-servo delay), the move counting as running.

        Raises:
            MotionError: a waypoint outside the joint limits or the motor power is off.
        """
        wp = _path_in_limits(waypoints)
        with self._lock:
            self._check_power()
            wp = np.vstack([self._motion.joints_at(self._clock()), wp[1:]])
            return self._start_locked(wp, linear_length=linear_length, at=at)

    def blend_time(self, motion: Motion, accuracy: float) -> float | None:
        """Return the time (the clock's) at which a move may blend into ``motion``: where it
        begins to decelerate, or later where its remaining path is down to ``accuracy``
        [m]; None when ``motion`` is not the robot's current move, is held, has no time law
        or is past that point already.
        """
        with self._lock:
            if motion.held or motion.law is None or not self._is_current(motion):
                return None
            law = motion.law
            frac = accuracy / motion.length if motion.length > 1e-12 else math.inf
            at = motion.end - law.blend_offset(frac)
            return at if at >= self._clock() else None

    def blend_path(self, waypoints: np.ndarray, linear_length: float, at: float,
                   onto: Motion) -> Motion:
        """Start a move along ``waypoints`` (n, 6) [rad] at time ``at``, superposed onto the
        running move ``onto`` (CP blending). The first waypoint must be ``onto``'s target.
        Returns the new move (its end is the robot's arrival at its target).

        Raises:
            MotionError: a waypoint outside the joint limits, the motor power is off,
                ``onto`` is no longer the current move (held, superseded), ``at`` is in
                the past or after ``onto`` ends, or the superposed path could leave the
                joint limits (then the caller stops at the target instead).
        """
        wp = _path_in_limits(waypoints)
        with self._lock:
            self._check_power()
            now = self._clock()
            if onto.held or not self._is_current(onto) or onto.law is None:
                raise MotionError("no running move to blend into")
            if at < now - 1e-9 or at > onto.end:
                raise MotionError(f"blend time {at - now:+.4f} s from now is outside the "
                                  f"running move (ends in {onto.end - now:.4f} s)")
            if float(np.max(np.abs(wp[0] - onto.target))) > 1e-9:
                raise MotionError("a blended move must start at the target of the move "
                                  "it blends into")
            # The superposed joints lie in the box of (path of onto) + (path of the new
            # move - its start); refuse the blend when that box leaves the joint limits.
            lo = onto.waypoints.min(axis=0) + (wp - wp[0]).min(axis=0)
            hi = onto.waypoints.max(axis=0) + (wp - wp[0]).max(axis=0)
            if fs06n.limit_violation(lo) or fs06n.limit_violation(hi):
                raise MotionError("blended path could leave the joint limits")
            motion = self._plan_locked(wp, linear_length, at)
            if motion.law is None:
                raise MotionError("nothing to move: the blended move has zero length")
            current = self._motion
            if not isinstance(current, _Blend):
                current = _Blend(current)
                self._motion = current
            current.add(motion, now)
            self._changed_at = now
            self._lock.notify_all()
            log.debug("blended a motion of %.3f s in at %+.4f s", motion.duration, at - now)
            return motion

    def set_hold_decel(self, decel: float) -> None:
        """Set the flange deceleration [m/s^2] of a hold (0: the arm stands at once).

        Raises:
            MotionError: a negative or non-finite value.
        """
        if not (math.isfinite(decel) and decel >= 0.0):
            raise MotionError(f"hold deceleration = {decel} m/s^2 must be finite and >= 0")
        with self._lock:
            self._hold_decel = float(decel)

    @property
    def hold_decel(self) -> float:
        """Flange deceleration [m/s^2] of a hold; 0: the arm stands at once."""
        return self._hold_decel

    def hold(self, at: float | None = None) -> None:
        """Stop (BRAKE): a running move ends as held, and so does any move blended into it.

        With a hold deceleration (:meth:`set_hold_decel`) the arm brakes along its present
        direction of motion until it stands (:class:`_Stop`: v^2 / (2 a) of travel, reported
        moving meanwhile); with 0 it stands where it is at once.

        Args:
            at: the clock time [s] the controller took the hold (default: now). A hold the
                emulator's thread came to late (its PC scan was due earlier) brakes from
                then, as the controller it emulates would have; never from before the
                motion's last change, nor from the future.
        """
        with self._lock:
            now = self._clock()
            when = now if at is None else min(max(at, self._changed_at), now)
            if when < self._motion.end and not self._motion.held:
                stop = _Stop.of(self._motion, when, self._hold_decel, self._joint_decel(),
                                self.nominal)
                self._finish_locked(held=True)
                self._motion = stop
                self._changed_at = when
            self._lock.notify_all()

    def _joint_decel(self) -> np.ndarray:
        """[rad/s^2] per joint: the deceleration of the Com 5 settings (a hold of a
        reorientation, where the flange's origin hardly moves)."""
        return fs06n.JOINT_SPEED / ACCEL_TIME * self._settings.decel_percent / 100.0

    def wait(self, motion: Motion, timeout: float | None = None) -> bool:
        """Block until ``motion`` ends; return True if it reached its target, False if it
        was held or superseded, or ``timeout`` [s] passed."""
        deadline = None if timeout is None else self._clock() + timeout
        with self._lock:
            while True:
                if motion.held:
                    return False
                now = self._clock()
                if now >= motion.end:
                    if motion is self._motion:
                        motion.done.set()
                    return not motion.held
                wait = motion.end - now
                if deadline is not None:
                    if now >= deadline:
                        return False
                    wait = min(wait, deadline - now)
                self._lock.wait(wait)

    # --- internals ----------------------------------------------------------------------
    def _is_current(self, motion: Motion) -> bool:
        m = self._motion
        return motion is m or (isinstance(m, _Blend) and motion in m.segments)

    def _check_power(self) -> None:
        if not self._motor_power:
            raise MotionError("motor power is off")

    def _finish_locked(self, held: bool) -> None:
        m = self._motion
        now = self._clock()
        if held and now < m.end:
            m.held = True
            for seg in getattr(m, "segments", ()):
                if now < seg.end:  # a move blended in and not yet arrived is held too
                    seg.held = True
        m.done.set()

    def _start_locked(self, waypoints: np.ndarray, linear_length: float,
                      at: float | None = None) -> Motion:
        now = self._clock()
        self._finish_locked(held=True)
        motion = self._plan_locked(waypoints, linear_length, now if at is None else max(now, at))
        if motion.law is None:
            motion = Motion(waypoints[-1:].copy(), None, now)
            motion.done.set()
        self._motion = motion
        self._changed_at = now
        self._lock.notify_all()
        log.debug("motion of %.3f s over %d waypoints", motion.duration, len(waypoints))
        return motion

    def _plan_locked(self, waypoints: np.ndarray, linear_length: float, t0: float) -> Motion:
        """The move along ``waypoints`` on the time law of the current settings, from t0."""
        st = self._settings
        seg = np.abs(np.diff(waypoints, axis=0))  # (n-1, 6)
        n_seg = max(1, len(waypoints) - 1)
        # Largest joint change per unit s, joint by joint (the path's "length" in s).
        per_s = seg.max(axis=0) * n_seg if len(seg) else np.zeros(6)
        if float(per_s.max()) < 1e-12 and linear_length < 1e-12:
            return Motion(waypoints[-1:].copy(), None, t0)
        v_joint = fs06n.JOINT_SPEED * st.speed_percent / 100.0
        a_joint = fs06n.JOINT_SPEED / ACCEL_TIME * st.accel_percent / 100.0
        d_joint = fs06n.JOINT_SPEED / ACCEL_TIME * st.decel_percent / 100.0
        nz = per_s > 1e-12
        v = float(np.min(v_joint[nz] / per_s[nz])) if nz.any() else math.inf
        a = float(np.min(a_joint[nz] / per_s[nz])) if nz.any() else math.inf
        d = float(np.min(d_joint[nz] / per_s[nz])) if nz.any() else math.inf
        if linear_length > 1e-12:
            v_lin = min(st.mech_speed, fs06n.MAX_LINEAR_SPEED) * st.speed_percent / 100.0
            v = min(v, v_lin / linear_length)
            a = min(a, v_lin / ACCEL_TIME * st.accel_percent / 100.0 / linear_length)
            d = min(d, v_lin / ACCEL_TIME * st.decel_percent / 100.0 / linear_length)
            length = linear_length
        else:
            length = float(np.linalg.norm(self.nominal.forward(waypoints[-1])[1]
                                          - self.nominal.forward(waypoints[0])[1]))
        return Motion(waypoints.copy(), _TimeLaw(v, a, d), t0, length)


def _check_limits(joints: np.ndarray) -> None:
    """Raise MotionError (naming the joint, its value and its limits) outside the limits."""
    violation = fs06n.limit_violation(joints)
    if violation:
        raise MotionError(violation)


def _path_in_limits(waypoints: np.ndarray) -> np.ndarray:
    """Return ``waypoints`` as an (n, 6) array [rad] after checking all but the first (the
    start, which the caller replaces by the joints now or checks against the running move).

    Raises:
        MotionError: a waypoint outside the joint limits.
    """
    wp = np.array(waypoints, dtype=float).reshape(-1, 6)
    for q in wp[1:]:
        _check_limits(q)
    return wp


def _axis_angle(rotvec: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        return np.eye(3)
    k = rotvec / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx
