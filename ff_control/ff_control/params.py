"""Every parameter of the ff_control node, declared once, and their validation (pure).

``PARAMETERS`` is the table (name, type, default, bounds, description, live) in the cell's
shared spec type (:class:`ff_params.Param`); the node declares exactly these with real ROS
descriptors (:func:`ff_params.ros.declare`); :func:`validate` turns a mapping of values into
a :class:`Config` or raises ParameterError naming the value and its limit. The defaults are
config/cell.yaml's (a test checks that they agree). Live parameters (gains, deadbands, step
clamps) change while a goal runs; the others are structural and :func:`check_change`
refuses them while a goal runs.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import field, make_dataclass
from typing import Any

from ff_control import affinity
from ff_control.errors import ParameterError
from ff_params import Param
from ff_params import defaults as _defaults
from ff_params import validate as _validate

#: One parameter of the table (the cell's shared spec type, see ff_params.spec).
ParamSpec = Param


def _p(name, kind, default, description, low=None, high=None, choices=(), length=0,
       live=False, read_only=False) -> Param:
    return Param(name, default, description, low, high, tuple(choices), length, live=live,
                 kind=kind, read_only=read_only)


PI = math.pi
PARAMETERS: tuple[ParamSpec, ...] = (
    # Inputs
    _p("wrench_topic", "str", "/netft/wrench", "wrench input: /netft/wrench or "
       "/netft/wrench_filtered", choices=("/netft/wrench", "/netft/wrench_filtered")),
    # Frames and model
    _p("sensor_yaw", "float", PI / 2, "[rad] M23: ft_sensor = flange rotated about z", -PI, PI),
    _p("pose_source", "str", "joints", "sensor pose from joints (kinematics) or from the "
       "controller's XYZOAT", choices=("joints", "controller")),
    _p("pose_check_position", "float", 0.001, "[m] warn when the two pose sources disagree "
       "by more", 0.0, 0.1, live=True),
    _p("pose_check_angle", "float", math.radians(0.1), "[rad] warn when the two pose "
       "sources' orientations disagree by more", 0.0, 0.5, live=True),
    _p("moment_projection", "str", "seed", "reduced moments: seed (joint 6 -> joint 3) or "
       "jacobian (J^T w)", choices=("seed", "jacobian")),
    _p("kinematics_correction_file", "str", "", "YAML of joint offsets, base yaw and link "
       "corrections from calibration; empty: nominal model"),
    _p("joint_limit_margin", "float", math.radians(1.0), "[rad] increments must keep the "
       "joints this far inside their limits", 0.0, 0.2),
    _p("reach", "float", 1.0, "[m] increments must keep the flange within this distance "
       "of the base origin", 0.1, 1.5),
    # Tool and mounting
    _p("tool_weight", "float", 30.0, "[N] F1 = (0, 0, -tool_weight) in base_link", 0.0, 200.0),
    _p("tool_com", "float_array", [0.0, 0.0, 0.07], "[m] r_c0, tool centre of mass in "
       "ft_sensor", -0.5, 0.5, length=3),
    _p("force_offset", "float_array", [-12.5, 0.0, -20.0], "[N] F_v, mounting force offset "
       "in ft_sensor", -660.0, 660.0, length=3),
    _p("moment_offset", "float_array", [-0.34, -0.18, 0.52], "[N·m] M_v, mounting moment "
       "offset in ft_sensor", -60.0, 60.0, length=3),
    # Loop
    _p("loop_location", "str", "pc", "pc: PI here, increments via /kawasaki/move; "
       "controller: seed's split (Com 4/6/7)", choices=("pc", "controller")),
    _p("loop_mode", "str", "auto", "waiting: each increment waits for its move (the "
       "seed's pattern); streaming: the next increment goes out while the previous one runs, "
       "at most queue_depth in flight, the controller blends them (position mode: the "
       "admittance law, for a zero set point; a force set point runs the contact law as "
       "under auto); auto: streaming for position-mode goals with a zero set point "
       "(hand guiding), the contact law (contact_*) for position-mode goals with a force "
       "set point, waiting otherwise (orientation mode)",
       choices=("waiting", "streaming", "auto")),
    _p("queue_depth", "int", 2, "streaming: increments in flight at most (the running move "
       "plus the waiting ones; DESIGN.md: the controller queues one waiting move)", 1, 2),
    _p("wait_for_completion", "bool", True, "waiting mode: each increment waits for its move "
       "to complete (false: not waited for, never stacked either)"),
    _p("cycle_period", "float", 0.02, "[s] shortest time between increments", 0.0, 1.0),
    _p("average_samples", "int", 10, "wrench samples averaged as the loop's input", 1, 1000),
    _p("admittance", "float", 0.0055, "[m/s per N] streamed position mode: flange speed per "
       "newton of force error beyond deadband_force (the admittance the operator feels)",
       0.0, 0.02, live=True),
    _p("guide_speed_max", "float", 0.2, "[m/s] streamed position mode: the largest flange "
       "speed asked for (the step clamp max_step_linear may cap it lower)", 0.001, 0.25,
       live=True),
    _p("stream_accel", "float", 2.5, "[m/s^2] the controller's linear acceleration of a "
       "relative move: must equal the bridge's Com 5 (accel % x min(mech speed, 8 m/s) x "
       "speed % / 0.1 s; ff_control.guiding.linear_accel)", 0.01, 80.0),
    _p("blend_accuracy", "float", 0.001, "[m] the controller's blend radius (ffcell.as "
       "ACCURACY 1): a queued move starts where the running one has this much path left",
       0.0, 0.05),
    _p("kp_force", "float_array", [1.5e-4] * 3, "[m/N] per cycle, X Y Z", 0.0, 1e-3, length=3,
       live=True),
    _p("ki_force", "float_array", [1e-6] * 3, "[m/N] per cycle, times the window sum",
       0.0, 1e-3, length=3, live=True),
    _p("kp_moment", "float_array", [0.004] * 4, "[rad/(N·m)] per cycle, JT3..JT6",
       0.0, 0.1, length=4, live=True),
    _p("ki_moment", "float_array", [1e-5] * 4, "[rad/(N·m)] per cycle, times the window "
       "sum", 0.0, 0.1, length=4, live=True),
    _p("integral_window", "int", 20, "FIFO length of the integral (seed 5.6.2)", 1, 1000),
    _p("anti_windup", "bool", True, "stop filling the integral window while clamped",
       live=True),
    _p("integral_reset", "bool", True, "empty an axis's integral window when its error is in "
       "the deadband or changes sign (false: seed-style, the integral drains after a release)",
       live=True),
    _p("release_check", "bool", True, "an axis whose newest sample's error is in the deadband "
       "or opposite to the averaged error moves 0 this cycle (a let-go hand stops the flange "
       "at once, not after the averaging window)", live=True),
    _p("deadband_force", "float", 0.5, "[N] force errors up to this count as 0", 0.0, 50.0,
       live=True),
    _p("deadband_moment", "float", 0.02, "[N·m] moment errors up to this count as 0",
       0.0, 5.0, live=True),
    _p("clamp_steps", "bool", True, "clamp each increment to max_step_*; off (seed-style, "
       "logged) still aborts beyond step_limit_*", live=True),
    _p("max_step_linear", "float", 0.015, "[m] per increment and axis (streamed: the "
       "admittance law's steps, 11.5 mm at 20 N; waiting: kp x error)", 1e-5, 0.02,
       live=True),
    _p("max_step_angular", "float", math.radians(0.5), "[rad] per cycle and joint",
       1e-5, math.radians(2.0), live=True),
    _p("step_limit_linear", "float", 0.03, "[m] an increment beyond this aborts the goal",
       1e-4, 0.05),
    _p("step_limit_angular", "float", math.radians(5.0), "[rad] an increment beyond this "
       "aborts the goal", 1e-4, math.radians(10.0)),
    # The contact law (loop_mode auto or streaming, position mode, a force set point)
    _p("contact_stiffness", "float", 5000.0, "[N/m] contact law: the surface stiffness "
       "assumed until one is measured; approach steps are |set point| / this, so a surface "
       "at most this stiff is reached without overshoot", 100.0, 1e6, live=True),
    _p("contact_stiffness_min", "float", 500.0, "[N/m] contact law: lowest stiffness the "
       "online estimate may take (<= contact_stiffness)", 10.0, 1e6, live=True),
    _p("contact_stiffness_max", "float", 200000.0, "[N/m] contact law: highest stiffness "
       "the online estimate may take (>= contact_stiffness)", 100.0, 1e7, live=True),
    _p("contact_gain", "float", 1.0, "contact law: share of the deadbeat step error / "
       "stiffness taken per step", 0.05, 1.0, live=True),
    _p("contact_deadband", "float", 0.25, "[N] contact law: force errors up to this (per "
       "axis) move nothing", 0.0, 50.0, live=True),
    _p("contact_detect", "float", 1.0, "[N] contact law: pressing force along the set point "
       "at which the tool touches (queued approach steps are then held)", 0.1, 100.0,
       live=True),
    _p("contact_fine_gain", "float", 0.5, "contact law: share of the deadbeat step taken "
       "within contact_fine_band of the set point", 0.05, 1.0, live=True),
    _p("contact_fine_band", "float", 1.0, "[N] contact law: the fine zone around the set "
       "point", 0.0, 50.0, live=True),
    _p("contact_hold_margin", "float", 1.0, "[N] contact law: a moving step is held when the "
       "moving average presses this far past the set point", 0.0, 100.0, live=True),
    # Safety
    _p("force_limit", "float", 200.0, "[N] |F| beyond: abort and hold", 1.0, 2000.0),
    _p("moment_limit", "float", 20.0, "[N·m] |M| beyond: abort and hold", 0.1, 60.0),
    _p("sensor_timeout", "float", 0.1, "[s] no wrench for this long: abort", 0.005, 5.0),
    _p("status_timeout", "float", 1.0, "[s] no /kawasaki/status for this long counts as "
       "controller lost (besides connected: false)", 0.1, 10.0),
    _p("move_timeout", "float", 2.0, "[s] per increment", 0.1, 60.0),
    _p("diagnostics_period", "float", 1.0, "[s] /diagnostics", 0.05, 60.0),
    # Process
    _p("executor", "str", "events", "events: rclpy's EventsExecutor (callbacks registered "
       "with the middleware, no wait-set rebuild per wake-up); single_threaded: rclpy's "
       "Python SingleThreadedExecutor. Set at start only", choices=("events", "single_threaded"),
       read_only=True),
    _p("pin_cpu", "str", "", "the CPU every thread of ff_control runs on: '' not pinned "
       "(the default: at bringup's SCHED_FIFO, threads of one priority on one core never "
       "share its time), 'last' the highest-numbered CPU the process may use, or a CPU "
       "number as a string (one core: its threads' hand-overs wake no other core, less CPU "
       "per sample). Set at start only", read_only=True),
)

SPECS: dict[str, ParamSpec] = {spec.name: spec for spec in PARAMETERS}

_PYTHON_TYPES = {"bool": bool, "int": int, "float": float, "str": str,
                 "float_array": tuple[float, ...]}
Config = make_dataclass(
    "Config", [(spec.name, _PYTHON_TYPES[spec.kind], field(default=None))
               for spec in PARAMETERS], frozen=True)
Config.__doc__ = "Validated values of every ff_control parameter (attributes by name)."


def _check(spec: Param, value: Any) -> Any:
    return spec.check(value, ParameterError)


def defaults() -> dict[str, Any]:
    """Return every parameter's default value (arrays as tuples)."""
    return _defaults(PARAMETERS)


