"""Parameters of the kawasaki_bridge node: one table, one pure validation (no rclpy).

The table is in the cell's shared spec type (:class:`ff_params.Param`); the node declares it
with real descriptors (:func:`ff_params.ros.declare`: ranges, read-only for what is fixed at
start). Defaults are config/cell.yaml's (block ``kawasaki_bridge``; a test checks that they
agree). Out of range: a :class:`~kawasaki_bridge.errors.ParameterError` naming value and
limit; the node refuses to start, or refuses the runtime change.
"""

from __future__ import annotations

from ff_params import Param
from ff_params import validate as _validate
from kawasaki_bridge.errors import ParameterError


def ParamSpec(name: str, default: object, description: str, low: float | None = None,  # noqa: N802
              high: float | None = None, runtime: bool = False) -> Param:
    """One parameter (the cell's shared spec type): read-only unless ``runtime``."""
    return Param(name, default, description, low, high, read_only=not runtime, live=runtime,
                 non_empty=isinstance(default, str))


PARAMETERS: tuple[Param, ...] = (
    ParamSpec("controller_host", "127.0.0.1", "D71 address"),
    ParamSpec("controller_port", 49200, "D71 TCP port", 1, 65535),
    ParamSpec("heartbeat_period", 0.1, "[s] PC -> D71 heartbeat (Com 0), at most 0.1",
              0.01, 0.1),
    ParamSpec("controller_timeout", 0.5, "[s] no state for this long: controller lost",
              0.05, 10.0),
    ParamSpec("controller_watchdog", 0.5, "[s] the D71's watchdog (ffcell.as wd.time): "
              "unable to send for longer, the bridge treats the link as lost at once",
              0.05, 60.0),
    ParamSpec("reconnect_min", 0.25, "[s] first reconnect back-off, doubling", 0.01, 10.0),
    ParamSpec("reconnect_max", 5.0, "[s] longest back-off", 0.01, 60.0),
    ParamSpec("move_timeout", 10.0, "[s] default Move goal timeout", 0.01, 3600.0,
              runtime=True),
    ParamSpec("state_publish_rate", 100.0,
              "[Hz] /joint_states, /flange_pose, /kawasaki/status", 1.0, 1000.0),
    ParamSpec("accel_percent", 25, "Com 5 Vec1 [%] (25 %: ff_control.stream_accel 2.5 m/s^2)",
              1, 100, runtime=True),
    ParamSpec("decel_percent", 25, "Com 5 Vec2 [%] (25 %: ff_control.stream_accel 2.5 m/s^2)",
              1, 100, runtime=True),
    ParamSpec("speed_percent", 100, "Com 5 Vec3 [%]", 1, 100, runtime=True),
    ParamSpec("mech_speed_mm_s", 1000, "Com 5 Vec4, mechanical speed [mm/s]", 1, 8000,
              runtime=True),
    ParamSpec("reach", 1.0, "[m] pose targets farther from the base origin are refused",
              0.05, 1.0, runtime=True),
)
BY_NAME = {spec.name: spec for spec in PARAMETERS}
SPEED_PARAMETERS = ("accel_percent", "decel_percent", "speed_percent", "mech_speed_mm_s")


def validate(values: dict[str, object]) -> dict[str, object]:
    """Return the complete, checked parameter set (defaults filled in).

    Raises:
        ParameterError: unknown name, wrong type, value out of bounds, or
            reconnect_min > reconnect_max (the message names value and limit).
    """
    out = _validate(PARAMETERS, values, ParameterError, "kawasaki_bridge")
    if out["reconnect_min"] > out["reconnect_max"]:
        raise ParameterError(f"reconnect_min = {out['reconnect_min']} exceeds "
                             f"reconnect_max = {out['reconnect_max']}")
    return out
