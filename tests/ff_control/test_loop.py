"""The pure force-feedback loop (ff_control.loop): increments and every end condition."""

import math

import numpy as np
import pytest

from ff_control.errors import LoopEnded
from ff_control.guiding import step_for_speed
from ff_control.kinematics import Kinematics
from ff_control.loop import (
    KIND_FLANGE_RELATIVE,
    KIND_JOINTS_RELATIVE,
    LAW_ADMITTANCE,
    MODE_ORIENTATION,
    MODE_POSITION,
    WIRE_ANGLE,
    WIRE_LENGTH,
    ForceFeedbackLoop,
    LoopSettings,
    Observation,
    Reason,
)

WORK = np.radians([0, 0, -90, 0, -90, 0])


def obs(force=(0, 0, 0), moment=(0, 0, 0), reduced=(0,) * 6, joints=WORK, age=0.001,
        connected=True, elapsed=0.1, newest_force=None, newest_reduced=None):
    return Observation(np.array(force, float), np.array(moment, float),
                       np.array(reduced, float), np.array(joints, float), age, connected,
                       elapsed,
                       None if newest_force is None else np.array(newest_force, float),
                       None if newest_reduced is None else np.array(newest_reduced, float))


@pytest.fixture
def kin():
    return Kinematics()


def test_position_moves_along_the_error(kin):
    settings = LoopSettings(kp_force=(5e-5,) * 3, ki_force=(0.0,) * 3)
    loop = ForceFeedbackLoop(kin, settings, MODE_POSITION)
    inc = loop.step(obs(force=(20.0, 0, 0)))
    assert inc.kind == KIND_FLANGE_RELATIVE
    np.testing.assert_allclose(inc.target, [20 * 5e-5, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(inc.error, [20.0, 0, 0, 0, 0, 0])
    moved = kin.forward(inc.joints_after).translation - kin.forward(WORK).translation
    np.testing.assert_allclose(moved, inc.target[:3], atol=1e-8)


def test_position_setpoint_settles_where_force_is_minus_setpoint(kin):
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION, setpoint_force=(0, 0, -10))
    assert loop.step(obs(force=(0, 0, 10.0))).is_zero       # F*z = +10: at the set point
    inc = loop.step(obs(force=(0, 0, 0.0)))                   # not touching: go down
    assert inc.target[2] < 0


def test_position_step_is_clamped(kin):
    loop = ForceFeedbackLoop(kin, LoopSettings(max_step_linear=0.002), MODE_POSITION)
    inc = loop.step(obs(force=(100.0, -100.0, 0)))
    np.testing.assert_allclose(inc.target[:2], [0.002, -0.002])


def test_unclamped_step_beyond_step_limit_ends(kin):
    settings = LoopSettings(clamp_steps=False, kp_force=(1e-3,) * 3)
    loop = ForceFeedbackLoop(kin, settings, MODE_POSITION)
    with pytest.raises(LoopEnded) as ended:
        loop.step(obs(force=(35.0, 0, 0)))     # 35 mm > step_limit_linear 30 mm
    assert ended.value.reason == Reason.JOINT_LIMIT and "step limit" in ended.value.message


def test_orientation_turns_wrist_joints(kin):
    settings = LoopSettings(kp_moment=(0.002,) * 4, ki_moment=(0.0,) * 4)
    loop = ForceFeedbackLoop(kin, settings, MODE_ORIENTATION)
    inc = loop.step(obs(reduced=(0, 0, 0.0, 0.5, -0.5, 2.0)))
    assert inc.kind == KIND_JOINTS_RELATIVE
    # Rounded to the wire's 0.01 deg (Com 3), so what is sent is what was checked.
    np.testing.assert_allclose(inc.target, [0, 0, 0, 0.001, -0.001, 0.004], atol=WIRE_ANGLE / 2)
    assert np.all(np.abs(inc.target / WIRE_ANGLE - np.round(inc.target / WIRE_ANGLE)) < 1e-9)
    np.testing.assert_allclose(inc.joints_after, WORK + inc.target)


def test_orientation_setpoint_is_projected_like_a_moment(kin):
    kin.update(WORK)
    tool_axis = kin.joint_axis(6)
    # The tool is to exert 1 N·m about its axis: the loop drives m6 to -1 N·m.
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_ORIENTATION,
                             setpoint_torque=tuple(tool_axis))
    inc = loop.step(obs(reduced=(0, 0, 0, 0, 0, -1.0)))
    assert inc.is_zero
    assert loop.last_error[5] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("kwargs, reason", [
    ({"force": (0, 0, 201.0)}, Reason.FORCE_LIMIT),
    ({"moment": (0, 20.5, 0)}, Reason.MOMENT_LIMIT),
    ({"age": 0.2}, Reason.SENSOR_STALE),
    ({"connected": False}, Reason.CONTROLLER_LOST),
])
def test_abort_checks(kin, kwargs, reason):
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION)
    with pytest.raises(LoopEnded) as ended:
        loop.step(obs(**kwargs))
    assert ended.value.reason == reason
    assert loop.cycles == 0


