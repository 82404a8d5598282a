"""The shipped ffcell.as: syntax check, a broken copy is caught, and the program itself
serves the D71 wire protocol under the AS interpreter (sim_cell.as_d71)."""

import contextlib
import math
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from kawasaki_bridge import protocol as p
from kawasaki_bridge.errors import ProtocolError
from sim_cell.as_d71 import ASD71, default_program
from sim_cell.as_lang import ASError, check
from sim_cell.d71_config import D71Config
from sim_cell.robot import SimRobot
from support import wait_until

FFCELL = default_program()
START_DEG = [0.0, 20.0, -70.0, 0.0, -90.0, 0.0]


def test_shipped_program_passes_the_syntax_check():
    module = check(FFCELL)
    assert {"ffcell", "ff.recv", "ff.state", "ff.exec", "ff.decode"} <= set(module.programs)


@pytest.mark.parametrize("old, new, message", [
    ("    CALL ff.unrun\n    IF cmd.pend THEN", "    CALL ff.unrun\n    IF cmd.pend",
     "IF needs THEN"),
    ("      CALL ff.exec\n", "      CALL ff.execute\n", "not defined in this file"),
    ("  .id = cmd.id\n", "  .id = = cmd.id\n", "unexpected '='"),
    ("      IF .ret < 0 THEN\n        IF .ret <> e.tout THEN",
     "      IF .ret < 0 THEN\n        IF .ret = e.tout THEN", "compare with '=='"),
    # E-series forms a D71 refuses (the d71 profile, default of check and of the AS backend)
    ("    ELSE\n      IF cmd.run THEN\n        CALL ff.settle",
     "    ELSEIF cmd.run THEN\n      IF TRUE THEN\n        CALL ff.settle",
     "ELSEIF is not accepted by the d71 profile"),
    ("$rx.in[1], .n, .tout\n", "$rx.in[1], .n, .tout, 255\n", "TCP_RECV with 6 arguments"),
    ("  TWAIT st.period\n", "  TCP_ACCEPT .s, tcp.port, 0.5\n", "takes whole seconds"),
    ("  TWAIT st.period\n", "  TWAIT st.period\n  TWIAT 1\n", "unknown statement"),
    ("  rx.time = TIMER(2)\n.END", "  rx.time = TIMER(2)\n", "missing .END"),
    ("  wd.trip = FALSE\n", "  watchdog.tripped.now = FALSE\n", "at most 15"),
])
def test_a_broken_copy_is_caught_with_file_and_line(tmp_path: Path, old, new, message):
    text = FFCELL.read_text()
    assert old in text, f"the test's anchor {old!r} is gone from ffcell.as"
    broken = tmp_path / "broken.as"
    broken.write_text(text.replace(old, new, 1))
    with pytest.raises(ASError) as info:
        check(broken)
    err = info.value
    assert message in str(err)
    assert err.file == "broken.as" and err.line > 0
    assert str(err).startswith(f"broken.as:{err.line}:")


# --- the program on the wire ----------------------------------------------------------
class Client:
    """A raw PC end of the wire: sends packets, collects states and replies."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=2)
        self.buf = p.StreamBuffer()
        self.states: list[p.RawPacket] = []
        self.replies: dict[int, int] = {}
        self.closed = threading.Event()
        self.protocol_error = threading.Event()  # the D71 sent something undecodable
        self.heartbeat = True
        self._stop = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        threading.Thread(target=self._beat, daemon=True).start()

    def _read(self) -> None:
        self.sock.settimeout(0.2)
        try:
            while not self._stop.is_set():
                try:
                    data = self.sock.recv(4096)
                except TimeoutError:
                    continue
                except OSError:
                    break
                if not data:
                    break
                self.buf.append(data)
                for raw in self.buf.packets():
                    if raw.com == 22:
                        self.replies[raw.id] = raw.param
                    else:
                        self.states.append(raw)
        except ProtocolError:
            self.protocol_error.set()
        finally:
            self.closed.set()

    def _beat(self) -> None:
        while not self._stop.is_set():
            if self.heartbeat and not self.closed.is_set():
                self.send(p.RawPacket(0, 0))
            time.sleep(0.05)

    def send(self, raw: p.RawPacket | bytes) -> None:
        with contextlib.suppress(OSError):
            self.sock.sendall(raw if isinstance(raw, bytes) else raw.pack())

    def command(self, raw: p.RawPacket, timeout: float = 3.0) -> int:
        self.send(raw)
        assert wait_until(lambda: raw.id in self.replies, timeout), f"no reply to {raw}"
        return self.replies[raw.id]

    def completed(self, cmd_id: int, timeout: float = 10.0) -> bool:
        return wait_until(lambda: any(s.id == cmd_id for s in self.states[-4:]), timeout)

    def last(self, com: int) -> p.RawPacket:
        return next(s for s in reversed(self.states) if s.com == com)

    def close(self) -> None:
        self._stop.set()
        self.sock.close()


def connect(port: int, timeout: float) -> Client:
    """Connect as the bridge does after a lost link: retry until the D71 listens again."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return Client(port)
        except OSError:  # refused (not listening yet) or reset (closing the last one)
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)


