"""D71 emulator over a raw socket: replies, limits, bad input, one client, watchdog, loop."""

from __future__ import annotations

import contextlib
import math
import os
import socket
import threading
import time

import numpy as np
import pytest

from kawasaki_bridge import protocol as p
from sim_cell import d71_motion, d71_server
from sim_cell.d71_config import D71Config, validate_parameters
from sim_cell.d71_server import D71Emulator
from sim_cell.errors import SimCellError
from sim_cell.robot import SimRobot
from support import assert_at_fifo_or_refused, wait_until

HOME = np.radians([0.0, 20.0, -70.0, 0.0, -90.0, 0.0])


class Peer:
    """A raw TCP peer of the emulator (the bridge's side, without the bridge)."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        self.buf = p.StreamBuffer()
        self.packets: list[p.Packet] = []

    def send(self, data: bytes) -> None:
        self.sock.sendall(data)

    def pump(self, duration: float, heartbeat: bool = True) -> None:
        end = time.monotonic() + duration
        next_beat = 0.0
        while time.monotonic() < end:
            if heartbeat and time.monotonic() >= next_beat:
                self.sock.sendall(p.Heartbeat().pack())
                next_beat = time.monotonic() + 0.05
            self.sock.settimeout(0.02)
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            if not data:
                raise ConnectionError("closed by the emulator")
            self.buf.append(data)
            self.packets += [p.decode(r) for r in self.buf.packets()]

    def reply(self, cmd_id: int, timeout: float = 2.0) -> int:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            for pk in self.packets:
                if isinstance(pk, p.CommandReply) and pk.id == cmd_id:
                    return pk.code
            self.pump(0.02)
        raise AssertionError(f"no reply to {cmd_id}")

    def joints(self) -> np.ndarray:
        js = [pk for pk in self.packets if isinstance(pk, p.JointState)]
        return np.array(js[-1].values)

    def completed(self) -> int:
        js = [pk for pk in self.packets if isinstance(pk, p.JointState)]
        return js[-1].id

    def closed(self, timeout: float = 2.0) -> bool:
        try:
            self.pump(timeout, heartbeat=False)
        except (ConnectionError, OSError):
            return True
        return False

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def emulator():
    robot = SimRobot(HOME)
    emu = D71Emulator(robot, port=0, config=D71Config(state_rate=100.0))
    emu.start()
    yield emu
    emu.stop()


@pytest.fixture
def peer(emulator):
    peer = Peer(emulator.port)
    peer.pump(0.1)
    yield peer
    peer.close()


def run(peer: Peer, packet: p.Packet, timeout: float = 5.0) -> int:
    peer.packets = [pk for pk in peer.packets  # an earlier reply to the same ID is not this one
                    if not (isinstance(pk, p.CommandReply) and pk.id == packet.id)]
    peer.send(packet.pack())
    code = peer.reply(packet.id)
    if code == 0 and packet.COM in p.MOTION_COMS:
        end = time.monotonic() + timeout
        while not p.id_reached(peer.completed(), packet.id):
            assert time.monotonic() < end, "motion did not complete"
            peer.pump(0.02)
    return code


def test_state_packets_report_joints_pose_and_power(peer, emulator):
    np.testing.assert_allclose(peer.joints(), HOME, atol=1e-4)
    pose = [pk for pk in peer.packets if isinstance(pk, p.PoseState)][-1]
    np.testing.assert_allclose(pose.values[:3], emulator.robot.controller_pose()[1], atol=1e-4)
    assert pose.status & p.Status.MOTOR_POWER
    assert pose.id == 0


def test_each_motion_command_completes_and_reports_its_id(peer, emulator):
    target = HOME + np.radians([5, 5, -5, 5, 5, 5])
    assert run(peer, p.MoveJoints(1, tuple(target))) == p.Reply.OK
    np.testing.assert_allclose(peer.joints(), target, atol=2e-4)
    assert run(peer, p.MoveJointsRelative(2, (0, 0, 0, 0, 0, math.radians(-3)))) == 0
    assert peer.joints()[5] == pytest.approx(target[5] - math.radians(3), abs=2e-4)
    _, pos = emulator.robot.controller_pose()
    assert run(peer, p.MoveFlangeRelative(3, (0.01, 0.0, -0.005, 0, 0, 0))) == 0
    np.testing.assert_allclose(emulator.robot.controller_pose()[1], pos + [0.01, 0, -0.005],
                               atol=1e-5)
    x = emulator.robot.controller_xyzoat()
    assert run(peer, p.MovePose(4, tuple(x + [0.0, 0.02, 0.0, 0, 0, 0]))) == 0
    np.testing.assert_allclose(emulator.robot.controller_xyzoat()[:3], x[:3] + [0, 0.02, 0],
                               atol=1e-4)
    assert peer.completed() == 4


@pytest.mark.parametrize("packet", [
    p.MoveJoints(7, tuple(HOME + np.radians([161, 0, 0, 0, 0, 0]))),
    p.MoveJointsRelative(7, (0, math.radians(200), 0, 0, 0, 0)),
    p.MovePose(7, (0.9, 0.5, 0.3, 0, math.pi, 0)),
    p.MoveFlangeRelative(7, (0.0, 0.5, 0.0, 0, 0, 0)),
    p.Speed(7, 0, 100, 100, 1000),
    p.Speed(7, 100, 100, 101, 1000),
    p.Speed(7, 100, 100, 100, 9000),
    p.Gains(7, 3, (0.0,) * 6),
    p.Loop(7, 5),
])
def test_out_of_limits_is_refused_without_motion(peer, emulator, packet):
    assert run(peer, packet) == p.Reply.OUT_OF_LIMITS
    peer.pump(0.1)
    np.testing.assert_allclose(peer.joints(), HOME, atol=1e-4)
    assert emulator.connected()


def test_negative_gains_and_bad_ids_are_refused(peer):
    peer.send(p.RawPacket(8, 6, 0, (-1, 0, 0, 0, 0, 0)).pack())
    assert peer.reply(8) == p.Reply.OUT_OF_LIMITS
    peer.send(p.RawPacket(-5, 2, 0, (0,) * 6).pack())
    assert peer.reply(-5) == p.Reply.OUT_OF_LIMITS
    np.testing.assert_allclose(peer.joints(), HOME, atol=1e-4)


@pytest.mark.parametrize("com", [10, 19, 20, 21, 22, 99, 999999, -1])
def test_unknown_commands_get_reply_1(peer, com):
    peer.send(p.RawPacket(9, com, 0, (1000,) * 6).pack())
    assert peer.reply(9) == p.Reply.UNKNOWN_COMMAND
    peer.pump(0.05)
    np.testing.assert_allclose(peer.joints(), HOME, atol=1e-4)


@pytest.mark.parametrize("garbage", [
    b"000001 000002 00000a " + b"000000 " * 6,  # non-digit frame
    b"000001 000002 000000 00000001 " + b"000000 " * 5,  # wrong width
    b"000001 000002 000000 +00001 " + b"000000 " * 5,
    b"\x00" * 63,
    b"GET / HTTP/1.1\r\nHost: x\r\n\r\n" + b" " * 36,
])
def test_undecodable_packets_close_the_link_with_no_motion(emulator, garbage):
    peer = Peer(emulator.port)
    peer.pump(0.1)
    peer.send(garbage)
    assert peer.closed()
    peer.close()
    assert emulator.protocol_errors == 1
    np.testing.assert_allclose(emulator.robot.joints(), HOME, atol=1e-9)
    again = Peer(emulator.port)  # the emulator keeps accepting
    again.pump(0.1)
    assert run(again, p.MoveJointsRelative(1, (math.radians(1),) + (0.0,) * 5)) == 0
    again.close()


def test_truncated_packet_then_close_moves_nothing(emulator):
    peer = Peer(emulator.port)
    peer.pump(0.1)
    peer.send(p.MoveJoints(1, tuple(HOME + 0.1)).pack()[:40])
    peer.close()
    time.sleep(0.3)
    assert not emulator.connected()
    np.testing.assert_allclose(emulator.robot.joints(), HOME, atol=1e-9)
    assert emulator.last_completed_id == 0
    again = Peer(emulator.port)
    again.pump(0.1)
    assert again.completed() == 0
    again.close()


def test_second_client_is_closed_first_keeps_working(emulator, peer):
    other = Peer(emulator.port)
    assert other.closed()
    other.close()
    assert emulator.refused_clients == 1
    assert run(peer, p.MoveJointsRelative(1, (math.radians(1),) + (0.0,) * 5)) == 0


def test_allowed_client_restricts_the_address(emulator):
    emulator.configure(allowed_client="127.0.0.2")
    peer = Peer(emulator.port)
    assert peer.closed()
    peer.close()
    emulator.configure(allowed_client="127.0.0.1")
    peer = Peer(emulator.port)
    peer.pump(0.1)
    assert emulator.connected()
    peer.close()


def test_flood_of_motion_commands_gets_busy_replies(peer, emulator):
    far = tuple(HOME + np.radians([100, 0, 0, 0, 0, 0]))
    data = b"".join(p.MoveJoints(i, far).pack() for i in range(1, 201))
    peer.send(data)
    codes = [peer.reply(i) for i in range(1, 201)]
    assert codes[0] == p.Reply.OK
    assert set(codes[1:]) == {p.Reply.BUSY}
    assert run(peer, p.Hold(300)) == p.Reply.OK
    assert emulator.connected()


def test_hold_stops_motion_and_the_command_never_completes(peer, emulator):
    peer.send(p.MoveJoints(1, tuple(HOME + np.radians([100, 0, 0, 0, 0, 0]))).pack())
    assert peer.reply(1) == 0
    peer.pump(0.1)
    assert run(peer, p.Hold(2)) == 0
    held = emulator.robot.joints()
    peer.pump(0.3)
    np.testing.assert_allclose(peer.joints(), held, atol=2e-4)
    assert 0 < held[0] < HOME[0] + math.radians(100)
    assert peer.completed() == 0


def test_watchdog_holds_and_ends_the_connection(peer, emulator):
    peer.send(p.MoveJoints(1, tuple(HOME + np.radians([100, 0, 0, 0, 0, 0]))).pack())
    assert peer.reply(1) == 0
    assert peer.closed(2.0), "the watchdog did not end the connection"  # no heartbeats
    assert not emulator.robot.moving()
    stopped = [pk for pk in peer.packets if isinstance(pk, p.JointState)]
    assert [pk for pk in stopped if pk.status & p.Status.MOVING], "the move had started"
    assert peer.completed() == 0
    assert wait_until(lambda: not emulator.connected(), 1.0)
    held = emulator.robot.joints()
    again = Peer(emulator.port)  # accepted again, as a new connection
    again.pump(0.3)
    np.testing.assert_allclose(again.joints(), held, atol=2e-4)
    assert again.completed() == 0
    again.close()


def test_a_stale_id_is_refused_with_5_and_not_executed(peer, emulator):
    step = (math.radians(1),) + (0.0,) * 5
    assert run(peer, p.MoveJointsRelative(500, step)) == p.Reply.OK
    q = emulator.robot.joints()
    for stale in (500, 499, 1, 500 + p.ID_MAX // 2 + 1):  # same, older, half a circle on
        assert run(peer, p.MoveJointsRelative(stale, step)) == p.Reply.STALE, stale
        assert run(peer, p.Hold(stale)) == p.Reply.STALE, stale
    peer.pump(0.1)
    np.testing.assert_allclose(emulator.robot.joints(), q, atol=1e-9)
    assert peer.completed() == 500
    assert run(peer, p.MoveJointsRelative(501, step)) == p.Reply.OK  # newer: taken


def test_ids_are_newer_across_the_wrap_and_fresh_on_a_new_connection(peer, emulator):
    step = (math.radians(0.5),) + (0.0,) * 5
    assert run(peer, p.Speed(p.ID_MAX - 1)) == p.Reply.OK
    assert run(peer, p.MoveJointsRelative(p.ID_MAX, step)) == p.Reply.OK
    assert run(peer, p.MoveJointsRelative(1, step)) == p.Reply.OK  # 99999 -> 1
    assert run(peer, p.MoveJointsRelative(p.ID_MAX, step)) == p.Reply.STALE
    peer.close()
    assert wait_until(lambda: not emulator.connected(), 2.0)
    again = Peer(emulator.port)
    again.pump(0.1)
    assert again.completed() == 0  # nothing completed on this connection yet
    assert run(again, p.MoveJointsRelative(7, step)) == p.Reply.OK  # no last ID yet
    assert again.completed() == 7
    again.close()


def test_stall_keeps_bytes_in_the_kernel_and_takes_them_when_short(peer, emulator):
    emulator.set_fault("stall", True)
    peer.send(p.MoveJointsRelative(1, (math.radians(1),) + (0.0,) * 5).pack())
    peer.pump(0.2)  # heartbeats too: all wait in the kernel
    assert not [r for r in emulator.received if r.com != 0]
    emulator.set_fault("stall", False)  # shorter than the watchdog: taken in order
    assert peer.reply(1) == p.Reply.OK
    assert emulator.connected()


def test_stall_beyond_the_watchdog_ends_the_connection_unread(peer, emulator):
    emulator.set_fault("stall", True)
    n = len(emulator.received)
    peer.send(p.MoveJointsRelative(1, (math.radians(5),) + (0.0,) * 5).pack())
    with contextlib.suppress(ConnectionError, OSError):  # reset by the watchdog's close
        peer.pump(1.0)
    assert wait_until(lambda: not emulator.connected(), 1.0)
    emulator.set_fault("stall", False)
    time.sleep(0.2)
    assert not [r for r in list(emulator.received)[n:] if r.com != 0]
    np.testing.assert_allclose(emulator.robot.joints(), HOME, atol=1e-9)


def test_motion_error_after_ok_latches_bit_8_and_never_completes(peer, emulator):
    emulator.set_fault("motion_error", True)
    peer.send(p.MoveJoints(1, tuple(HOME + np.radians([30, 0, 0, 0, 0, 0]))).pack())
    assert peer.reply(1) == p.Reply.OK
    peer.pump(0.5)
    states = [pk for pk in peer.packets if isinstance(pk, p.JointState)]
    assert states[-1].status & p.Status.ERROR_LATCHED
    assert not emulator.robot.moving() and peer.completed() == 0
    assert run(peer, p.MoveJointsRelative(2, (math.radians(1),) + (0.0,) * 5)) == 0
    peer.pump(0.1)
    assert not [pk for pk in peer.packets if isinstance(pk, p.JointState)][-1].status & \
        p.Status.ERROR_LATCHED  # a command taken clears it


def test_controller_side_position_loop_follows_the_force(peer, emulator):
    assert run(peer, p.Gains(1, p.GainKind.P, (1e-4, 1e-4, 1e-4, 0, 0, 0))) == 0
    assert run(peer, p.Gains(2, p.GainKind.I, (0.0,) * 6)) == 0
    z0 = emulator.robot.controller_pose()[1][2]
    assert run(peer, p.Loop(3, p.LoopMode.POSITION)) == 0
    for i in range(30):
        peer.send(p.ControllerWrench(10 + i, (0.0, 0.0, 10.0, 0, 0, 0)).pack())
        peer.pump(0.02)
    assert emulator.robot.status_bits() & p.Status.POSITION_LOOP
    assert emulator.robot.controller_pose()[1][2] > z0 + 0.005  # 1 mm per cycle upward
    # Motion commands are busy while the loop runs.
    peer.send(p.MoveJoints(50, tuple(HOME)).pack())
    assert peer.reply(50) == p.Reply.BUSY
    assert run(peer, p.Loop(51, p.LoopMode.STOP)) == 0
    assert not emulator.robot.status_bits() & p.Status.POSITION_LOOP


def test_controller_side_orientation_loop_turns_the_wrist(peer, emulator):
    assert run(peer, p.Gains(1, p.GainKind.P, (0, 0, 0, 0.01, 0.01, 0.01))) == 0
    assert run(peer, p.Loop(2, p.LoopMode.ORIENTATION)) == 0
    q0 = emulator.robot.joints()
    for i in range(20):
        peer.send(p.ControllerWrench(10 + i, (0, 0, 0, 0.0, 0.0, 1.0)).pack())
        peer.pump(0.02)
    dq = emulator.robot.joints() - q0
    assert np.allclose(dq[:2], 0.0) and np.max(np.abs(dq[2:])) > math.radians(1.0)
    assert run(peer, p.Loop(40, p.LoopMode.STOP)) == 0


def test_faults_and_latency(peer, emulator):
    emulator.set_fault("reply_code", 3)
    assert run(peer, p.MoveJointsRelative(1, (0.01,) + (0.0,) * 5)) == p.Reply.MOTION_ERROR
    emulator.set_fault("reply_code", -1)
    emulator.configure(command_latency=0.2)
    t0 = time.monotonic()
    assert run(peer, p.MoveJointsRelative(2, (0.01,) + (0.0,) * 5)) == 0
    assert time.monotonic() - t0 >= 0.2
    emulator.set_fault("drop_state", True)
    peer.pump(0.05)  # what was on its way already
    n = len(peer.packets)
    peer.pump(0.2)
    assert not any(isinstance(pk, (p.JointState, p.PoseState)) for pk in peer.packets[n:])
    emulator.set_fault("drop_state", False)
    with pytest.raises(SimCellError, match="unknown fault"):
        emulator.set_fault("nope", 1)
    with pytest.raises(SimCellError, match="state_rate = 0.0 outside"):
        emulator.configure(state_rate=0.0)


def test_wire_log_records_every_packet(tmp_path):
    log = tmp_path / "wire.log"
    emu = D71Emulator(SimRobot(HOME), port=0, config=D71Config(wire_log=str(log)))
    emu.start()
    try:
        peer = Peer(emu.port)
        peer.pump(0.1)
        run(peer, p.MoveJointsRelative(1, (0.01,) + (0.0,) * 5))
        peer.close()
        time.sleep(0.1)
    finally:
        emu.stop()
    lines = log.read_text().splitlines()
    rx = [ln for ln in lines if " RX " in ln and " 000001 000003 " in ln]
    tx = [ln for ln in lines if " TX " in ln and "000022" in ln]
    assert rx and tx
    # A state pair carries the time its joints were read (before its write): lines are in
    # order but for a state line written after a line stamped later than it.
    state = [" 000020 " in ln or " 000021 " in ln for ln in lines]
    stamps = [float(ln.split()[0]) for ln in lines]
    others = [t for t, st in zip(stamps, state, strict=True) if not st]
    states = [t for t, st in zip(stamps, state, strict=True) if st]
    assert others == sorted(others) and states == sorted(states) and len(states) > 4
    assert all(stamps[k] <= max(stamps[k + 1:]) for k in range(len(stamps) - 1) if state[k])
    assert abs(stamps[-1] - time.monotonic()) < 5.0


def test_a_state_line_carries_the_time_the_controller_read_the_joints(tmp_path):
    log = tmp_path / "wire.log"
    emu = D71Emulator(SimRobot(HOME), port=0, config=D71Config(wire_log=str(log)))
    step = emu.controller.step
    marked = []

    def step_read_earlier(now):         # as if the joints had been read 0.25 s before
        out = step(now)
        if out.state_at is not None:
            out.state_at -= 0.25
            marked.append(out.state_at)
        return out

    emu.controller.step = step_read_earlier
    emu.start()
    try:
        peer = Peer(emu.port)
        peer.pump(0.2)
        peer.close()
        time.sleep(0.1)
    finally:
        emu.stop()
    states = [float(ln.split()[0]) for ln in log.read_text().splitlines()
              if " TX " in ln and " 000020 " in ln]
    assert len(states) > 4
    assert set(states) <= {float(f"{t:.6f}") for t in marked}


def test_parameter_validation_names_value_and_limit():
    validate_parameters({"initial_joints_deg": [0, 20, -70, 0, -90, 0]})
    with pytest.raises(SimCellError, match="joint_2 = 150.00 deg"):
        validate_parameters({"initial_joints_deg": [0, 150, 0, 0, 0, 0]})
    with pytest.raises(SimCellError, match="d71_port = 70000 outside"):
        validate_parameters({"d71_port": 70000})
    with pytest.raises(SimCellError, match="loopback"):
        validate_parameters({"host": "0.0.0.0"})


def test_a_long_path_is_checked_while_states_flow_and_heartbeats_are_read(peer, emulator,
                                                                         monkeypatch):
    # Planning a 0.93 m linear path (400 inverse kinematics solutions) takes 0.2-0.6 s: the
    # check runs in a task of its own, so the state pairs go on meanwhile and the watchdog
    # keeps seeing the heartbeats (it ended the link when the check blocked both). The
    # check is made to last 0.3 s more, so that the state pairs it must not stop are many
    # whatever this machine's speed (a fast plan alone let only 2 through before the reply).
    plan = d71_motion.plan

    def slow_plan(*args):
        time.sleep(0.3)
        return plan(*args)

    monkeypatch.setattr(d71_motion, "plan", slow_plan)
    far = p.MoveFlangeRelative(7, (0.0003, -0.3487, -0.8614, 0.0, 0.0, 0.0))
    peer.packets.clear()
    peer.send(far.pack())
    assert peer.reply(7) == p.Reply.OK
    until_reply = peer.packets[:next(i for i, pk in enumerate(peer.packets)
                                     if isinstance(pk, p.CommandReply) and pk.id == 7)]
    assert sum(isinstance(pk, p.JointState) for pk in until_reply) >= 3
    assert run(peer, p.Hold(8)) == p.Reply.OK
    peer.pump(0.7)  # beyond the watchdog: the link stays up
    assert emulator.connected() and emulator.last_completed_id == 0


def test_a_packet_is_logged_with_the_kernels_arrival_at_the_socket_not_its_read_time(tmp_path):
    """The KA line after a packet's RX line is its segment's arrival as the kernel stamped
    it (SO_TIMESTAMPNS): inside the peer's send, not when the receive task read it, which
    here is held off 0.1 s by the stall fault (the bytes wait in the kernel)."""
    log = tmp_path / "wire.log"
    emu = D71Emulator(SimRobot(HOME), port=0, config=D71Config(wire_log=str(log)))
    emu.start()
    try:
        peer = Peer(emu.port)
        # As the bridge's client: no Nagle delay holding the packet in the peer's kernel.
        peer.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        peer.pump(0.1)
        emu.set_fault("stall", True)
        time.sleep(0.05)                    # the receive task is in its stall wait now
        packet = p.MoveJointsRelative(7, (0.01,) + (0.0,) * 5)
        before = time.monotonic()
        peer.send(packet.pack())
        after = time.monotonic()
        time.sleep(0.1)
        released = time.monotonic()
        emu.set_fault("stall", False)
        # Nothing more sent until it is read: a later segment queued behind it may be
        # merged into its own by the kernel, which then keeps the later stamp (below).
        assert wait_until(lambda: " 000007 000003 " in log.read_text(), 5.0)
        assert peer.reply(7) == 0
        # Held off again with a heartbeat right behind the packet: the stamp may be the
        # heartbeat's, and the KA line says so with the bytes queued behind the packet.
        emu.set_fault("stall", True)
        time.sleep(0.05)
        peer.send(p.MoveJointsRelative(8, (0.01,) + (0.0,) * 5).pack())
        peer.send(p.Heartbeat().pack())
        emu.set_fault("stall", False)
        assert peer.reply(8) == 0
        peer.close()
    finally:
        emu.stop()
    lines = [ln.split() for ln in log.read_text().splitlines()]

    def ka_of(cmd_id: str) -> tuple[list[str], list[str]]:
        at = next(i for i, ln in enumerate(lines) if ln[1] == "RX" and ln[2:4] == [cmd_id,
                                                                                   "000003"])
        return lines[at], lines[at + 1]

    rx, ka = ka_of("000007")
    assert ka[1] == "KA" and ka[3:5] == ["000007", "000003"] and ka[5] == "0"
    arrival, read = float(ka[2]), float(rx[0])
    # The clocks' offset is read again per packet: a few µs of slack, 1 ms allowed.
    assert before - 1e-3 <= arrival <= after + 1e-3
    assert read >= released > after
    _, ka = ka_of("000008")
    assert ka[1] == "KA" and int(ka[5]) >= p.PACKET_SIZE     # the heartbeat (and more)


def test_a_command_taken_at_its_pc_scan_is_checked_then_not_at_the_check_tasks_poll(
        monkeypatch):
    """With a PC scan (d71_conservative: 16 ms) a motion command waits for the scan, and the
    tick task takes it then: the check task, woken at the packet's read when there was no
    command to check yet, must be woken again, not left until its poll or the next packet
    read (a heartbeat: the reply and a queued move's blend came ~50 ms late). The poll is
    made 30 s and the peer sends nothing while it waits (the watchdog is 10 s), so a missed
    wake-up shows as a missing reply."""
    monkeypatch.setattr(d71_server, "CHECK_POLL", 30.0)
    emu = D71Emulator(SimRobot(HOME), port=0,
                      config=D71Config(state_rate=50.0, scan_period=0.016, watchdog=10.0))
    emu.start()
    try:
        peer = Peer(emu.port)
        peer.pump(0.1, heartbeat=False)
        for cmd_id in (7, 8, 9):
            peer.send(p.MoveJointsRelative(cmd_id, (0.005,) + (0.0,) * 5).pack())
            end = time.monotonic() + 5.0
            while not any(isinstance(pk, p.CommandReply) and pk.id == cmd_id
                          for pk in peer.packets):
                assert time.monotonic() < end, f"no reply to {cmd_id}: not checked"
                peer.pump(0.02, heartbeat=False)
            assert peer.reply(cmd_id) == p.Reply.OK
        peer.close()
    finally:
        emu.stop()


def _recv_thread_ids() -> list[int]:
    return [t.native_id for t in threading.enumerate() if t.name == "d71-recv" and t.is_alive()]


@pytest.mark.parametrize("priority", [0, 3])
def test_the_receive_task_runs_at_its_fifo_priority_or_says_why_not(priority):
    """d71_recv_priority: the thread that reads the client's socket (a real D71 reads it on
    its own CPU) runs at SCHED_FIFO, read back from the kernel by its thread id; the
    emulator's other threads and the caller's keep normal scheduling."""
    emu = D71Emulator(SimRobot(HOME), port=0, config=D71Config(state_rate=100.0),
                      recv_priority=priority)
    assert emu.recv_scheduling == "not started"
    emu.start()
    peer = None
    try:
        peer = Peer(emu.port)
        peer.pump(0.1)
        wait_until(lambda: emu.recv_scheduling != "not started" and _recv_thread_ids(), 2.0)
        (tid,) = _recv_thread_ids()
        got = emu.recv_scheduling
        if priority == 0:
            assert got == "normal"
            assert os.sched_getscheduler(tid) == os.SCHED_OTHER
        else:
            assert_at_fifo_or_refused(tid, got, 3)
        for t in emu._threads:      # accept, tick and check tasks: normal
            assert os.sched_getscheduler(t.native_id) == os.SCHED_OTHER
        assert os.sched_getscheduler(0) == os.SCHED_OTHER
        target = HOME + np.radians([2, 0, 0, 0, 0, 0])
        assert run(peer, p.MoveJoints(1, tuple(target))) == p.Reply.OK   # it still serves
    finally:
        if peer is not None:
            peer.close()
        emu.stop()


def test_a_receive_priority_for_the_as_backend_is_refused():
    from sim_cell.d71_backend import make_d71

    with pytest.raises(SimCellError, match="d71_recv_priority = 5 is for the python backend"):
        make_d71("as", SimRobot(HOME), "127.0.0.1", 0, D71Config(), recv_priority=5)