def test_duration_ends(kin):
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION, duration=1.0)
    loop.step(obs(elapsed=0.99))
    with pytest.raises(LoopEnded) as ended:
        loop.step(obs(elapsed=1.0))
    assert ended.value.reason == Reason.DURATION


def test_increment_leaving_joint_limits_is_refused(kin):
    near = WORK.copy()
    near[5] = math.radians(358.8)
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_ORIENTATION)
    with pytest.raises(LoopEnded) as ended:
        loop.step(obs(reduced=(0, 0, 0, 0, 0, 5.0), joints=near))
    assert ended.value.reason == Reason.JOINT_LIMIT and "joint_6" in ended.value.message


def test_increment_leaving_reach_is_refused(kin):
    stretched = np.radians([0, 60, -40, 0, -30, 0])
    assert np.linalg.norm(kin.forward(stretched).translation) > 0.99
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION)
    with pytest.raises(LoopEnded) as ended:
        for _ in range(20):
            loop.step(obs(force=(0, 100.0, 0), joints=stretched))
    assert ended.value.reason == Reason.JOINT_LIMIT


@pytest.mark.parametrize("kwargs", [{"mode": 3}, {"mode": 0, "duration": -1.0},
                                    {"mode": 0, "setpoint_force": (0, 0, 300.0)},
                                    {"mode": 1, "setpoint_torque": (0, np.nan, 0)}])
def test_bad_goals_rejected(kin, kwargs):
    with pytest.raises(LoopEnded) as ended:
        ForceFeedbackLoop(kin, LoopSettings(), **kwargs)
    assert ended.value.reason == Reason.REJECTED


def test_live_gain_update_keeps_integral(kin):
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION)
    loop.step(obs(force=(4.0, 0, 0)))
    loop.update_settings(LoopSettings(kp_force=(0.0,) * 3, ki_force=(1e-4,) * 3))
    inc = loop.step(obs(force=(4.0, 0, 0)))
    assert inc.target[0] == pytest.approx(1e-4 * 8.0)


def test_reason_values_match_action_definition():
    from ff_interfaces.action import ForceFeedback

    for reason in Reason:
        assert getattr(ForceFeedback.Result, f"REASON_{reason.name}") == reason.value


def test_an_increment_below_the_wire_resolution_is_zero_never_a_zero_packet(kin):
    """Issue 16: a 0.004 mm creep rounded to an all-zero Com 8 on the wire."""
    settings = LoopSettings(kp_force=(0.0,) * 3, ki_force=(1e-6,) * 3, deadband_force=0.0)
    loop = ForceFeedbackLoop(kin, settings, MODE_POSITION)
    inc = loop.step(obs(force=(4.0, 0, 0)))          # 4e-6 m: below 0.01 mm
    assert inc.is_zero
    inc = loop.step(obs(force=(4.0, 0, 0)))          # window sum 8 N: 8e-6 m -> 0.01 mm
    assert inc.target[0] == pytest.approx(WIRE_LENGTH)