@pytest.fixture
def cell():
    robot = SimRobot(np.radians(START_DEG))
    d71 = ASD71(robot, port=0)
    d71.start()
    client = Client(d71.port)
    assert wait_until(lambda: len(client.states) >= 4, 3.0), "no state packets"
    yield robot, d71, client
    client.close()
    d71.stop()
    assert not d71.errors, d71.errors


def deg(values) -> tuple[int, ...]:
    return tuple(int(round(v * 100)) for v in values)


def test_state_packets_report_joints_pose_and_power(cell):
    robot, d71, client = cell
    joint = client.last(21)
    assert joint.param & 16  # motor power
    assert np.allclose(np.array(joint.vec) / 100.0, START_DEG, atol=0.01)
    pose = client.last(20)
    xyzoat = robot.controller_xyzoat()
    assert np.allclose(np.array(pose.vec[:3]) * 1e-4, xyzoat[:3], atol=2e-4)
    assert d71.connected()


def test_heartbeat_gets_no_reply(cell):
    _, _, client = cell
    time.sleep(0.3)
    assert client.replies == {}


def test_each_move_kind_replies_ok_and_completes(cell):
    robot, _, client = cell
    target = [10.0, 25.0, -60.0, 5.0, -80.0, 15.0]
    assert client.command(p.RawPacket(1, 2, 0, deg(target))) == 0
    assert client.completed(1)
    assert np.allclose(np.degrees(robot.joints()), target, atol=0.01)

    assert client.command(p.RawPacket(2, 3, 0, deg([-5, 0, 0, 0, 0, 5]))) == 0
    assert client.completed(2)
    assert np.allclose(np.degrees(robot.joints()), [5, 25, -60, 5, -80, 20], atol=0.01)

    x, y, z, o, a, t = robot.controller_xyzoat()
    goal = [x * 1e4, y * 1e4, (z - 0.02) * 1e4] + [round(math.degrees(v) * 100)
                                                   for v in (o, a, t)]
    assert client.command(p.RawPacket(3, 1, 0, tuple(int(round(v)) for v in goal))) == 0
    assert client.completed(3)
    assert robot.controller_xyzoat()[2] == pytest.approx(z - 0.02, abs=2e-4)

    assert client.command(p.RawPacket(4, 8, 0, (1000, 0, 0, 0, 0, 0))) == 0  # +10 mm X
    assert client.completed(4)
    assert robot.controller_xyzoat()[0] == pytest.approx(x + 0.01, abs=2e-4)


def test_limits_and_unknown_commands_are_refused(cell):
    robot, _, client = cell
    before = robot.joints()
    assert client.command(p.RawPacket(5, 2, 0, deg([170, 0, 0, 0, 0, 0]))) == 2
    assert client.command(p.RawPacket(6, 1, 0, (12000, 0, 0, 0, 0, 0))) == 2  # 1.2 m
    assert client.command(p.RawPacket(7, 15, 0)) == 1
    assert client.command(p.RawPacket(8, 5, 0, (100, 100, 0, 1000, 0, 0))) == 2
    time.sleep(0.2)
    assert np.allclose(robot.joints(), before)


def test_bad_packet_closes_the_connection(cell):
    _, d71, client = cell
    client.send(b"00000x " + b"000000 " * 8)
    assert client.closed.wait(3.0)
    assert wait_until(lambda: d71.protocol_errors == 1, 2.0)


