"""No packet leaves the PC with a target outside the joint limits or the reach.

Three layers, then the controller:

1. the bridge's pure layer: any Move goal (kind, target, current state; NaN, inf, huge
   values included) either raises LimitError or gives a packet whose target, decoded as the
   D71 decodes it, lies within the joint limits (Com 2, 3) or the reach (Com 1, 8);
2. the force-feedback loop's pure layer: any gains and clamps the parameter table accepts
   (clamp_steps off too), any measured wrench, set point and joints: an increment the loop
   returns keeps the joints inside the limits less the margin and the flange within reach,
   and then passes the bridge's check;
3. a process sample: random goals to the real bridge against the simulated D71; every motion
   packet on the wire log is checked against the joints the D71 reported just before;
4. the AS program checks again: ffcell.as under the interpreter refuses out-of-limit packets
   sent past the bridge (reply 2) and nothing moves.
"""

from __future__ import annotations

import math
import os
import random
import time

import numpy as np
import pytest
from fault_kit import report, wire_packets
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kawasaki_bridge import limits
from kawasaki_bridge import protocol as p
from kawasaki_bridge.errors import EncodeError, LimitError
from support import wait_until

CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")
EXAMPLES = 300 if CI else 2000
LO = np.array(limits.JOINT_MIN_DEG)
HI = np.array(limits.JOINT_MAX_DEG)
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                    suppress_health_check=list(HealthCheck))

wild = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                 st.floats(-10.0, 10.0), st.floats(-1e-3, 1e-3))
inside_deg = st.tuples(*[st.floats(lo, hi) for lo, hi in zip(LO, HI, strict=True)])


def within_joint_limits_deg(joints_deg) -> bool:
    return bool(np.all(np.asarray(joints_deg) >= LO) and np.all(np.asarray(joints_deg) <= HI))


def wire_joints_deg(counts) -> np.ndarray:
    return np.asarray(counts, dtype=float) * 0.01


# --- 1. the bridge's pure layer -------------------------------------------------------------
@SETTINGS
@given(st.sampled_from([1, 2, 3, 8, 0, 4, 9, 255]), st.lists(wild, min_size=6, max_size=6),
       inside_deg, st.floats(-0.9, 0.9), st.floats(-0.9, 0.9), st.floats(-0.3, 0.9),
       st.floats(0.05, 1.0))
def test_bridge_never_packs_a_target_outside_the_limits(kind, target, q_deg, x, y, z, reach):
    joints = tuple(math.radians(v) for v in q_deg)
    pose = (x, y, z, 0.0, math.pi, 0.0)
    try:
        values = limits.checked_target(kind, target, joints, pose, reach)
        packet = {1: p.MovePose, 2: p.MoveJoints, 3: p.MoveJointsRelative,
                  8: p.MoveFlangeRelative}[kind](id=1, values=values)
        raw = p.RawPacket.unpack(packet.pack())
    except (LimitError, EncodeError):
        return
    vec = np.asarray(raw.vec, dtype=float)
    if kind == 2:
        assert within_joint_limits_deg(wire_joints_deg(vec)), (target, raw)
    elif kind == 3:
        current = np.round(np.asarray(q_deg) * 100) * 0.01  # as the D71 reports them
        assert within_joint_limits_deg(current + wire_joints_deg(vec) + 0.0), (target, raw)
    elif kind == 1:
        assert np.linalg.norm(vec[:3] * 1e-4) <= reach + 1e-4 * math.sqrt(3) / 2 + 1e-12
    else:
        pos = np.array([x, y, z]) + vec[:3] * 1e-5
        assert np.linalg.norm(pos) <= reach + 1e-5, (target, raw)


# --- 2. the loop's pure layer ---------------------------------------------------------------
def _gains(draw, spec_name, n):
    from ff_control import params

    spec = params.SPECS[spec_name]
    return tuple(draw(st.floats(spec.low, spec.high)) for _ in range(n))