def test_the_newest_sample_stops_an_axis_the_operator_let_go(kin):
    """The mean still says 12 N, the newest sample 0.2 N: the hand has let go."""
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION)
    held = loop.step(obs(force=(12.0, 3.0, 0), newest_force=(20.0, 3.0, 0)))
    assert held.target[0] > 0 and held.target[1] > 0
    inc = loop.step(obs(force=(12.0, 3.0, 0), newest_force=(0.2, 3.1, 0)))
    assert inc.target[0] == 0.0 and inc.target[1] > 0      # Y is still pushed
    assert loop.pi.integral[0] == 0.0                      # and X's integral is gone
    opposite = loop.step(obs(force=(5.0, 0, 0), newest_force=(-3.0, 0, 0)))
    assert opposite.is_zero
    off = ForceFeedbackLoop(kin, LoopSettings(release_check=False), MODE_POSITION)
    assert off.step(obs(force=(12.0, 0, 0), newest_force=(0.2, 0, 0))).target[0] > 0


def test_let_go_judges_the_axes_that_move(kin):
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION)
    moving = np.array([0.002, 0, 0, 0, 0, 0])
    assert not loop.let_go(obs(newest_force=(18.0, 0, 0)), moving)
    assert loop.let_go(obs(newest_force=(0.3, 5.0, 0)), moving)     # Y does not move
    assert loop.let_go(obs(newest_force=(-2.0, 0, 0)), moving)      # pulled back
    assert not loop.let_go(obs(newest_force=(0.3, 0, 0)), np.zeros(6))
    assert not loop.let_go(obs(), moving)                            # no newest sample
    turning = ForceFeedbackLoop(kin, LoopSettings(), MODE_ORIENTATION)
    joints_moving = np.array([0, 0, 0, 0, 0, 0.004])
    assert not turning.let_go(obs(newest_force=(0, 0, 0), newest_reduced=(0,) * 5 + (1.0,)),
                              joints_moving)
    assert turning.let_go(obs(newest_force=(0, 0, 0), newest_reduced=(0,) * 5 + (0.01,)),
                          joints_moving)


def test_the_admittance_law_steps_for_the_stream_speed_and_the_clamp_keeps_its_direction(kin):
    settings = LoopSettings(max_step_linear=0.015)
    loop = ForceFeedbackLoop(kin, settings, MODE_POSITION, law=LAW_ADMITTANCE)
    inc = loop.step(obs(force=(20.0, 0, 0)))
    speed = settings.admittance * (20.0 - settings.deadband_force)
    expected = step_for_speed(speed, settings.stream_accel, settings.blend_accuracy)
    np.testing.assert_allclose(inc.target[:3], [expected, 0, 0], atol=WIRE_LENGTH / 2)
    clamped = ForceFeedbackLoop(kin, LoopSettings(max_step_linear=0.002), MODE_POSITION,
                                law=LAW_ADMITTANCE).step(obs(force=(30.0, -40.0, 0)))
    np.testing.assert_allclose(clamped.target[:3], [0.0015, -0.002, 0.0], atol=WIRE_LENGTH)


