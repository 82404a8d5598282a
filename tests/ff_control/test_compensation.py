"""Compensation and reduced moments (ff_control.compensation) against the plain seed."""

import numpy as np
import pytest

from ff_control.compensation import (
    Compensator,
    ToolCalibration,
    compensate_wrench,
    gravity_wrench_in_sensor,
    reduced_moments_jacobian,
    reduced_moments_seed,
    wrench_to_base,
)
from ff_control.errors import ControlError
from ff_control.kinematics import JOINT_LOWER, JOINT_UPPER, Kinematics
from ff_tools import plain_seed

UP = np.zeros(6)                                   # sensor z up (flange vertical up)
DOWN = np.radians([0, 0, -90, 0, -90, 0])          # sensor z down


@pytest.fixture(scope="module")
def kin():
    return Kinematics()


def random_cases(seed, n):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        q = rng.uniform(JOINT_LOWER, JOINT_UPPER)
        wrench = np.concatenate([rng.uniform(-100, 100, 3), rng.uniform(-10, 10, 3)])
        yield q, wrench


def test_functions_match_plain_seed_200_poses(kin):
    calib = ToolCalibration()
    for q, wrench in random_cases(30, 200):
        fr, mr, f_star = plain_seed.compensate(wrench[:3], wrench[3:], q)
        rotation = kin.forward(q, "ft_sensor").rotation
        comp = compensate_wrench(wrench, rotation, calib)
        np.testing.assert_allclose(comp[:3], fr, atol=1e-9)
        np.testing.assert_allclose(comp[3:], mr, atol=1e-9)
        np.testing.assert_allclose(wrench_to_base(comp, rotation)[:3], f_star, atol=1e-9)


def test_compensator_matches_plain_seed_200_poses(kin):
    comp = Compensator(kin.copy())
    for q, wrench in random_cases(31, 200):
        fr, mr, f_star = plain_seed.compensate(wrench[:3], wrench[3:], q)
        comp.set_joints(q)
        sample = comp.process(wrench)
        np.testing.assert_allclose(sample.wrench_in_sensor, np.concatenate([fr, mr]),
                                   atol=1e-9)
        np.testing.assert_allclose(sample.wrench_in_base[:3], f_star, atol=1e-9)
        rotation = plain_seed.sensor(q)[:3, :3]
        np.testing.assert_allclose(sample.wrench_in_base[3:], rotation @ mr, atol=1e-9)
        np.testing.assert_allclose(sample.reduced_moments, plain_seed.reduced_moments(mr, q),
                                   atol=1e-9)


def test_reduced_moments_seed_function_matches_plain(kin):
    for q, wrench in random_cases(32, 50):
        kin.update(q)
        axes = np.array([kin.joint_axis(j) for j in range(1, 7)])
        rotation = kin.sensor_placement().rotation
        got = reduced_moments_seed(rotation @ wrench[3:], axes)
        np.testing.assert_allclose(got, plain_seed.reduced_moments(wrench[3:], q), atol=1e-9)


def test_jacobian_projection_is_virtual_work(kin):
    """τ·dq = F·dp + M·dθ of the sensor frame for a small joint motion."""
    comp = Compensator(kin.copy(), projection="jacobian")
    rng = np.random.default_rng(33)
    for q, wrench in random_cases(34, 30):
        comp.set_joints(q)
        sample = comp.process(wrench)
        w_base = sample.wrench_in_base.copy()
        dq = rng.normal(size=6) * 1e-7
        a, b = kin.forward(q, "ft_sensor"), kin.forward(q + dq, "ft_sensor")
        import pinocchio as pin
        work = w_base[:3] @ (b.translation - a.translation) + w_base[3:] @ pin.log3(
            b.rotation @ a.rotation.T)
        assert sample.reduced_moments @ dq == pytest.approx(work, rel=1e-4, abs=1e-12)
        np.testing.assert_allclose(
            sample.reduced_moments,
            reduced_moments_jacobian(w_base, kin.jacobian(q, "ft_sensor")), atol=1e-9)