@st.composite
def loop_case(draw):
    from ff_control import params

    def rng(name):
        spec = params.SPECS[name]
        return draw(st.floats(spec.low, spec.high))

    values = {
        "kp_force": list(_gains(draw, "kp_force", 3)),
        "ki_force": list(_gains(draw, "ki_force", 3)),
        "kp_moment": list(_gains(draw, "kp_moment", 4)),
        "ki_moment": list(_gains(draw, "ki_moment", 4)),
        "clamp_steps": draw(st.booleans()),
        "max_step_linear": rng("max_step_linear"),
        "max_step_angular": rng("max_step_angular"),
        "step_limit_linear": rng("step_limit_linear"),
        "step_limit_angular": rng("step_limit_angular"),
        "deadband_force": rng("deadband_force"),
        "deadband_moment": rng("deadband_moment"),
    }
    # Joints anywhere inside the limits, often right at the margin (1 deg).
    edge = draw(st.booleans())
    q_deg = []
    for lo, hi in zip(LO, HI, strict=True):
        if edge and draw(st.booleans()):
            q_deg.append(draw(st.sampled_from([lo + 1.0, hi - 1.0, lo + 1.2, hi - 1.2])))
        else:
            q_deg.append(draw(st.floats(lo + 1.0, hi - 1.0)))
    force = [draw(st.floats(-199.0, 199.0)) / math.sqrt(3) for _ in range(3)]
    moment = [draw(st.floats(-19.0, 19.0)) / math.sqrt(3) for _ in range(3)]
    reduced = [draw(st.floats(-20.0, 20.0)) for _ in range(6)]
    mode = draw(st.sampled_from([0, 1]))
    cycles = draw(st.integers(1, 25))
    return values, np.radians(q_deg), np.array(force), np.array(moment), np.array(reduced), \
        mode, cycles


_KIN = {}


def kinematics():
    from ff_control.kinematics import Kinematics

    if "k" not in _KIN:
        _KIN["k"] = Kinematics()
    return _KIN["k"]


@SETTINGS
@given(loop_case())
def test_loop_increments_stay_inside_limits_and_reach(case):
    from ff_control import params
    from ff_control.errors import LoopEnded
    from ff_control.loop import KIND_FLANGE_RELATIVE, ForceFeedbackLoop, LoopSettings, Observation

    values, q, force, moment, reduced, mode, cycles = case
    config = params.validate(values)  # the table accepts it: the loop must be safe with it
    kin = kinematics()
    loop = ForceFeedbackLoop(kin, LoopSettings.from_config(config), mode)
    margin = kin.limit_margin
    for _ in range(cycles):  # the integral builds up over cycles
        obs = Observation(force, moment, reduced, q, 0.001, True, 0.1)
        try:
            inc = loop.step(obs)
        except LoopEnded:
            return
        if inc.is_zero:
            continue
        after = inc.joints_after
        assert np.all(after >= kin.lower + margin - 1e-9) and \
            np.all(after <= kin.upper - margin + 1e-9), np.degrees(after)
        assert np.linalg.norm(kin.forward(after).translation) <= kin.reach + 1e-9
        # ... and the bridge accepts what the node would send.
        pose = tuple(kin.forward(q).translation) + (0.0, 0.0, 0.0)
        limits.checked_target(inc.kind, inc.target.tolist(), tuple(q), pose)
        if inc.kind != KIND_FLANGE_RELATIVE:
            assert np.allclose(after, q + inc.target)
        q = after