def test_watchdog_holds_the_robot_when_the_pc_falls_silent(cell):
    robot, _, client = cell
    client.command(p.RawPacket(9, 5, 0, (100, 100, 5, 1000, 0, 0)))  # slow: 5 %
    assert client.command(p.RawPacket(10, 2, 0, deg([60, 20, -70, 0, -90, 0]))) == 0
    assert wait_until(robot.moving, 2.0)
    client.heartbeat = False
    t0 = time.monotonic()
    assert wait_until(lambda: not robot.moving(), 2.0)
    assert 0.4 < time.monotonic() - t0 < 1.5  # 0.5 s watchdog + one state cycle, loaded
    assert abs(np.degrees(robot.joints()[0]) - 60) > 5  # stopped short of the target
    assert not client.completed(10, timeout=0.3)


def test_knobs_set_the_programs_variables_and_unknown_ones_are_refused():
    from sim_cell.d71_backend import make_d71
    from sim_cell.d71_server import D71Emulator
    from sim_cell.errors import SimCellError

    d71 = ASD71(SimRobot(np.radians(START_DEG)), port=0)
    d71.start()
    try:
        d71.configure(state_rate=50.0, watchdog=0.8, step_latency=0.1, loop_period=0.02,
                      allowed_client="127.0.0.1")
        g = d71.interp.get
        assert (g("st.period"), g("wd.time"), g("loop.period")) == (0.02, 0.8, 0.02)
        assert d71.binding.completion_overhead == 0.1  # the controller's, outside the program
        assert g("allow.on") == -1 and [g("cl.ip", k) for k in range(1, 5)] == [127, 0, 0, 1]
        d71.configure(command_latency=0.1)  # the motion planner's delay, outside the program
        assert d71.binding.start_latency == 0.1
        with pytest.raises(SimCellError, match="reply_code"):
            d71.set_fault("reply_code", 3)
        client = Client(d71.port)
        assert wait_until(d71.connected, 3.0)
        d71.set_fault("inject", "hello")
        assert client.protocol_error.wait(3.0)  # "hello" misaligns the state packets
        client.close()
        assert d71.fault("inject") == ""
        d71.set_fault("motor_power", False)
        assert not d71.interp.switch("POWER")
        d71.last_completed_id = 42
        assert d71.last_completed_id == 42
    finally:
        d71.stop()
    robot = SimRobot(np.radians(START_DEG))
    assert isinstance(make_d71("python", robot, "127.0.0.1", 0, D71Config()), D71Emulator)
    with pytest.raises(SimCellError, match="d71_backend = 'basic'"):
        make_d71("basic", robot, "127.0.0.1", 0, D71Config())


def test_allowed_client_with_reconnect():
    d71 = ASD71(SimRobot(np.radians(START_DEG)), port=0)
    d71.start()
    try:
        d71.configure(allowed_client="127.0.0.2")
        refused = Client(d71.port)
        assert refused.closed.wait(3.0)
        refused.close()
        assert d71.refused_clients == 1 and not d71.connected()
        d71.configure(allowed_client="127.0.0.1")
        client = connect(d71.port, 3.0)  # it listens again once it closed the last one
        assert wait_until(d71.connected, 3.0)
        assert wait_until(lambda: len(client.states) > 2, 3.0)
        client.close()
    finally:
        d71.stop()
    assert not d71.errors


def test_a_program_that_does_not_parse_is_refused_before_it_starts(tmp_path: Path):
    from sim_cell.d71_backend import make_d71

    bad = tmp_path / "bad.as"
    bad.write_text(".PROGRAM ffcell()\n  IF x THEN\n.END\n")
    with pytest.raises(ASError, match=r"bad.as:2: IF without END"):
        make_d71("as", SimRobot(np.radians(START_DEG)), "127.0.0.1", 0, D71Config(), str(bad))