def test_seed_two_pose_numbers(kin):
    """Seed 5.2.1: up (-12.5, 0, -50) N, down (-12.5, 0, 10) N -> F_v (-12.5, 0, -20), 30 N."""
    up, down = np.array([-12.5, 0, -50.0]), np.array([-12.5, 0, 10.0])
    r_up = kin.forward(UP, "ft_sensor").rotation
    r_down = kin.forward(DOWN, "ft_sensor").rotation
    assert r_up[2, 2] == pytest.approx(1.0) and r_down[2, 2] == pytest.approx(-1.0)
    # F_0 = F_v + R^T F1 in both poses: solve for F_v and the weight.
    weight = (down[2] - up[2]) / 2
    force_v = (up + down) / 2
    assert weight == pytest.approx(30.0)
    np.testing.assert_allclose(force_v, [-12.5, 0, -20.0])
    calib = ToolCalibration(tool_weight=weight, force_offset=tuple(force_v))
    for reading, rotation in ((up, r_up), (down, r_down)):
        gravity, _ = gravity_wrench_in_sensor(rotation, calib)
        np.testing.assert_allclose(reading - force_v, gravity, atol=1e-12)
        comp = compensate_wrench(np.concatenate([reading, calib.moment_offset]), rotation,
                                 calib)
        np.testing.assert_allclose(comp, 0.0, atol=1e-12)


def test_signs_push_and_table(kin):
    """A hand pushing +X gives F*x > 0; a table pressing up gives F*z > 0 (DESIGN 'Signs')."""
    comp = Compensator(kin.copy())
    comp.set_joints(DOWN)
    rotation = comp.rotation_sensor_to_base
    rest = np.concatenate([np.array([-12.5, 0, -20.0]) + rotation.T @ [0, 0, -30.0],
                           [-0.34, -0.18, 0.52]])
    for external in ([15.0, 0, 0], [0, 0, 8.0]):
        wrench = rest.copy()
        wrench[:3] += rotation.T @ np.array(external)
        com = np.array([0, 0, 0.07])
        wrench[3:] += np.cross(com, rotation.T @ np.array(external))
        sample = comp.process(wrench)
        np.testing.assert_allclose(sample.wrench_in_base[:3], external, atol=1e-9)


def test_compensator_errors(kin):
    with pytest.raises(ControlError, match="no joints"):
        Compensator(kin.copy()).process(np.zeros(6))
    with pytest.raises(ControlError, match="moment_projection"):
        Compensator(kin.copy(), projection="other")
    with pytest.raises(ControlError, match="tool_com"):
        ToolCalibration(tool_com=(0, 0))


def test_project_moment_matches_measured_projection(kin):
    comp = Compensator(kin.copy())
    for q, wrench in random_cases(35, 20):
        comp.set_joints(q)
        sample = comp.process(wrench)
        np.testing.assert_allclose(comp.project_moment(sample.wrench_in_base[3:]),
                                   sample.reduced_moments, atol=1e-9)


def _separate_buffers_process(comp: Compensator, wrench: np.ndarray):
    """Compensator.process as it was before its three results shared one buffer: the same
    three numpy calls, each into an array of its own (the reference of the parity test)."""
    compensated, base, reduced = np.zeros(6), np.zeros(6), np.zeros(6)
    np.subtract(wrench, comp._offset, out=compensated)
    np.dot(compensated.reshape(2, 3), comp._rotation_t, out=base.reshape(2, 3))
    np.dot(comp._project, base, out=reduced)
    return compensated, base, reduced


@pytest.mark.parametrize("projection", ["seed", "jacobian"])
def test_one_buffer_for_the_three_results_gives_the_same_values_bit_for_bit(kin, projection):
    """The sample path packs all 18 values from one list and copies the last 12 as the
    averager's row; the values are those of three separate arrays, bit for bit."""
    calib = ToolCalibration(30.0, (0.01, -0.02, 0.08), (1.5, -2.0, 0.5), (0.1, 0.05, -0.2))
    comp = Compensator(kin.copy(), calib, projection)
    for q, wrench in random_cases(32, 300):
        comp.set_joints(q)
        sample = comp.process(wrench)
        expected = _separate_buffers_process(comp, wrench)
        got = (sample.wrench_in_sensor, sample.wrench_in_base, sample.reduced_moments)
        for want, have in zip(expected, got, strict=True):
            assert have.tobytes() == want.tobytes()
        assert sample.values.tobytes() == b"".join(a.tobytes() for a in expected)
        assert sample.base_and_reduced.tobytes() == expected[1].tobytes() + \
            expected[2].tobytes()
        assert np.shares_memory(sample.values, sample.reduced_moments)
