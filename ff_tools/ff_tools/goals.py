"""Force-feedback goals from an operator's words: the mode, the set point items
(``fx=1,fz=-10``, reduced moments ``m3`` … ``m6``) and the goal that carries them.

Used by ``ffctl.py``, ``demo.py`` and :class:`ff_tools.client.CellClient`'s callers; no node,
no rclpy (the messages only).
"""

from __future__ import annotations

import math

from ff_interfaces.action import ForceFeedback

MODES = {"position": ForceFeedback.Goal.MODE_POSITION,
         "orientation": ForceFeedback.Goal.MODE_ORIENTATION}
REASONS = {getattr(ForceFeedback.Result, n): n[len("REASON_"):].lower()
           for n in dir(ForceFeedback.Result) if n.startswith("REASON_")}
SETPOINT_KEYS = {"fx": ("force", "x"), "fy": ("force", "y"), "fz": ("force", "z"),
                 "tx": ("torque", "x"), "ty": ("torque", "y"), "tz": ("torque", "z"),
                 "mx": ("torque", "x"), "my": ("torque", "y"), "mz": ("torque", "z")}
#: Reduced-moment set points (orientation mode), turned into a base torque at the pose.
MOMENT_KEYS = {"m3": 3, "m4": 4, "m5": 5, "m6": 6}


def parse_setpoint(text: str) -> dict[str, float]:
    """Parse ``fx=1,fz=-10,tz=0.5`` into {key: value}.

    Keys: fx fy fz [N], tx ty tz (or mx my mz) [N·m] in base_link, and m3 … m6 [N·m],
    reduced moments for orientation mode (see :func:`torque_for_moments`).

    Raises:
        ValueError: unknown key, missing value, or a value that is not a finite number.
    """
    values: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in text.split(","))):
        key, sep, raw = item.partition("=")
        key = key.strip().lower()
        if not sep or key not in SETPOINT_KEYS and key not in MOMENT_KEYS:
            raise ValueError(f"set point item {item!r}: want KEY=VALUE with KEY in "
                             f"{', '.join(sorted(SETPOINT_KEYS) + sorted(MOMENT_KEYS))}")
        try:
            value = float(raw)
        except ValueError as err:
            raise ValueError(f"set point {key}={raw!r} is not a number") from err
        if not math.isfinite(value):
            raise ValueError(f"set point {key}={raw!r} is not finite")
        values[key] = value
    return values


def make_goal(mode: str, setpoint: dict[str, float] | None = None,
              duration: float = 0.0) -> ForceFeedback.Goal:
    """Build a ForceFeedback goal from a mode name, set point items and duration [s]."""
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} not one of {', '.join(MODES)}")
    if not (duration >= 0.0 and math.isfinite(duration)):
        raise ValueError(f"duration {duration} s must be >= 0 (0: until cancelled)")
    goal = ForceFeedback.Goal(mode=MODES[mode], duration=float(duration))
    moments = [k for k in (setpoint or {}) if k in MOMENT_KEYS]
    if moments and mode != "orientation":
        raise ValueError(f"set points {', '.join(moments)} are reduced moments: orientation "
                         "mode only")
    if moments and any(k in setpoint for k in ("tx", "ty", "tz", "mx", "my", "mz")):
        raise ValueError("give either a base torque (tx, ty, tz) or reduced moments (m3..m6)")
    for key, value in (setpoint or {}).items():
        if key in MOMENT_KEYS:
            continue  # needs the pose: torque_for_moments()
        part, axis = SETPOINT_KEYS[key]
        setattr(getattr(goal.setpoint, part), axis, float(value))
    return goal


def torque_for_moments(joints, moments: dict[str, float]):
    """Return the base torque whose reduced moments best match ``moments`` at ``joints``.

    The loop drives the reduced moments to those of −setpoint.torque (seed's reduction,
    joint 6 down to joint 3). A torque has three components and there are four moments, so
    the requested ones are met in the least-squares sense and the others follow.

    Args:
        joints: JT1 … JT6 [rad].
        moments: {"m4": value, ...} [N·m].

    Returns:
        (setpoint torque in base_link [N·m], the m1 … m6 it asks for at this pose).
    """
    import numpy as np

    from ff_control.compensation import reduced_moments_seed
    from ff_control.kinematics import Kinematics

    kin = Kinematics()
    kin.update(np.asarray(joints, dtype=float))
    axes = np.array([kin.joint_axis(j) for j in range(1, 7)])
    # The reduction is linear in the moment: its matrix column by column.
    reduce = np.column_stack([reduced_moments_seed(e, axes) for e in np.eye(3)])
    rows = [MOMENT_KEYS[k] - 1 for k in moments]
    wanted = np.array(list(moments.values()), dtype=float)
    moment, *_ = np.linalg.lstsq(reduce[rows], wanted, rcond=None)
    return -moment, reduce @ moment