def test_syntax_check_command_line(tmp_path: Path):
    import subprocess
    import sys

    ok = subprocess.run([sys.executable, "-m", "sim_cell.as_lang", str(FFCELL)],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "programs OK" in ok.stdout
    bad = tmp_path / "bad.as"
    bad.write_text(FFCELL.read_text().replace("  TWAIT st.period\n", "  TWAIT\n", 1))
    res = subprocess.run([sys.executable, "-m", "sim_cell.as_lang", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 1 and "bad.as:" in res.stderr and "TWAIT" in res.stderr


# --- the Python emulator's and the client's scenarios, against the interpreted program
# The scenario functions are imported unchanged; the ``emulator`` fixture below replaces
# theirs, so they run against ffcell.as under the AS interpreter (ASD71) instead of the
# Python emulator. Left out, because ffcell.as behaves differently by design:
# - second client, and reconnecting at once after the D71 closed a link (also in the
#   allowed-client test; see test_allowed_client_with_reconnect below): ffcell.as stops
#   listening while it serves a client and listens again only after its clean-up, so such a
#   connect is refused by TCP instead of accepted (and closed);
# - Com 5 reaching the robot's settings at once: ffcell.as keeps them and applies
#   SPEED/ACCEL/DECEL at the next move;
# - floods (200 motion commands, 500 wrenches answered within 5 s) and the watchdog test
#   whose 0.52 s move races the 0.5 s watchdog: every packet is decoded and answered by AS
#   code, so on a loaded machine these margins are not met (test_watchdog_holds_the_robot_
#   when_the_pc_falls_silent above checks the watchdog with a slow move);
# - faults/latency: reply_code has no AS counterpart;
# - IDs continuing from the controller's last completed ID: a new connection reports 0
#   (TEAM.md decision, issue 17.1), see test_a_new_connection_reports_last_completed_id_0.
import test_client as _client_scenarios  # noqa: E402
import test_d71_server as _d71_scenarios  # noqa: E402

peer = _d71_scenarios.peer
client = _client_scenarios.client


@pytest.fixture
def emulator(tmp_path):
    emu = ASD71(SimRobot(_d71_scenarios.HOME), port=0,
                config=D71Config(state_rate=100.0, wire_log=str(tmp_path / "wire.log")))
    emu.start()
    yield emu
    emu.stop()
    assert not emu.errors, emu.errors


_D71_SCENARIOS = [
    "test_state_packets_report_joints_pose_and_power",
    "test_each_motion_command_completes_and_reports_its_id",
    "test_out_of_limits_is_refused_without_motion",
    "test_negative_gains_and_bad_ids_are_refused",
    "test_unknown_commands_get_reply_1",
    "test_truncated_packet_then_close_moves_nothing",
    "test_hold_stops_motion_and_the_command_never_completes",
    "test_controller_side_position_loop_follows_the_force",
    "test_controller_side_orientation_loop_turns_the_wrist",
    "test_wire_log_records_every_packet",
]
_CLIENT_SCENARIOS = [
    "test_state_arrives_and_moves_complete",
    "test_done_callbacks_and_reply_errors",
    "test_send_returns_before_any_reply",
    "test_heartbeats_every_100_ms",
    "test_controller_lost_within_timeout_when_state_stops",
    "test_garbage_from_the_controller_closes_and_reconnects",
    "test_loss_fails_pending_and_nothing_is_replayed",
    "test_ids_wrap_and_continue_across_reconnects_never_reused",
    "test_a_lost_link_is_reset_so_nothing_queued_is_delivered",
    "test_reconnect_back_off_doubles_up_to_the_maximum",
    "test_stop_fails_pending_commands",
]
for _name in _D71_SCENARIOS:
    globals()[_name.replace("test_", "test_as_d71_", 1)] = getattr(_d71_scenarios, _name)
for _name in _CLIENT_SCENARIOS:
    globals()[_name.replace("test_", "test_as_client_", 1)] = getattr(_client_scenarios, _name)


# --- state pacing, robot program check, single sender, re-EXECUTE ----------------------
def pose_count(client: Client) -> int:
    return sum(1 for s in list(client.states) if s.com == 20)


def test_state_rate_keeps_to_the_configured_rate():
    # ff.state paces against TIMER(2) (absolute schedule), so the rate is 1/st.period and
    # not 1/(st.period + the cycle's work). The interpreter is made slow (a 2 ms pause every
    # 100 statements: about 20 ms per state cycle) so the work is a large part of the 50 ms
    # period whatever the machine's load; the old pacing gave 14-16 Hz here.
    d71 = ASD71(SimRobot(np.radians(START_DEG)), port=0, config=D71Config(state_rate=20.0))
    d71.interp.slice_steps, d71.interp.slice_pause = 100, 0.002
    d71.start()
    client = Client(d71.port)
    try:
        assert wait_until(lambda: pose_count(client) >= 5, 5.0)
        n0, t0 = pose_count(client), time.monotonic()
        time.sleep(3.0)
        n1, t1 = pose_count(client), time.monotonic()
        rate = (n1 - n0) / (t1 - t0)
        assert 0.9 * 20.0 <= rate <= 1.1 * 20.0, f"state rate {rate:.1f} Hz, want 20"
    finally:
        client.close()
        d71.stop()
    assert not d71.errors, d71.errors


def test_the_state_task_is_the_only_sender_and_replies_do_not_wait_for_state():
    # ff.recv and the robot program queue their replies; ff.state sends them as soon as they
    # are queued, not with the next state packets (2 Hz here: a reply riding on the state
    # schedule would take 250 ms on average).
    robot = SimRobot(np.radians(START_DEG))
    d71 = ASD71(robot, port=0, config=D71Config(state_rate=2.0))
    senders: set[str] = set()
    tcp_send = d71.tcp.send

    def recording_send(*args, **kwargs):
        senders.add(threading.current_thread().name)
        return tcp_send(*args, **kwargs)
    d71.tcp.send = recording_send
    d71.start()
    client = Client(d71.port)
    try:
        assert wait_until(lambda: pose_count(client) >= 1, 3.0)
        trips = []
        for cmd_id in range(1, 8):
            t0 = time.monotonic()
            assert client.command(p.RawPacket(cmd_id, 5, 0, (100, 100, 50, 1000, 0, 0))) == 0
            trips.append(time.monotonic() - t0)
            time.sleep(0.13)  # spread over the state period
        assert sorted(trips)[len(trips) // 2] < 0.15, f"reply round trips {trips}"
        for cmd_id in range(10, 40):  # more than one TCP_SEND's worth at once, in order
            client.send(p.RawPacket(cmd_id, 9 if cmd_id % 2 else 15, 0))
        assert wait_until(lambda: all(i in client.replies for i in range(10, 40)), 5.0)
        # hold (Com 9) is 0, the unknown Com 15 is 1
        assert [client.replies[i] for i in range(10, 40)] == [i % 2 ^ 1 for i in range(10, 40)]
        t0 = time.monotonic()  # a reply of the robot program; completion is sent at once
        assert client.command(p.RawPacket(41, 3, 0, (100, 0, 0, 0, 0, 0))) == 0
        assert client.completed(41)
        assert time.monotonic() - t0 < 0.4, "completion waited for the 2 Hz state schedule"
    finally:
        client.close()
        d71.stop()
    assert not d71.errors, d71.errors
    assert senders == {"as-pc3-ff.state"}, senders


def test_execute_again_while_the_pc_tasks_run():
    # The operator ABORTs the robot program (or it stopped on an error); the PC tasks run on.
    # EXECUTE ffcell again: ff.pcstop aborts them and closes their connection, so the new
    # PCEXECUTEs work; the PC reconnects and is served as before.
    from sim_cell.as_lang.runtime import ROBOT

    d71 = ASD71(SimRobot(np.radians(START_DEG)), port=0)
    d71.start()
    old = Client(d71.port)
    try:
        assert wait_until(lambda: pose_count(old) >= 3, 3.0)
        d71.interp.abort(ROBOT)
        assert d71.interp.running(2) and d71.interp.running(3)
        d71.recover()
        assert old.closed.wait(5.0), "the earlier run's connection stayed open"
        assert wait_until(lambda: all(d71.interp.running(n) for n in (ROBOT, 2, 3)), 3.0)
        new = connect(d71.port, 5.0)
        assert wait_until(lambda: pose_count(new) >= 3, 3.0)
        assert new.command(p.RawPacket(1, 3, 0, (100, 0, 0, 0, 0, 0))) == 0
        assert new.completed(1)
        assert any("closed the client connection" in s for s in d71.interp.printed)
        new.close()
    finally:
        old.close()
        d71.stop()
    assert not d71.errors, d71.errors


def test_robot_program_stopped_shows_error_bit_answers_3_and_recovers(cell):
    # Motor power lost mid-move stops the robot program (as a motion error on the way does):
    # ff.state sets status bit 8, ff.recv answers motion commands and loop starts with 3
    # (not busy), other commands as usual; ERESET + EXECUTE ffcell (recover) serves again.
    robot, d71, client = cell
    client.command(p.RawPacket(1, 5, 0, (100, 100, 5, 1000, 0, 0)))  # slow: 5 %
    assert client.command(p.RawPacket(2, 2, 0, deg([60, 20, -70, 0, -90, 0]))) == 0
    assert wait_until(robot.moving, 2.0)
    d71.set_fault("motor_power", False)
    assert wait_until(lambda: not d71.interp.running(0), 3.0)
    assert wait_until(lambda: client.last(21).param & 8, 2.0), "no error bit"
    assert not client.last(21).param & (1 | 16)
    d71.set_fault("motor_power", True)
    assert client.command(p.RawPacket(3, 3, 0, (100, 0, 0, 0, 0, 0))) == 3
    assert client.command(p.RawPacket(4, 7, 0)) == 3
    assert client.command(p.RawPacket(5, 9, 0)) == 0
    assert client.command(p.RawPacket(6, 5, 0, (100, 100, 50, 1000, 0, 0))) == 0
    time.sleep(0.1)
    assert client.last(21).param & 8 and client.last(21).id == 0  # never completed
    assert "motor power went off" in str(d71.errors[0])
    d71.interp.errors.clear()  # the expected error; the fixture checks there is no other
    d71.recover()
    assert client.closed.wait(5.0)
    new = connect(d71.port, 5.0)
    try:
        assert wait_until(lambda: len(new.states) >= 2, 3.0)
        assert not new.last(21).param & 8 and new.last(21).param & 16
        assert new.command(p.RawPacket(7, 3, 0, (100, 0, 0, 0, 0, 0))) == 0
        assert new.completed(7)
    finally:
        new.close()


# --- issue 13 / 17.1: stale IDs, connection ends, held vs stopped, starter, timers -------
def test_stale_ids_are_replied_5_and_not_executed_wrap_aware(cell):
    robot, _, client = cell
    step = deg([0, 0, 0, 0, 0, 0.5])
    assert client.command(p.RawPacket(10, 3, 0, step)) == p.Reply.OK
    assert client.completed(10)
    q = robot.joints()
    for stale in (10, 9, 99998, 50011):  # the same, older, older across the wrap, too far
        client.replies.pop(stale, None)
        assert client.command(p.RawPacket(stale, 3, 0, step)) == 5, stale
    time.sleep(0.2)
    np.testing.assert_allclose(robot.joints(), q)
    assert client.command(p.RawPacket(11, 3, 0, step)) == p.Reply.OK
    assert client.completed(11)


def test_ids_wrap_and_a_new_connection_reports_last_completed_id_0(cell):
    robot, d71, client = cell
    assert client.command(p.RawPacket(99998, 3, 0, deg([0, 0, 0, 0, 0, 0.5]))) == 0
    assert client.completed(99998)
    assert client.command(p.RawPacket(2, 3, 0, deg([0, 0, 0, 0, 0, -0.5]))) == 0  # wrapped
    assert client.completed(2)
    client.close()
    again = connect(d71.port, 5.0)
    try:
        assert wait_until(lambda: len(again.states) >= 4, 5.0)
        assert all(s.id == 0 for s in again.states)  # no command of this connection yet
        # a new connection has no last ID: an "old" ID is accepted
        assert again.command(p.RawPacket(99990, 3, 0, deg([0, 0, 0, 0, 0, 0.5]))) == 0
        assert again.completed(99990)
    finally:
        again.close()


def test_a_watchdog_trip_ends_the_connection_and_what_arrives_later_is_not_executed(cell):
    robot, d71, client = cell
    q = robot.joints()
    client.heartbeat = False
    assert wait_until(lambda: d71.interp.vals.get("wd.trip"), 3.0)
    # The PC's bytes of after the trip (a stale increment delivered late) are discarded.
    client.send(p.RawPacket(20, 3, 0, deg([5, 0, 0, 0, 0, 0])))
    assert client.closed.wait(4.0), "the controller kept the connection after its watchdog"
    assert 20 not in client.replies
    time.sleep(0.3)
    np.testing.assert_allclose(robot.joints(), q)
    assert any("connection ended by the watchdog" in t for t in d71.interp.printed)
    fresh = connect(d71.port, 5.0)  # listening again
    try:
        assert wait_until(lambda: len(fresh.states) >= 4, 5.0)
        assert fresh.command(p.RawPacket(21, 3, 0, deg([0, 0, 0, 0, 0, 0.5]))) == 0
    finally:
        fresh.close()


def test_a_half_open_link_is_closed_and_a_new_client_is_served(cell):
    _, d71, client = cell
    d71.set_fault("freeze", True)  # both directions black-holed, no FIN, no RST
    assert client.closed.wait(5.0), "the session of a silent link never ended"
    assert wait_until(lambda: not d71.connected(), 3.0)
    d71.set_fault("freeze", False)
    fresh = connect(d71.port, 5.0)  # as the bridge does: retry until it listens again
    try:
        assert wait_until(lambda: len(fresh.states) >= 4, 5.0)
    finally:
        fresh.close()


def test_held_and_stopped_robot_program_are_told_apart(cell):
    robot, d71, client = cell
    d71.interp.hold()  # the pendant's HOLD
    assert wait_until(lambda: d71.interp.vals.get("rob.state") == 2, 3.0)
    assert client.command(p.RawPacket(30, 3, 0, deg([0, 0, 0, 0, 0, 1]))) == p.Reply.MOTION_ERROR
    assert wait_until(lambda: client.last(21).param & 8, 2.0)  # status bit 8 while held
    assert any("held" in t and "CONTINUE" in t for t in d71.interp.printed)
    d71.interp.cont()  # CONTINUE
    assert wait_until(lambda: d71.interp.vals.get("rob.state") == 1, 3.0)
    assert client.command(p.RawPacket(31, 3, 0, deg([0, 0, 0, 0, 0, 1]))) == p.Reply.OK
    assert client.completed(31)
    d71.interp.abort(0)  # ABORT: stopped, not held
    assert wait_until(lambda: d71.interp.vals.get("rob.state") == 0, 3.0)
    assert client.command(p.RawPacket(32, 3, 0, deg([0, 0, 0, 0, 0, 1]))) == p.Reply.MOTION_ERROR
    assert any("ERESET and EXECUTE" in t for t in d71.interp.printed)
    d71.recover()


def test_a_move_held_by_the_operator_resumes_after_continue(cell):
    robot, d71, client = cell
    target = [20.0, 20.0, -70.0, 0.0, -90.0, 0.0]
    assert client.command(p.RawPacket(40, 2, 0, deg(target))) == 0
    assert wait_until(robot.moving, 2.0)
    d71.interp.hold()
    assert wait_until(lambda: not robot.moving(), 2.0)
    assert abs(np.degrees(robot.joints()[0]) - 20.0) > 0.5
    d71.interp.cont()
    assert client.completed(40)
    np.testing.assert_allclose(np.degrees(robot.joints()), target, atol=0.01)


def test_autostart_starter_runs_as_pc_task_1_without_collision():
    d71 = ASD71(SimRobot(np.radians(START_DEG)), port=0)
    try:
        d71.interp.pcexecute("ff.autostart", 1)  # as autostart.pc would, in PC task 1
        assert d71.tcp.listening.wait(5.0)
        assert wait_until(lambda: all(d71.interp.running(n) for n in (0, 2, 3)), 3.0)
        assert wait_until(lambda: not d71.interp.running(1), 3.0)  # the starter ended
        assert not d71.errors, d71.errors
        assert any("ff.autostart: ffcell started" in t for t in d71.interp.printed)
    finally:
        d71.stop()


def test_timer_2_restarts_and_the_service_goes_on(cell):
    _, d71, client = cell
    d71.interp.set("tm.rebase", 1.0)  # every second instead of every hour
    n0 = pose_count(client)
    time.sleep(2.5)
    assert d71.interp.timer(2) < 1.5
    assert pose_count(client) > n0 + 20 and not client.closed.is_set()
    assert client.command(p.RawPacket(50, 3, 0, deg([0, 0, 0, 0, 0, 0.5]))) == 0


def test_the_shipped_file_is_crlf_with_a_header_and_only_d_series_forms():
    raw = FFCELL.read_bytes()
    assert raw.count(b"\r\n") == raw.count(b"\n") > 100  # every line CR LF
    assert raw.startswith(b".*")
    text = raw.decode("ascii")
    code = [ln.split(";")[0] for ln in text.splitlines() if not ln.startswith(".*")]
    assert not any("ELSEIF" in ln.upper() for ln in code)
    for line in text.splitlines():
        if line.strip().upper().startswith("TCP_RECV"):
            assert line.split(";")[0].count(",") == 4, line  # 5 arguments
    check(FFCELL)  # the d71 profile (default) accepts it


def test_a_frozen_link_delivers_its_held_increment_late_and_ffcell_executes_nothing():
    # Issue 17.1 with a real relay between the PC and ffcell.as: the path freezes with a
    # move and heartbeats in flight (kept by TCP, not dropped); the watchdog trips and ends
    # the connection; when the path comes back the held bytes arrive at a closed
    # connection, so nothing of them is executed: zero motion after the freeze.
    from relay import Relay

    robot = SimRobot(np.radians(START_DEG))
    d71 = ASD71(robot, port=0)
    d71.start()
    relay = Relay(target_port=d71.port).start()
    client = Client(relay.port)
    try:
        assert wait_until(lambda: len(client.states) >= 4, 5.0)
        assert client.command(p.RawPacket(1, 3, 0, deg([0, 0, 0, 0, 0, 0.5]))) == 0
        assert client.completed(1)
        q = robot.joints()
        relay.freeze()
        client.send(p.RawPacket(2, 3, 0, deg([5, 0, 0, 0, 0, 0])))  # held in flight
        assert wait_until(lambda: d71.interp.vals.get("wd.trip"), 3.0)
        time.sleep(1.5)  # the frozen path keeps the increment past the watchdog
        relay.resume()
        assert client.closed.wait(5.0), "the controller kept the frozen connection"
        assert relay.forwarded("c2s")  # the held bytes did travel on after the resume
        time.sleep(0.5)
        np.testing.assert_allclose(robot.joints(), q)  # the late increment never ran
        assert 2 not in client.replies
        assert d71.interp.vals.get("cmd.pend") == 0
    finally:
        client.close()
        relay.stop()
        d71.stop()
    assert not d71.errors, d71.errors


def test_single_task_io_option_serves_from_ff_recv_alone(tmp_path: Path):
    # io.single TRUE (ff.init): ff.recv polls TCP_RECV (0 s) and sends itself; no ff.state.
    text = FFCELL.read_text()
    assert "  io.single = FALSE" in text
    single = tmp_path / "ffcell_single.as"
    single.write_bytes(text.replace("  io.single = FALSE", "  io.single = TRUE", 1)
                       .replace("\n", "\r\n").encode("ascii"))
    robot = SimRobot(np.radians(START_DEG))
    d71 = ASD71(robot, port=0, program=single)
    d71.start()
    client = Client(d71.port)
    try:
        assert wait_until(lambda: pose_count(client) >= 20, 5.0)
        assert not d71.interp.running(3) and d71.interp.running(2)
        assert client.command(p.RawPacket(1, 3, 0, deg([0, 0, 0, 0, 0, 0.5]))) == 0
        assert client.completed(1)
        senders = {t.name for t in threading.enumerate() if t.name.startswith("as-pc")}
        assert senders == {"as-pc2-ff.recv"}, senders
        client.heartbeat = False
        assert client.closed.wait(4.0)  # the watchdog still ends the connection
        fresh = connect(d71.port, 5.0)
        assert wait_until(lambda: len(fresh.states) >= 4, 5.0)
        fresh.close()
    finally:
        client.close()
        d71.stop()
    assert not d71.errors, d71.errors


def test_the_as_backend_logs_each_packets_kernel_arrival_not_its_read_time(emulator, peer,
                                                                          monkeypatch):
    """ffcell.as's TCP_RECV reads a packet 0.1 s after it reached the socket (its wait held
    off, as a loaded machine's scheduler can): the KA line after its RX line carries the
    kernel's arrival, inside the peer's send, as the Python emulator's does."""
    from sim_cell.as_lang import tcp as as_tcp

    held = {"on": False}
    wait = as_tcp._wait

    def late_wait(sock, timeout, stop, write):
        ready = wait(sock, timeout, stop, write)
        if ready and not write and held["on"]:
            held["on"] = False
            time.sleep(0.1)
        return ready

    monkeypatch.setattr(as_tcp, "_wait", late_wait)
    peer.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    peer.pump(0.2)        # heartbeats read: TCP_RECV's wait in progress is the patched one
    held["on"] = True
    before = time.monotonic()
    peer.send(p.MoveJointsRelative(7, (0.01,) + (0.0,) * 5).pack())
    after = time.monotonic()
    # Nothing more sent until it is read: a heartbeat queued behind it may be merged into
    # its segment by the kernel, which then keeps the later stamp (the KA line's last field)
    time.sleep(0.15)
    assert peer.reply(7) == p.Reply.OK
    lines = [ln.split() for ln in Path(emulator.wire_log.path).read_text().splitlines()]
    at = next(i for i, ln in enumerate(lines) if ln[1] == "RX" and ln[2:4] == ["000007",
                                                                               "000003"])
    rx, ka = lines[at], lines[at + 1]
    assert ka[1] == "KA" and ka[3:5] == ["000007", "000003"] and ka[5] == "0"
    assert before - 1e-3 <= float(ka[2]) <= after + 1e-3
    assert float(rx[0]) >= after + 0.09