# --- 3. the real bridge against the simulated D71 -------------------------------------------
@pytest.mark.integration
def test_process_sample_nothing_out_of_limits_on_the_wire(processes, rclpy_context, tmp_path):
    from bridge_probe import bridge_cell

    rng = random.Random(11)
    refused = sent = 0
    with bridge_cell(processes, rclpy_context, tmp_path, bridge_params={"reach": 0.9}) as c:
        probe, wire = c["probe"], c["wire_log"]
        home = np.array(probe.joints)
        for i in range(30):
            kind = rng.choice([1, 2, 3, 8])
            if kind == 2:
                target = [math.radians(rng.uniform(lo - 40, hi + 40)) for lo, hi in
                          zip(LO, HI, strict=True)]
            elif kind == 3:
                target = [math.radians(rng.choice([rng.uniform(-5, 5), rng.uniform(-400, 400)]))
                          for _ in range(6)]
            elif kind == 1:
                target = [rng.uniform(-1.2, 1.2), rng.uniform(-1.2, 1.2), rng.uniform(-0.5, 1.2),
                          0.0, math.pi, 0.0]
            else:
                target = [rng.choice([rng.uniform(-0.02, 0.02), rng.uniform(-1.5, 1.5)])
                          for _ in range(3)] + [0.0, 0.0, 0.0]
            result = probe.run_move(kind, target, timeout=10.0)
            if result.message.startswith("refused"):
                refused += 1
            else:
                sent += 1
            if i % 5 == 4:
                probe.run_move(2, home.tolist(), timeout=20.0)
        time.sleep(0.3)
    packets = wire_packets(wire)
    checked = 0
    last_joints = last_pose = None
    for pk in packets:
        if pk.direction == "TX" and pk.com == 21:
            last_joints = np.asarray(pk.vec, dtype=float) * 0.01
        elif pk.direction == "TX" and pk.com == 20:
            last_pose = np.asarray(pk.vec[:3], dtype=float) * 1e-4
        elif pk.direction == "RX" and pk.com in (1, 2, 3, 8):
            checked += 1
            vec = np.asarray(pk.vec, dtype=float)
            if pk.com == 2:
                assert within_joint_limits_deg(vec * 0.01), pk
            elif pk.com == 3:
                assert within_joint_limits_deg(last_joints + vec * 0.01), pk
            elif pk.com == 1:
                assert np.linalg.norm(vec[:3] * 1e-4) <= 0.9 + 1e-4, pk
            else:
                assert np.linalg.norm(last_pose + vec[:3] * 1e-5) <= 0.9 + 2e-4, pk
    assert refused > 5 and checked >= sent
    report("limits (process sample)", goals=30, refused_by_bridge=refused,
           motion_packets_checked=checked, outside_limits=0)


# --- 4. ffcell.as checks again --------------------------------------------------------------
@pytest.mark.integration
def test_ffcell_as_refuses_out_of_limit_packets_past_the_bridge():
    from test_ffcell_as import Client

    from sim_cell.as_d71 import ASD71
    from sim_cell.robot import SimRobot

    start = np.radians([0.0, 20.0, -70.0, 0.0, -90.0, 0.0])
    robot = SimRobot(start)
    d71 = ASD71(robot, port=0)
    d71.start()
    client = Client(d71.port)
    rng = random.Random(5)
    codes: list[int] = []
    try:
        assert wait_until(lambda: len(client.states) >= 4, 5.0)
        cases = []
        for _ in range(12):
            j = rng.randrange(6)
            q = [0, 2000, -7000, 0, -9000, 0]
            q[j] = int(rng.choice([LO[j] - rng.uniform(0.01, 50), HI[j] + rng.uniform(0.01, 50)])
                       * 100)
            cases.append(p.RawPacket(0, 2, 0, tuple(q)))
        for _ in range(4):
            d = [0] * 6
            d[rng.randrange(6)] = rng.choice([1, -1]) * 99999  # 999.99 deg
            cases.append(p.RawPacket(0, 3, 0, tuple(d)))
        for _ in range(4):
            cases.append(p.RawPacket(0, 1, 0, (rng.choice([10001, -10001, 12000]), 0, 3000,
                                               0, 18000, 0)))
        for _ in range(4):
            cases.append(p.RawPacket(0, 8, 0, (rng.choice([99999, -99999]), 99999, 0, 0, 0, 0)))
        for i, raw in enumerate(cases, start=1):
            codes.append(client.command(p.RawPacket(i, raw.com, 0, raw.vec), timeout=5.0))
        time.sleep(0.3)
        assert np.allclose(robot.joints(), start), "the robot moved"
        # A valid move still works (the program did not stop).
        ok = client.command(p.RawPacket(len(cases) + 1, 3, 0, (0, 0, 0, 0, 0, 100)))
        assert ok == 0 and client.completed(len(cases) + 1)
    finally:
        client.close()
        d71.stop()
    assert codes == [p.Reply.OUT_OF_LIMITS] * len(codes), codes
    assert not d71.errors, d71.errors
    report("limits (ffcell.as past the bridge)", packets=len(codes), refused_with_reply_2=
           codes.count(p.Reply.OUT_OF_LIMITS), moved=0)


