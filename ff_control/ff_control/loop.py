"""The force-feedback loop as a pure class: observation in, one increment (or an end) out.

The node converts messages into an :class:`Observation` (compensated force and moment in
base_link, reduced joint moments, joints, ages) and asks :meth:`ForceFeedbackLoop.step` for
the next increment; every abort check lives here, raising :class:`LoopEnded` with a
ForceFeedback.Result reason. Position mode runs a 3-channel PI on the base-frame force
error F* + setpoint.force and returns a flange-relative move (Move kind 8); orientation mode
a 4-channel PI on the reduced moments of JT3 … JT6, driven to those of −setpoint.torque,
and returns a joints-relative move (kind 3). Increments are checked against the joint
limits and the reach with the kinematics before they are returned.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from ff_control import params
from ff_control.compensation import PROJECTION_SEED, reduced_moments_seed
from ff_control.contact import ContactLaw, ContactSettings
from ff_control.errors import ControlError, KinematicsError, LoopEnded
from ff_control.guiding import AdmittanceLaw, GuidingSettings
from ff_control.kinematics import Kinematics
from ff_control.pi import WindowPI

_log = logging.getLogger(__name__)

MODE_POSITION = 0
MODE_ORIENTATION = 1
LAW_PI = "pi"                 # the window PI per cycle (waiting mode, orientation mode)
LAW_ADMITTANCE = "admittance"  # flange speed per newton, streamed (ff_control.guiding)
LAW_CONTACT = "contact"       # stiffness-scheduled steps to a force set point (ff_control.contact)
KIND_JOINTS_RELATIVE = 3
KIND_FLANGE_RELATIVE = 8
#: The wire's resolution of a relative move (DESIGN.md, Com 3 and 8): 0.01 mm, 0.01 deg.
#: Increments are rounded to it, so an increment that is zero on the wire is never sent.
WIRE_LENGTH = 1e-5        # [m]
WIRE_ANGLE = math.radians(0.01)  # [rad]
STANDARD_GRAVITY = 9.80665  # [m/s^2] the tool's mass from its weight (tool_weight)
#: Relative margin below a wrench limit inside which check_sample leaves the verdict to
#: check_wrench (numpy's dot): the float sums differ from it by a few ulp at most.
LIMIT_MARGIN = 1e-9


class Reason(IntEnum):
    """Why a goal ended; the values of ff_interfaces/action/ForceFeedback.Result."""

    CANCELLED = 0
    DURATION = 1
    SENSOR_STALE = 2
    CONTROLLER_LOST = 3
    FORCE_LIMIT = 4
    MOMENT_LIMIT = 5
    JOINT_LIMIT = 6
    MOVE_FAILED = 7
    REJECTED = 8
    INTERNAL_ERROR = 9


#: Reasons after which the robot is held (its motion stopped at once).
HOLD_REASONS = frozenset({Reason.CANCELLED, Reason.SENSOR_STALE, Reason.CONTROLLER_LOST,
                          Reason.FORCE_LIMIT, Reason.MOMENT_LIMIT, Reason.JOINT_LIMIT,
                          Reason.MOVE_FAILED, Reason.INTERNAL_ERROR})


_DEFAULTS = params.defaults()


@dataclass(frozen=True)
class LoopSettings:
    """Gains, clamps and limits of the loop (a subset of the node's Config).

    The defaults are the parameter table's (ff_control.params, = config/cell.yaml).
    """

    kp_force: tuple = tuple(_DEFAULTS["kp_force"])
    ki_force: tuple = tuple(_DEFAULTS["ki_force"])
    kp_moment: tuple = tuple(_DEFAULTS["kp_moment"])
    ki_moment: tuple = tuple(_DEFAULTS["ki_moment"])
    integral_window: int = _DEFAULTS["integral_window"]
    anti_windup: bool = _DEFAULTS["anti_windup"]
    integral_reset: bool = _DEFAULTS["integral_reset"]
    release_check: bool = _DEFAULTS["release_check"]
    deadband_force: float = _DEFAULTS["deadband_force"]
    deadband_moment: float = _DEFAULTS["deadband_moment"]
    clamp_steps: bool = _DEFAULTS["clamp_steps"]
    max_step_linear: float = _DEFAULTS["max_step_linear"]
    max_step_angular: float = _DEFAULTS["max_step_angular"]
    step_limit_linear: float = _DEFAULTS["step_limit_linear"]
    step_limit_angular: float = _DEFAULTS["step_limit_angular"]
    force_limit: float = _DEFAULTS["force_limit"]
    moment_limit: float = _DEFAULTS["moment_limit"]
    sensor_timeout: float = _DEFAULTS["sensor_timeout"]
    moment_projection: str = _DEFAULTS["moment_projection"]
    tool_weight: float = _DEFAULTS["tool_weight"]
    admittance: float = _DEFAULTS["admittance"]
    guide_speed_max: float = _DEFAULTS["guide_speed_max"]
    stream_accel: float = _DEFAULTS["stream_accel"]
    blend_accuracy: float = _DEFAULTS["blend_accuracy"]
    contact_stiffness: float = _DEFAULTS["contact_stiffness"]
    contact_stiffness_min: float = _DEFAULTS["contact_stiffness_min"]
    contact_stiffness_max: float = _DEFAULTS["contact_stiffness_max"]
    contact_gain: float = _DEFAULTS["contact_gain"]
    contact_deadband: float = _DEFAULTS["contact_deadband"]
    contact_detect: float = _DEFAULTS["contact_detect"]
    contact_hold_margin: float = _DEFAULTS["contact_hold_margin"]
    contact_fine_gain: float = _DEFAULTS["contact_fine_gain"]
    contact_fine_band: float = _DEFAULTS["contact_fine_band"]

    @property
    def contact(self) -> ContactSettings:
        """The contact law's settings (position mode, a force set point, loop_mode auto)."""
        return ContactSettings(self.contact_stiffness, self.contact_stiffness_min,
                               self.contact_stiffness_max, self.contact_gain,
                               self.contact_deadband, self.contact_detect,
                               self.contact_hold_margin,
                               self.max_step_linear if self.clamp_steps else math.inf,
                               self.contact_fine_gain, self.contact_fine_band)

    @property
    def guiding(self) -> GuidingSettings:
        """The admittance law's settings (position mode, streamed)."""
        return GuidingSettings(self.admittance, self.guide_speed_max, self.stream_accel,
                               self.blend_accuracy, self.deadband_force)

    @classmethod
    def from_config(cls, config) -> LoopSettings:
        """Take the fields of the same names from a params.Config."""
        return cls(**{name: getattr(config, name) for name in cls.__dataclass_fields__})


@dataclass
class Observation:
    """What the loop sees this cycle.

    Attributes:
        force_in_base: F*, compensated force on the tool in base_link [N].
        moment_in_base: compensated moment on the tool in base_link axes [N·m].
        reduced_moments: m1 … m6 about the joint axes [N·m].
        joints: JT1 … JT6 [rad].
        sensor_age: time since the last wrench sample [s].
        controller_connected: the bridge reports the D71 connected.
        elapsed: time since the goal started [s].
        newest_force_in_base: the newest sample's own F* [N] (not averaged), or None.
        newest_reduced_moments: the newest sample's own m1 … m6 [N·m], or None.
        in_flight: the flange path [m] (base_link) the increments in flight have still to
            go from the pose last reported, or None (the contact law's approach).
    """

    force_in_base: np.ndarray
    moment_in_base: np.ndarray
    reduced_moments: np.ndarray
    joints: np.ndarray
    sensor_age: float
    controller_connected: bool
    elapsed: float
    newest_force_in_base: np.ndarray | None = None
    newest_reduced_moments: np.ndarray | None = None
    in_flight: np.ndarray | None = None


@dataclass
class Increment:
    """One cycle's output: a Move goal (kind, target) and the error that produced it.

    Attributes:
        kind: Move kind, 8 (flange relative) or 3 (joints relative).
        target: the Move target, 6 values [m or rad].
        error: position mode Fx, Fy, Fz, 0, 0, 0 [N]; orientation 0, 0, m3 … m6 [N·m].
        joints_after: the joints the increment is expected to reach [rad].
    """

    kind: int
    target: np.ndarray
    error: np.ndarray
    joints_after: np.ndarray

    @property
    def is_zero(self) -> bool:
        return not np.any(self.target)


class ForceFeedbackLoop:
    """Position or orientation force feedback for one goal.

    Args:
        kinematics: the FS06N model (used for the limit checks and the set point's moment).
        settings: gains, clamps and limits.
        mode: MODE_POSITION or MODE_ORIENTATION.
        setpoint_force: wrench force the tool is to exert, base_link [N].
        setpoint_torque: torque the tool is to exert, base_link [N·m].
        duration: run time [s]; 0 until cancelled.
        law: LAW_PI (an increment of kp·e + ki·Σe per cycle), LAW_ADMITTANCE (position
            mode only: the increment whose blended stream moves the flange at
            ``admittance`` × the error, for the streaming loop mode) or LAW_CONTACT
            (position mode with a force set point: stiffness-scheduled steps,
            :mod:`ff_control.contact`).

    Raises:
        LoopEnded: REJECTED for an invalid mode, law, duration or set point.
    """

    def __init__(self, kinematics: Kinematics, settings: LoopSettings, mode: int,
                 setpoint_force=(0.0, 0.0, 0.0), setpoint_torque=(0.0, 0.0, 0.0),
                 duration: float = 0.0, law: str = LAW_PI) -> None:
        self.kinematics = kinematics
        self.mode = int(mode)
        self.setpoint_force = np.array(setpoint_force, dtype=float)
        self._setpoint_force_list = self.setpoint_force.tolist()   # the per-sample watch
        self.setpoint_torque = np.array(setpoint_torque, dtype=float)
        self.duration = float(duration)
        if self.mode not in (MODE_POSITION, MODE_ORIENTATION):
            raise LoopEnded(Reason.REJECTED, f"mode {mode} is neither 0 (position) nor "
                                             "1 (orientation)")
        if not (math.isfinite(self.duration) and self.duration >= 0.0):
            raise LoopEnded(Reason.REJECTED, f"duration {duration} s must be >= 0 (0: until "
                                             "cancelled)")
        if not (np.all(np.isfinite(self.setpoint_force))
                and np.all(np.isfinite(self.setpoint_torque))):
            raise LoopEnded(Reason.REJECTED, "set point must be finite")
        if law not in (LAW_PI, LAW_ADMITTANCE, LAW_CONTACT) or (
                law != LAW_PI and self.mode != MODE_POSITION):
            raise LoopEnded(Reason.REJECTED, f"law {law!r} in mode {self.mode}: the "
                                             "admittance and contact laws are for position "
                                             "mode only")
        self.law = law
        self.settings = settings
        self.pi = self._make_pi(settings)
        self.guide = AdmittanceLaw(settings.guiding) if law == LAW_ADMITTANCE else None
        self.contact = None
        if law == LAW_CONTACT:
            try:
                self.contact = ContactLaw(settings.contact, self.setpoint_force)
            except ControlError as err:
                raise LoopEnded(Reason.REJECTED, f"contact law: {err}") from err
        self.cycles = 0
        self.last_error = np.zeros(6)
        self._check_setpoint(settings)

    def _make_pi(self, s: LoopSettings) -> WindowPI:
        if self.mode == MODE_POSITION:
            return WindowPI(s.kp_force, s.ki_force, s.integral_window, s.deadband_force,
                            s.max_step_linear if s.clamp_steps else np.inf, s.anti_windup,
                            s.integral_reset)
        return WindowPI(s.kp_moment, s.ki_moment, s.integral_window, s.deadband_moment,
                        s.max_step_angular if s.clamp_steps else np.inf, s.anti_windup,
                        s.integral_reset)

    def _check_setpoint(self, s: LoopSettings) -> None:
        force = float(np.linalg.norm(self.setpoint_force))
        torque = float(np.linalg.norm(self.setpoint_torque))
        if force >= s.force_limit or torque >= s.moment_limit:
            raise LoopEnded(Reason.REJECTED, f"set point |F| {force:.1f} N, |M| {torque:.2f} "
                                             f"N·m reaches the limits {s.force_limit} N, "
                                             f"{s.moment_limit} N·m")

    def update_settings(self, settings: LoopSettings) -> None:
        """Apply changed live settings (gains, deadbands, clamps); the integral is kept."""
        self.settings = settings
        pi = self.pi
        if self.mode == MODE_POSITION:
            pi.set_gains(settings.kp_force, settings.ki_force)
            pi.deadband[:] = settings.deadband_force
            pi.max_step[:] = settings.max_step_linear if settings.clamp_steps else np.inf
        else:
            pi.set_gains(settings.kp_moment, settings.ki_moment)
            pi.deadband[:] = settings.deadband_moment
            pi.max_step[:] = settings.max_step_angular if settings.clamp_steps else np.inf
        pi.anti_windup = settings.anti_windup
        pi.reset_integral = settings.integral_reset
        if self.guide is not None:
            self.guide = AdmittanceLaw(settings.guiding)
        if self.contact is not None:
            self.contact.settings = settings.contact   # the estimate is kept

    # -- checks -----------------------------------------------------------------------------

    def check_wrench(self, force_in_base: np.ndarray, moment_in_base: np.ndarray) -> None:
        """Raise LoopEnded if |F| or |M| is beyond its limit (run on every sample)."""
        s = self.settings
        force = math.sqrt(float(force_in_base @ force_in_base))
        if force > s.force_limit:
            raise LoopEnded(Reason.FORCE_LIMIT, f"|F| = {force:.1f} N beyond the force limit "
                                                f"{s.force_limit:.1f} N")
        moment = math.sqrt(float(moment_in_base @ moment_in_base))
        if moment > s.moment_limit:
            raise LoopEnded(Reason.MOMENT_LIMIT, f"|M| = {moment:.2f} N·m beyond the moment "
                                                 f"limit {s.moment_limit:.2f} N·m")

    def check_sample(self, wrench_in_base: list[float]) -> None:
        """:meth:`check_wrench` of one sample (6 plain floats: F* [N], M [N·m]; it runs on
        every sample): the same verdict and message. The magnitudes in floats differ from
        numpy's dot by a few ulp at most, so one within ``LIMIT_MARGIN`` of its limit (or
        not a number) is judged by :meth:`check_wrench` itself.
        """
        fx, fy, fz, mx, my, mz = wrench_in_base
        s = self.settings
        if (math.sqrt(fx * fx + fy * fy + fz * fz) < s.force_limit * (1.0 - LIMIT_MARGIN)
                and math.sqrt(mx * mx + my * my + mz * mz)
                < s.moment_limit * (1.0 - LIMIT_MARGIN)):
            return
        values = np.array(wrench_in_base, dtype=float)
        self.check_wrench(values[:3], values[3:])

    def check(self, obs: Observation) -> None:
        """Raise LoopEnded for a stale sensor, a lost controller, the limits or the duration."""
        if not obs.controller_connected:
            raise LoopEnded(Reason.CONTROLLER_LOST, "controller lost: the bridge reports the "
                                                    "D71 disconnected")
        if not obs.sensor_age <= self.settings.sensor_timeout:
            raise LoopEnded(Reason.SENSOR_STALE, f"no wrench sample for {obs.sensor_age:.3f} s "
                                                 f"(sensor_timeout "
                                                 f"{self.settings.sensor_timeout:.3f} s)")
        self.check_wrench(obs.force_in_base, obs.moment_in_base)
        if self.duration > 0.0 and obs.elapsed >= self.duration:
            raise LoopEnded(Reason.DURATION, f"duration {self.duration:.3f} s reached after "
                                             f"{self.cycles} cycles")

    # -- the cycle --------------------------------------------------------------------------

    def error(self, obs: Observation) -> np.ndarray:
        """Return this cycle's error, 6 values in the ForceFeedback layout."""
        return self._error(obs.force_in_base, obs.reduced_moments, obs.joints)

    def _error(self, force_in_base, reduced_moments, joints) -> np.ndarray:
        err = np.zeros(6)
        if self.mode == MODE_POSITION:
            err[:3] = force_in_base + self.setpoint_force
        else:
            err[2:6] = reduced_moments[2:6] - self.setpoint_moments(joints)[2:6]
        return err

    def _released(self, obs: Observation, err: np.ndarray) -> np.ndarray:
        """Return the axes whose newest sample says "let go" (6 booleans).

        The averaged error lags a release by the averaging window (20 ms at 10 samples of
        500 Hz: a whole 2 mm increment left after the release, issue 16). An axis whose
        newest sample's error is inside the deadband, or of the other sign than the mean,
        moves 0 this cycle. The sensor's noise (1/8 N, 0.0075 N·m) is well inside the
        deadbands, so a steady push is never cut by it.
        """
        s = self.settings
        if not s.release_check or obs.newest_force_in_base is None:
            return np.zeros(6, dtype=bool)
        reduced = (obs.newest_reduced_moments if obs.newest_reduced_moments is not None
                   else obs.reduced_moments)
        newest = self._error(obs.newest_force_in_base, reduced, obs.joints)
        band = s.deadband_force if self.mode == MODE_POSITION else s.deadband_moment
        return (np.abs(newest) <= band) | (newest * err < 0.0)

    def let_go(self, obs: Observation, moving: np.ndarray,
               planned: np.ndarray | None = None) -> bool:
        """Return True if the newest sample says the push behind ``moving`` has ended.

        ``moving`` is the sum of the increments still in flight (a Move target's 6 values);
        ``planned`` the error the newest of them was computed from (6 values), if known.
        True when every axis that moves has its newest sample's error inside the deadband,
        of the other sign than its motion (the robot would travel on against the
        operator's present force) or, in position mode, fallen from ``planned`` by more
        than :meth:`let_go_drop` (the hand is letting go: no held push drops so fast, see
        there): the caller then drops the queue with a hold. Never True without
        ``release_check``, without a newest sample, or under the contact law (a force set
        point is reached, not let go: its own watch holds, ContactLaw.touching and
        past_target; this one would hold each step 0.5 N short of the set point).
        """
        if (not self.settings.release_check or obs.newest_force_in_base is None
                or self.contact is not None):
            return False
        if self.mode == MODE_POSITION:
            return self.force_let_go(obs.newest_force_in_base, moving, planned)
        axes = np.abs(np.asarray(moving, dtype=float)) > 0.0
        if not np.any(axes):
            return False
        reduced = (obs.newest_reduced_moments if obs.newest_reduced_moments is not None
                   else obs.reduced_moments)
        newest = self._error(obs.newest_force_in_base, reduced, obs.joints)
        gone = (np.abs(newest) <= self.settings.deadband_moment) | (
            newest * np.asarray(moving) < 0.0)
        return bool(np.all(gone[axes]))

    def force_let_go(self, newest_force_in_base, moving, planned=None) -> bool:
        """:meth:`let_go` of a position goal in plain floats (it runs on every sample).

        Args:
            newest_force_in_base: the newest sample's F* [N], 3 values.
            moving: the increments in flight, summed (at least 3 values [m]).
            planned: the error the newest of them was computed from [N] (at least 3), or
                None.
        """
        s = self.settings
        if not s.release_check or self.contact is not None or self.mode != MODE_POSITION:
            return False
        band = s.deadband_force
        drop = self.let_go_drop()
        setpoint = self._setpoint_force_list
        axes = 0
        for i in range(3):
            m = float(moving[i])
            if m == 0.0:
                continue
            axes += 1
            e = float(newest_force_in_base[i]) + float(setpoint[i])
            if abs(e) <= band or e * m < 0.0:
                continue
            if planned is not None:
                p = float(planned[i])
                if (p - e if p > 0.0 else e - p if p < 0.0 else 0.0) > drop:
                    continue
            return False
        return axes > 0

    def let_go_drop(self) -> float:
        """The fall [N] of an axis's force below the one its motion was planned for that
        means "letting go" (position mode): twice the tool's inertia at the stream's
        acceleration, plus the deadband.

        Under a held push the sensor reads the hand's force less the tool's inertia, m·a,
        with a of either sign (the compensation is static): accelerating it reads up to
        tool_weight / g × stream_accel below the hand (7.6 N for 3 kg at 2.5 m/s²),
        decelerating as much above it. A motion planned on a decelerating reading and a
        newest sample taken accelerating differ by twice that at a constant hand, so only
        a larger fall (15.8 N) within one increment is the hand letting go: it holds on the
        first sample of a hard push's release that is not yet inside the deadband, and on
        a real hand's release ramp before its force is gone. (A 20 N push's straddling
        block, 10 N, is not fall enough: it holds on the next block, in the deadband.)
        """
        s = self.settings
        return 2.0 * s.tool_weight / STANDARD_GRAVITY * s.stream_accel + s.deadband_force

    def setpoint_moments(self, joints: np.ndarray) -> np.ndarray:
        """Return the reduced moments m1 … m6 of −setpoint.torque at the joints [N·m]."""
        if not np.any(self.setpoint_torque):
            return np.zeros(6)
        moment = -self.setpoint_torque
        kin = self.kinematics
        if self.settings.moment_projection == PROJECTION_SEED:
            kin.update(joints)
            axes = np.array([kin.joint_axis(j) for j in range(1, 7)])
            return reduced_moments_seed(moment, axes)
        jac = kin.jacobian(joints, "ft_sensor")
        return jac.T @ np.concatenate([np.zeros(3), moment])

    def _driving_error(self, obs: Observation, err: np.ndarray) -> np.ndarray:
        """The error the law acts on: the average, or the newest sample's (admittance law).

        The admittance law asks for a speed, not a step per cycle: the sensor's noise (1/8 N)
        moves it by 0.7 mm/s, while the average of a window still filling at the push onset
        asks for a token step (2 N of a 20 N push: 0.02 mm) that delays the first real one.
        """
        if self.guide is None or obs.newest_force_in_base is None:
            return err
        return self._error(obs.newest_force_in_base, obs.reduced_moments, obs.joints)

    def _position_step(self, error: np.ndarray, obs: Observation) -> np.ndarray:
        if self.contact is not None:
            return self.contact.step(error, obs.force_in_base, obs.in_flight)
        if self.guide is None:
            return self.pi.step(error)
        step = self.guide.step(error)
        largest = float(np.max(np.abs(step)))
        limit = self.settings.max_step_linear
        if self.settings.clamp_steps and largest > limit:
            step = step * (limit / largest)     # the clamp keeps the push's direction
        return step

    def step(self, obs: Observation) -> Increment:
        """Run one cycle: checks, PI, limit check of the increment.

        Returns:
            The increment to send (possibly all zeros: nothing to send this cycle).

        Raises:
            LoopEnded: any end condition; the increment is never returned then.
        """
        self.check(obs)
        err = self.error(obs)
        self.last_error = err
        if self.contact is None:
            driving = np.where(self._released(obs, err), 0.0, self._driving_error(obs, err))
        else:   # at a rest point the average is the force; the runner watches the newest
            driving = err
        joints = np.asarray(obs.joints, dtype=float)
        s = self.settings
        target = np.zeros(6)
        if self.mode == MODE_POSITION:
            target[:3] = self._position_step(driving[:3], obs)
            target[:3] = np.round(target[:3] / WIRE_LENGTH) * WIRE_LENGTH
            limit, unit, scale = s.step_limit_linear, "mm", 1e3
            kind = KIND_FLANGE_RELATIVE
        else:
            target[2:6] = self.pi.step(driving[2:6])
            target[2:6] = np.round(target[2:6] / WIRE_ANGLE) * WIRE_ANGLE
            limit, unit, scale = s.step_limit_angular, "deg", math.degrees(1.0)
            kind = KIND_JOINTS_RELATIVE
        largest = float(np.max(np.abs(target)))
        if largest > limit:
            raise LoopEnded(Reason.JOINT_LIMIT, f"increment of {largest * scale:.3f} {unit} "
                                                f"beyond the step limit {limit * scale:.3f} "
                                                f"{unit}")
        joints_after = joints.copy()
        if largest > 0.0:
            try:
                if kind == KIND_FLANGE_RELATIVE:
                    joints_after = self.kinematics.joints_for_flange_step(joints, target[:3])
                else:
                    joints_after = joints + target
                    self.kinematics.check_joints(joints_after)
                    self.kinematics.check_reach(
                        self.kinematics.forward(joints_after).translation)
            except KinematicsError as err_kin:
                raise LoopEnded(Reason.JOINT_LIMIT, f"increment {np.round(target, 6).tolist()} "
                                                    f"refused: {err_kin}") from err_kin
        self.cycles += 1
        return Increment(kind, target, err, joints_after)