def test_let_go_fires_on_a_fall_beyond_the_tools_inertia_never_on_a_held_push(kin):
    """Issue 16, release travel: the sensor block that averages the push and the release
    (20 N of a 40 N push) says "let go" against the push the motion was planned for; twice
    the tool's inertia at the stream's acceleration (2 x 3.06 kg x 2.5 m/s^2 = 15.3 N: a
    plan on a decelerating reading, a sample accelerating) does not."""
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION)
    assert loop.let_go_drop() == pytest.approx(2.0 * 30.0 / 9.80665 * 2.5 + 0.5)
    moving = np.array([0.004, 0, 0, 0, 0, 0])
    planned = np.array([40.0, 0, 0, 0, 0, 0])
    assert not loop.let_go(obs(newest_force=(20.0, 0, 0)), moving)         # unplanned: no
    assert loop.let_go(obs(newest_force=(20.0, 0, 0)), moving, planned)
    assert not loop.let_go(obs(newest_force=(40.0 - 15.3, 0, 0)), moving, planned)
    assert not loop.let_go(obs(newest_force=(10.0, 0, 0)), moving, planned / 2)  # 20 N: no
    assert loop.let_go(obs(newest_force=(-20.0, 0, 0)), -moving, -planned)  # along -X
    assert not loop.let_go(obs(newest_force=(45.0, 0, 0)), moving, planned)  # pushed harder
    two = np.array([0.004, 0.002, 0, 0, 0, 0])                   # Y still pushed: no
    assert not loop.let_go(obs(newest_force=(20.0, 10.0, 0)), two,
                           np.array([40.0, 10, 0, 0, 0, 0]))
    off = ForceFeedbackLoop(kin, LoopSettings(release_check=False), MODE_POSITION)
    assert not off.let_go(obs(newest_force=(0.0, 0, 0)), moving, planned)
    turning = ForceFeedbackLoop(kin, LoopSettings(), MODE_ORIENTATION)   # moments: as before
    assert not turning.let_go(obs(newest_force=(0, 0, 0), newest_reduced=(0,) * 5 + (0.5,)),
                              np.array([0, 0, 0, 0, 0, 0.004]), np.array([0] * 5 + [1.0]))


def test_a_held_push_with_noise_and_the_arms_acceleration_never_reads_as_let_go(kin):
    """20 000 samples of held pushes from 9 to 40 N with the sensor's noise (1/8 N) and the
    tool's inertia of either sign (the plan taken while the arm decelerated: reading above
    the hand; the newest sample while it accelerates: below): never "let go"; release
    blocks (the push's share of a 2-record block: 1/2) always are, from 34 N up. (Below
    ~8.5 N the inertia alone takes the reading into the deadband: the deadband test's
    limit, not the fall's.)"""
    rng = np.random.default_rng(16)
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION)
    mass, accel = 30.0 / 9.80665, 2.5
    for _ in range(20000):
        push = rng.uniform(9.0, 40.0)
        planned = push + mass * rng.uniform(0.0, accel) + rng.normal(0.0, 0.125 / math.sqrt(10))
        newest = push - mass * rng.uniform(0.0, accel) + rng.normal(0.0, 0.125)
        assert not loop.let_go(obs(newest_force=(newest, 0, 0)), np.array([1e-3, 0, 0, 0, 0, 0]),
                               np.array([planned, 0, 0, 0, 0, 0]))
    for push in np.linspace(34.0, 60.0, 27):
        block = push / 2 + rng.normal(0.0, 0.125 / math.sqrt(2))
        assert loop.let_go(obs(newest_force=(block, 0, 0)), np.array([1e-3, 0, 0, 0, 0, 0]),
                           np.array([push, 0, 0, 0, 0, 0]))


def test_the_plain_float_let_go_agrees_with_its_vector_form(kin):
    """force_let_go (per sample, plain floats) is the documented criterion: per moving axis
    inside the deadband, against the motion, or fallen from the planned error by more than
    let_go_drop; all moving axes gone and at least one moving."""
    rng = np.random.default_rng(7)
    for setpoint in ((0.0, 0.0, 0.0), (0.0, 0.0, -10.0)):
        loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION, setpoint_force=setpoint)
        band, drop = loop.settings.deadband_force, loop.let_go_drop()
        for _ in range(3000):
            force = rng.choice([0.0, 0.3, -0.3, 5.0, -12.0, 20.0], 3) + rng.normal(0, 1, 3)
            moving = rng.choice([0.0, 1e-3, -2e-3], 3)
            planned = None if rng.random() < 0.3 else rng.normal(0, 15, 3)
            e = force + np.array(setpoint)
            gone = (np.abs(e) <= band) | (e * moving < 0)
            if planned is not None:
                gone |= np.sign(planned) * (planned - e) > drop
            axes = moving != 0
            expected = bool(np.any(axes) and np.all(gone[axes]))
            full = np.concatenate([moving, np.zeros(3)])
            plan6 = None if planned is None else np.concatenate([planned, np.zeros(3)])
            assert loop.force_let_go(force.tolist(), full.tolist(),
                                     None if plan6 is None else plan6.tolist()) is expected
            assert loop.let_go(obs(newest_force=force), full, plan6) is expected