def validate(values: Mapping[str, Any]) -> Config:
    """Return the Config of ``values`` (missing names take their defaults).

    Raises:
        ParameterError: an unknown name, a wrong type, a value out of bounds.
    """
    config = Config(**_validate(PARAMETERS, values, ParameterError, "ff_control"))
    affinity.check_setting(config.pin_cpu)
    if not (config.contact_stiffness_min <= config.contact_stiffness
            <= config.contact_stiffness_max):
        raise ParameterError(f"contact_stiffness {config.contact_stiffness} N/m must lie in "
                             f"contact_stiffness_min {config.contact_stiffness_min} .. "
                             f"contact_stiffness_max {config.contact_stiffness_max} N/m")
    return config


def check_change(current: Config, changes: Mapping[str, Any], goal_active: bool) -> Config:
    """Return the Config after ``changes``, refusing structural ones while a goal runs.

    Raises:
        ParameterError: a structural parameter changes while a goal is active, or a value is
            invalid.
    """
    if goal_active:
        structural = sorted(name for name in changes
                            if name in SPECS and not SPECS[name].live
                            and _check(SPECS[name], changes[name]) != getattr(current, name))
        if structural:
            raise ParameterError(f"parameters {structural} are structural: refused while a "
                                 "force-feedback goal runs (only gains, deadbands and step "
                                 "clamps change live)")
    values = {spec.name: getattr(current, spec.name) for spec in PARAMETERS}
    values.update(changes)
    return validate(values)
