"""Gravity and mounting compensation, base-frame wrench and reduced joint moments (seed §5).

With R = rotation of ``ft_sensor`` in ``base_link`` (R13 = R12·R23), DESIGN.md:

- F_g = Rᵀ·F1; F_r = F_0 − F_v − F_g; base-frame force F* = R·F_r
- r_c = R·r_c0; M_g0 = r_c × F1; M_g = Rᵀ·M_g0; M_r = M_0 − M_v − M_g
- reduced moments: from the joint-6 frame down to the joint-3 frame, keep z as m_i, zero
  it, rotate the rest into frame i−1.

"The joint-i frame" of the seed is the frame whose z is joint i's axis (DH frame i−1; in
DH frame i the z of joint 6 would repeat and m5 would always be 0). Rotating a vector from
frame i into frame i−1 and reading its z there equals projecting the base-frame vector on
joint i−1's axis, so the reduction is done in base_link axes with the joint axes of the
Pinocchio model: m_i = z_i·w, then w ← w − m_i·z_i, for i = 6, 5, 4, 3.

After compensation the wrench is what the environment exerts on the tool (DESIGN.md
"Signs"). Everything here is linear in the measured wrench for a given pose, so
:class:`Compensator` folds the pose-dependent terms into one offset, Rᵀ and one 6×6 matrix
when the joints change and applies them to each sample with three numpy calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ff_control.errors import ControlError
from ff_control.kinematics import Kinematics

PROJECTION_SEED = "seed"
PROJECTION_JACOBIAN = "jacobian"
PROJECTIONS = (PROJECTION_SEED, PROJECTION_JACOBIAN)
# Flat indices of the [2:6, 3:6] block of the 6×6 projection (rows m3 … m6, moment columns).
_SEED_BLOCK = np.array([6 * r + c for r in range(2, 6) for c in range(3, 6)])


@dataclass(frozen=True)
class ToolCalibration:
    """Tool and mounting values of the seed's calibration (DESIGN.md).

    Attributes:
        tool_weight: weight of the tool [N]; F1 = (0, 0, −tool_weight) in base_link.
        tool_com: r_c0, centre of mass of the tool in ft_sensor [m].
        force_offset: F_v, mounting force offset in ft_sensor [N].
        moment_offset: M_v, mounting moment offset in ft_sensor [N·m].
    """

    tool_weight: float = 30.0
    tool_com: tuple[float, float, float] = (0.0, 0.0, 0.07)
    force_offset: tuple[float, float, float] = (-12.5, 0.0, -20.0)
    moment_offset: tuple[float, float, float] = (-0.34, -0.18, 0.52)

    def __post_init__(self) -> None:
        for name in ("tool_com", "force_offset", "moment_offset"):
            values = tuple(float(v) for v in getattr(self, name))
            if len(values) != 3 or not all(math.isfinite(v) for v in values):
                raise ControlError(f"{name} must be 3 finite numbers, got {getattr(self, name)!r}")
            object.__setattr__(self, name, values)
        if not (math.isfinite(self.tool_weight) and self.tool_weight >= 0.0):
            raise ControlError(f"tool_weight must be finite and >= 0 N, got {self.tool_weight}")

    @property
    def gravity_in_base(self) -> np.ndarray:
        """F1 = (0, 0, −tool_weight) [N] in base_link."""
        return np.array([0.0, 0.0, -float(self.tool_weight)])


def gravity_wrench_in_sensor(rotation_sensor_to_base: np.ndarray,
                             calibration: ToolCalibration) -> tuple[np.ndarray, np.ndarray]:
    """Return (F_g [N], M_g [N·m]), the tool's weight and its moment, in ft_sensor.

    Args:
        rotation_sensor_to_base: R13, ft_sensor axes in base_link.
        calibration: tool weight and centre of mass.
    """
    rotation = np.asarray(rotation_sensor_to_base, dtype=float)
    f1 = calibration.gravity_in_base
    force = rotation.T @ f1
    com_in_base = rotation @ np.asarray(calibration.tool_com)
    moment = rotation.T @ np.cross(com_in_base, f1)
    return force, moment


def compensate_wrench(wrench_in_sensor: np.ndarray, rotation_sensor_to_base: np.ndarray,
                      calibration: ToolCalibration) -> np.ndarray:
    """Return (F_r, M_r) [N, N·m] in ft_sensor: the measurement less mounting and weight.

    Args:
        wrench_in_sensor: F_0, M_0 as 6 values [N, N·m] in ft_sensor.
        rotation_sensor_to_base: R13.
        calibration: F_v, M_v, tool weight and centre of mass.
    """
    wrench = np.asarray(wrench_in_sensor, dtype=float)
    force_g, moment_g = gravity_wrench_in_sensor(rotation_sensor_to_base, calibration)
    force = wrench[:3] - np.asarray(calibration.force_offset) - force_g
    moment = wrench[3:] - np.asarray(calibration.moment_offset) - moment_g
    return np.concatenate([force, moment])


def wrench_to_base(wrench_in_sensor: np.ndarray,
                   rotation_sensor_to_base: np.ndarray) -> np.ndarray:
    """Return F* = R·F_r and R·M_r (6 values) in base_link axes (about the sensor origin)."""
    rotation = np.asarray(rotation_sensor_to_base, dtype=float)
    wrench = np.asarray(wrench_in_sensor, dtype=float)
    return np.concatenate([rotation @ wrench[:3], rotation @ wrench[3:]])


def reduced_moments_seed(moment_in_base: np.ndarray, joint_axes_in_base: np.ndarray
                         ) -> np.ndarray:
    """Return the seed's reduced moments m1 … m6 [N·m] (m1 = m2 = 0).

    Args:
        moment_in_base: the moment in base_link axes [N·m].
        joint_axes_in_base: 6×3, unit axis of joints 1 … 6 in base_link (rows).
    """
    w = np.array(moment_in_base, dtype=float)
    moments = np.zeros(6)
    for joint in (6, 5, 4, 3):
        axis = joint_axes_in_base[joint - 1]
        moments[joint - 1] = axis @ w
        w -= moments[joint - 1] * axis
    return moments


def reduced_moments_jacobian(wrench_in_base: np.ndarray, sensor_jacobian: np.ndarray
                             ) -> np.ndarray:
    """Return τ = Jᵀ·w [N·m], the joint moments of a wrench at the sensor origin.

    Args:
        wrench_in_base: force [N] and moment [N·m] in base_link axes, about the sensor origin.
        sensor_jacobian: 6×6 Jacobian of ft_sensor in LOCAL_WORLD_ALIGNED (linear rows first).
    """
    return np.asarray(sensor_jacobian).T @ np.asarray(wrench_in_base, dtype=float)


def _seed_rows(jx: list[float], jy: list[float], jz: list[float]) -> list[float]:
    """Rows r3, r4, r5, r6 (flat, 12 values) of the seed's reduction m = r·w.

    ``jx, jy, jz``: the angular rows of the joint Jacobian (column i: joint i+1's axis in
    base_link). r6 = z6, r5 = z5 − (z5·z6)·r6, r4 = z4 − (z4·z6)·r6 − (z4·z5)·r5,
    r3 = z3 − (z3·z6)·r6 − (z3·z5)·r5 − (z3·z4)·r4; inline float arithmetic (~2 µs less
    than helper calls, ~10x less than numpy on 3-vectors).
    """
    x3, x4, x5, x6 = jx[2:6]
    y3, y4, y5, y6 = jy[2:6]
    z3, z4, z5, z6 = jz[2:6]
    k = x5 * x6 + y5 * y6 + z5 * z6
    a5, b5, c5 = x5 - k * x6, y5 - k * y6, z5 - k * z6
    k6, k5 = x4 * x6 + y4 * y6 + z4 * z6, x4 * x5 + y4 * y5 + z4 * z5
    a4, b4, c4 = x4 - k6 * x6 - k5 * a5, y4 - k6 * y6 - k5 * b5, z4 - k6 * z6 - k5 * c5
    k6 = x3 * x6 + y3 * y6 + z3 * z6
    k5 = x3 * x5 + y3 * y5 + z3 * z5
    k4 = x3 * x4 + y3 * y4 + z3 * z4
    return [x3 - k6 * x6 - k5 * a5 - k4 * a4, y3 - k6 * y6 - k5 * b5 - k4 * b4,
            z3 - k6 * z6 - k5 * c5 - k4 * c4, a4, b4, c4, a5, b5, c5, x6, y6, z6]


@dataclass
class CompensatedSample:
    """Views into a :class:`Compensator`'s buffers, valid until its next ``process``.

    Attributes:
        wrench_in_sensor: F_r, M_r [N, N·m] in ft_sensor.
        wrench_in_base: F*, R·M_r [N, N·m] in base_link axes, about the sensor origin.
        reduced_moments: m1 … m6 [N·m] about the joint axes.
    """

    wrench_in_sensor: np.ndarray
    wrench_in_base: np.ndarray
    reduced_moments: np.ndarray
    #: All three in one array of 18 (the three attributes are views into it, in this
    #: order): one ``tolist`` gives every value a publish packs.
    values: np.ndarray | None = None

    @property
    def base_and_reduced(self) -> np.ndarray:
        """wrench_in_base then reduced_moments, 12 values (a view; the averager's row)."""
        return self.values[6:]


@dataclass
class Compensator:
    """Per-sample compensation with the pose-dependent terms cached between joint updates.

    Args:
        kinematics: the FS06N model (this object owns its pin.Data while in use).
        calibration: tool and mounting values.
        projection: ``seed`` or ``jacobian`` (reduced moments).
    """

    kinematics: Kinematics
    calibration: ToolCalibration = field(default_factory=ToolCalibration)
    projection: str = PROJECTION_SEED

    def __post_init__(self) -> None:
        if self.projection not in PROJECTIONS:
            raise ControlError(f"moment_projection {self.projection!r} not in {PROJECTIONS}")
        self._offset = np.zeros(6)             # F_v + F_g, M_v + M_g [ft_sensor]
        self._rotation_t = np.eye(3)           # Rᵀ: ft_sensor -> base_link on row vectors
        self._project = np.zeros((6, 6))       # base-frame wrench -> reduced moments
        self._project_flat = self._project.reshape(-1)
        # One buffer for the three results (compensated, base, reduced): the sample path
        # copies its last 12 values as the averager's row and packs all 18 from one list.
        self._values = np.zeros(18)
        self._compensated = self._values[0:6]
        self._force_v = np.asarray(self.calibration.force_offset, dtype=float)
        self._moment_v = np.asarray(self.calibration.moment_offset, dtype=float)
        self._com = np.asarray(self.calibration.tool_com, dtype=float)
        self._com_list = list(self.calibration.tool_com)
        self._force_v_list = list(self.calibration.force_offset)
        self._moment_v_list = list(self.calibration.moment_offset)
        self._reduce = np.zeros((6, 3))
        self.rotation_sensor_to_base = np.eye(3)
        self.ready = False
        self._base = self._values[6:12]
        self._compensated_2x3 = self._compensated.reshape(2, 3)
        self._base_2x3 = self._base.reshape(2, 3)
        self._reduced = self._values[12:18]
        self.sample = CompensatedSample(self._compensated, self._base, self._reduced,
                                        self._values)

    def set_joints(self, joints: np.ndarray,
                   rotation_sensor_to_base: np.ndarray | None = None) -> None:
        """Recompute the pose-dependent terms for new joints JT1 … JT6 [rad].

        Args:
            joints: current joints [rad].
            rotation_sensor_to_base: R13 from another source (the controller's XYZOAT times
                M23) to use for compensation and the base transform; None: from the joints.
        """
        kin = self.kinematics
        placement = kin.update(joints)
        rotation = (placement.rotation if rotation_sensor_to_base is None
                    else np.asarray(rotation_sensor_to_base, dtype=float))
        self.rotation_sensor_to_base = rotation
        # Small 3-vector algebra in Python floats: a numpy call costs ~1 µs, a float op
        # ~50 ns. F_g = Rᵀ·F1 with F1 = (0, 0, −w) is the third row of R times −w;
        # M_g = Rᵀ·(R·r_c0 × F1) = r_c0 × F_g (a rotation preserves the cross product).
        rows = rotation.tolist()
        weight = self.calibration.tool_weight
        r20, r21, r22 = rows[2]
        gx, gy, gz = -weight * r20, -weight * r21, -weight * r22
        fvx, fvy, fvz = self._force_v_list
        cx, cy, cz = self._com_list
        mvx, mvy, mvz = self._moment_v_list
        self._offset[:] = (fvx + gx, fvy + gy, fvz + gz, mvx + cy * gz - cz * gy,
                           mvy + cz * gx - cx * gz, mvz + cx * gy - cy * gx)
        # Per sample the base transform is (F_r; M_r) as a 2×3 block times Rᵀ, and the
        # reduced moments are a second small product on the base-frame wrench (rows for
        # JT1 … JT6), so nothing here is multiplied by R per pose.
        self._rotation_t = rotation.T
        if self.projection == PROJECTION_SEED:
            # m6 = z6·w, w ← w − m6·z6, m5 = z5·w, … is linear in w: its rows are
            # r6 = z6, r5 = z5 − (z5·z6)·r6, r4 = z4 − (z4·z6)·r6 − (z4·z5)·r5, …
            _, _, _, jx, jy, jz = kin.data.J.tolist()   # one conversion; angular rows: axes
            self._project_flat[_SEED_BLOCK] = _seed_rows(jx, jy, jz)   # [2:6, 3:6]
        else:
            self._project[:, :] = kin.sensor_jacobian().T
        self.ready = True

    def process(self, wrench_in_sensor: np.ndarray) -> CompensatedSample:
        """Compensate one sample F_0, M_0 [N, N·m] in ft_sensor for the last joints.

        Returns:
            The sample's views (overwritten by the next call; copy to keep).

        Raises:
            ControlError: :meth:`set_joints` was never called.
        """
        if not self.ready:
            raise ControlError("no joints yet: call set_joints before process")
        np.subtract(wrench_in_sensor, self._offset, out=self._compensated)
        np.dot(self._compensated_2x3, self._rotation_t, out=self._base_2x3)
        np.dot(self._project, self._base, out=self._reduced)
        return self.sample

    def project_moment(self, moment_in_base: np.ndarray) -> np.ndarray:
        """Return the reduced moments [N·m] of a base-frame moment at the last joints.

        Used for the orientation set point, projected like a measured moment.
        """
        wrench_in_base = np.zeros(6)
        wrench_in_base[3:] = moment_in_base
        return self._project @ wrench_in_base