def test_the_admittance_law_stops_an_axis_the_operator_let_go(kin):
    loop = ForceFeedbackLoop(kin, LoopSettings(), MODE_POSITION, law=LAW_ADMITTANCE)
    inc = loop.step(obs(force=(20.0, 20.0, 0), newest_force=(0.1, 20.0, 0)))
    assert inc.target[0] == 0.0 and inc.target[1] > 0.0


def test_the_admittance_law_is_refused_in_orientation_mode(kin):
    with pytest.raises(LoopEnded) as ended:
        ForceFeedbackLoop(kin, LoopSettings(), MODE_ORIENTATION, law=LAW_ADMITTANCE)
    assert ended.value.reason == Reason.REJECTED


def test_the_admittance_law_acts_on_the_newest_sample_not_on_a_filling_window(kin):
    settings = LoopSettings()
    loop = ForceFeedbackLoop(kin, settings, MODE_POSITION, law=LAW_ADMITTANCE)
    # the push onset: one 20 N sample in a window of rest (mean 2 N)
    inc = loop.step(obs(force=(2.0, 0, 0), newest_force=(20.0, 0, 0)))
    speed = settings.admittance * (20.0 - settings.deadband_force)
    expected = step_for_speed(speed, settings.stream_accel, settings.blend_accuracy)
    np.testing.assert_allclose(inc.target[:3], [expected, 0, 0], atol=WIRE_LENGTH / 2)
    pi = ForceFeedbackLoop(kin, settings, MODE_POSITION)
    assert pi.step(obs(force=(2.0, 0, 0), newest_force=(20.0, 0, 0))).target[0] < 0.0004


def _verdict(check, *args):
    try:
        check(*args)
    except LoopEnded as ended:
        return ended.reason, ended.message
    return None


def test_the_sample_check_in_floats_gives_check_wrenchs_verdict_and_message(kin):
    """check_sample (every sample, plain floats) against check_wrench (numpy's dot): the
    same end and message for wrenches far from, near and exactly at the limits, NaN and
    infinity included (seeded)."""
    rng = np.random.default_rng(16)
    settings = LoopSettings(force_limit=150.0, moment_limit=20.0)
    loop = ForceFeedbackLoop(kin, settings, MODE_POSITION)
    cases = []
    for _ in range(4000):
        force, moment = rng.normal(size=3), rng.normal(size=3)
        # Far off, or within a few ulp of the limit (where the two sums can disagree).
        near = 1.0 + rng.integers(-4, 5, size=2) * 2.2e-16
        scale_f = 150.0 * rng.choice([0.5, near[0], 1.0 - 1e-12, 1.0 + 1e-12, 1.5])
        scale_m = 20.0 * rng.choice([0.5, near[1], 1.0 - 1e-12, 1.0 + 1e-12, 1.5])
        cases.append(np.concatenate([force / np.linalg.norm(force) * scale_f,
                                     moment / np.linalg.norm(moment) * scale_m]))
    cases += [np.array([150.0, 0, 0, 0, 0, 0]), np.array([0, 0, 0, 0, 20.0, 0]),
              np.array([math.nan, 0, 0, 0, 0, 0]), np.array([0, 0, 0, math.inf, 0, 0])]
    ends = 0
    for w in cases:
        expected = _verdict(loop.check_wrench, w[:3], w[3:])
        assert _verdict(loop.check_sample, w.tolist()) == expected, w.tolist()
        ends += expected is not None
    assert 1000 < ends < len(cases)     # both verdicts, both limits
