"""The Python D71's semantics without sockets: packets and a fake clock in, packets out.

Every test drives :class:`sim_cell.d71_controller.D71Controller` and a SimRobot on one fake
clock, so time is exact: replies, completion IDs, state cadence, latencies, holds, the
watchdog and the controller-side loop are checked at the simulated instant they happen.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kawasaki_bridge import protocol as p
from sim_cell.d71_config import D71Config
from sim_cell.d71_controller import ARRIVAL_MAX_AGE, D71Controller
from sim_cell.robot import SimRobot

HOME = np.radians([0.0, 20.0, -70.0, 0.0, -90.0, 0.0])
DT = 0.001  # [s] simulated step


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class Cell:
    """A controller with one connected session on a fake clock; records what it sends."""

    def __init__(self, **knobs) -> None:
        self.clock = FakeClock()
        self.robot = SimRobot(HOME, clock=self.clock)
        self.ctrl = D71Controller(self.robot, D71Config(**knobs))
        self.session = self.ctrl.connect(self.clock.t)
        self.sent: list[tuple[float, p.Packet | bytes]] = []
        self.closed = ""

    def send(self, packet: p.Packet) -> list[p.Packet]:
        replies = self.ctrl.receive(packet.to_raw(), self.clock.t)
        self.sent += [(self.clock.t, r) for r in replies]
        return replies

    def run(self, duration: float, heartbeat: float | None = 0.05) -> None:
        """Step the controller for ``duration`` [s], heartbeats every ``heartbeat`` [s]."""
        end = self.clock.t + duration
        next_beat = self.clock.t
        while self.clock.t < end - 1e-12 and not self.closed:
            if heartbeat is not None and self.clock.t >= next_beat:
                self.ctrl.receive(p.Heartbeat().to_raw(), self.clock.t)
                next_beat += heartbeat
            out = self.ctrl.step(self.clock.t)
            self.sent += [(self.clock.t, pk) for pk in out.packets]
            self.closed = out.close
            self.clock.t += DT

    def replies(self, cmd_id: int) -> list[tuple[float, int]]:
        return [(t, pk.code) for t, pk in self.sent
                if isinstance(pk, p.CommandReply) and pk.id == cmd_id]

    def states(self) -> list[tuple[float, p.JointState]]:
        return [(t, pk) for t, pk in self.sent if isinstance(pk, p.JointState)]

    def completed_at(self, cmd_id: int) -> float | None:
        """[s] the first state reporting ``cmd_id`` complete."""
        return next((t for t, s in self.states() if s.id == cmd_id), None)


def jrel(cmd_id: int, dq_deg: float = 2.0, joint: int = 0) -> p.MoveJointsRelative:
    values = [0.0] * 6
    values[joint] = math.radians(dq_deg)
    return p.MoveJointsRelative(cmd_id, tuple(values))


def test_states_flow_at_the_state_rate_with_completed_id_zero():
    cell = Cell(state_rate=50.0)
    cell.run(1.0)
    states = cell.states()
    assert len(states) == 50  # one pair every 20 ms, from the connection on
    poses = [pk for _, pk in cell.sent if isinstance(pk, p.PoseState)]
    assert len(poses) == 50 and all(s.id == 0 for _, s in states)
    np.testing.assert_allclose(states[-1][1].values, HOME, atol=1e-9)
    assert states[-1][1].status & p.Status.MOTOR_POWER


def test_a_state_pair_is_the_arm_at_the_steps_time_even_when_read_later():
    """The server stamps a state pair's wire log line with ``Output.state_at``: the joints
    in it must be the arm's at that time, not at a later read of the clock (a busy
    emulator: the step begins, then the thread waits for the GIL)."""
    cell = Cell(state_rate=100.0)
    cell.send(jrel(1, 60.0))
    cell.run(0.1)                                   # moving by now
    t = cell.clock.t
    for _ in range(20):                             # to the next state pair
        cell.clock.t = t + 0.005                    # the clock has gone on meanwhile
        out = cell.ctrl.step(t)
        states = [pk for pk in out.packets if isinstance(pk, p.JointState)]
        if states:
            break
        assert out.state_at is None                 # no state pair, no time
        t += DT
    assert states and out.state_at == t
    at_t, later = cell.robot.joints_at(t), cell.robot.joints_at(t + 0.005)
    assert abs(later[0] - at_t[0]) > 1e-3          # the arm moves > 1 mrad in those 5 ms
    np.testing.assert_allclose(np.array(states[0].values), at_t, atol=1e-4)


def test_a_move_is_replied_when_taken_and_reported_complete_when_it_ends():
    cell = Cell()
    assert cell.send(jrel(1)) == [p.CommandReply(1, p.Reply.OK)]  # checked and taken
    cell.run(0.002)
    assert cell.robot.moving()
    end = cell.robot._motion.end
    cell.run(1.0)
    done = cell.completed_at(1)
    assert done is not None and end <= done < end + 2 * DT  # a state at once on completion
    assert all(s.id == 0 for t, s in cell.states() if t < end)
    np.testing.assert_allclose(cell.states()[-1][1].values, HOME + [math.radians(2), 0, 0, 0,
                                                                    0, 0], atol=1e-9)


def test_an_absolute_move_while_one_runs_is_busy_and_dropped():
    cell = Cell()
    cell.send(jrel(1, 5.0))
    cell.run(0.01)
    assert cell.send(p.MoveJoints(2, tuple(HOME))) == [p.CommandReply(2, p.Reply.BUSY)]
    cell.run(1.0)
    assert cell.completed_at(1) is not None and cell.completed_at(2) is None
    np.testing.assert_allclose(cell.robot.joints()[0], HOME[0] + math.radians(5.0), atol=1e-9)


@pytest.mark.parametrize("raw, code", [
    (p.RawPacket(1, 15), p.Reply.UNKNOWN_COMMAND),
    (p.RawPacket(0, int(p.Com.HOLD)), p.Reply.OUT_OF_LIMITS),  # ID 0 is the heartbeat's
    (p.RawPacket(1, int(p.Com.POSE_STATE)), p.Reply.UNKNOWN_COMMAND),  # not a command
])
def test_bad_commands_are_replied_at_once(raw, code):
    cell = Cell()
    assert [r.code for r in cell.ctrl.receive(raw, cell.clock.t)] == [code]


def test_a_stale_id_is_replied_5_and_not_executed():
    cell = Cell()
    assert cell.send(p.Hold(7)) == [p.CommandReply(7, p.Reply.OK)]
    assert cell.send(jrel(7)) == [p.CommandReply(7, p.Reply.STALE)]
    assert cell.send(jrel(3)) == [p.CommandReply(3, p.Reply.STALE)]
    cell.run(0.5)
    assert not cell.robot.moving() and cell.replies(3) == [(100.0, p.Reply.STALE)]
    np.testing.assert_allclose(cell.robot.joints(), HOME, atol=1e-12)


def test_a_target_outside_the_joint_limits_is_replied_2_and_not_moved():
    cell = Cell()
    cell.send(jrel(1, 200.0))  # J1 to 200 deg: beyond +-160
    cell.run(0.1)
    assert cell.replies(1)[0][1] == p.Reply.OUT_OF_LIMITS
    np.testing.assert_allclose(cell.robot.joints(), HOME, atol=1e-12)


def test_command_latency_delays_the_start_not_the_reply():
    cell = Cell(command_latency=0.2)
    assert cell.send(jrel(1)) == [p.CommandReply(1, p.Reply.OK)]
    cell.run(0.19)
    assert not cell.robot.moving()
    cell.run(0.02)
    assert cell.robot.moving() and cell.robot._motion.t0 == pytest.approx(100.2, abs=1.5 * DT)


def test_step_latency_dwells_before_completion_and_a_hold_meanwhile_cancels_it():
    cell = Cell(step_latency=0.3)
    cell.send(jrel(1))
    cell.run(0.01)
    end = cell.robot._motion.end
    cell.run(end - cell.clock.t + 0.3 + 0.01)
    assert cell.completed_at(1) == pytest.approx(end + 0.3, abs=1.5 * DT)
    cell.send(jrel(2))
    cell.run(0.01)
    end = cell.robot._motion.end
    cell.run(end - cell.clock.t + 0.1)  # stopped, dwelling
    assert cell.send(p.Hold(3)) == [p.CommandReply(3, p.Reply.OK)]
    cell.run(0.5)
    assert cell.completed_at(2) is None and cell.states()[-1][1].id == 1


def test_hold_drops_a_command_still_waiting_for_its_start():
    cell = Cell(command_latency=0.1)
    cell.send(jrel(1))
    cell.run(0.05)
    cell.send(p.Hold(2))
    cell.run(0.5)
    assert cell.completed_at(1) is None and not cell.ctrl.busy
    np.testing.assert_allclose(cell.robot.joints(), HOME, atol=1e-12)


def test_a_hold_brakes_from_the_scan_that_took_it_when_the_controller_steps_late():
    """A busy emulator's tick thread comes to the scan late: the hold still takes effect at
    the scan (16 ms PC task), as on the controller (never earlier than the scan)."""
    stops = []
    for late in (0.0, 0.009):
        cell = Cell(scan_period=0.016)
        cell.robot.set_hold_decel(2.5)
        cell.send(jrel(1, 60.0))
        cell.run(0.2)                                 # moving
        cell.send(p.Hold(2))                          # waits for the next scan
        due = cell.ctrl._inbox[0][0]
        assert due > cell.clock.t
        cell.clock.t = due + late
        cell.ctrl.step(cell.clock.t)
        assert not cell.ctrl._inbox                   # taken
        cell.run(1.0)
        stops.append(cell.robot.joints())
    np.testing.assert_allclose(stops[1], stops[0], atol=1e-9)


@pytest.mark.parametrize("scan, decel", [(0.0, 0.0), (0.016, 2.5)])
def test_a_hold_read_late_takes_effect_from_its_arrival_at_the_socket(scan, decel):
    """The emulator's receive thread reads a hold 9 ms after the kernel had it (a busy
    machine): the controller's scan counts from the arrival, and the arm stops as if read
    then (ideal: where it was at the arrival)."""
    stops = []
    for late in (0.0, 0.009):
        cell = Cell(scan_period=scan)
        cell.robot.set_hold_decel(decel)
        cell.send(jrel(1, 60.0))
        cell.run(0.2)                                 # moving
        arrival = cell.clock.t
        at_arrival = cell.robot.joints_at(arrival)
        cell.clock.t += late                          # read late
        cell.ctrl.receive(p.Hold(2).to_raw(), cell.clock.t, arrival=arrival)
        if late and decel == 0.0:
            np.testing.assert_allclose(cell.robot.joints(), at_arrival, atol=1e-12)
        cell.run(1.0)
        assert cell.completed_at(1) is None
        stops.append(cell.robot.joints())
    np.testing.assert_allclose(stops[1], stops[0], atol=1e-9)
    # an "arrival" after the read is the read
    cell = Cell(scan_period=scan)
    cell.send(jrel(1, 60.0))
    cell.run(0.2)
    read = cell.robot.joints()
    cell.ctrl.receive(p.Hold(2).to_raw(), cell.clock.t, arrival=cell.clock.t + 1.0)
    cell.run(0.1 if scan else 0.0)
    if not scan:
        np.testing.assert_allclose(cell.robot.joints(), read, atol=1e-12)
        # a stamp far older than the read (a stepped realtime clock) counts as 50 ms old
        cell = Cell()
        cell.send(jrel(1, 60.0))
        cell.run(0.2)
        before = cell.robot.joints_at(cell.clock.t - ARRIVAL_MAX_AGE)
        cell.ctrl.receive(p.Hold(2).to_raw(), cell.clock.t, arrival=cell.clock.t - 10.0)
        np.testing.assert_allclose(cell.robot.joints(), before, atol=1e-12)


def test_the_watchdog_ends_the_session_with_a_held_state_and_drops_the_queue():
    cell = Cell(command_latency=0.6)
    cell.run(0.2)
    cell.send(jrel(1))  # would start 0.6 s later, after the silence trips the watchdog
    t_last = cell.clock.t
    cell.run(1.0, heartbeat=None)
    assert cell.closed.startswith("watchdog: nothing for")
    t_close = max(t for t, _ in cell.sent)
    assert t_last + 0.5 < t_close <= t_last + 0.5 + 2 * DT
    assert isinstance(cell.sent[-1][1], p.JointState)  # the last pair, then the close
    assert cell.completed_at(1) is None and not cell.ctrl.connected
    assert not cell.robot.moving()
    assert cell.ctrl.receive(jrel(2).to_raw(), cell.clock.t) == []  # nothing more is taken
    again = cell.ctrl.connect(cell.clock.t)  # the next connection is new
    assert again.number == 2 and again.last_id is None and cell.ctrl.last_completed_id == 0


def test_a_new_connection_reports_completed_id_zero_and_takes_any_id():
    cell = Cell()
    cell.send(jrel(40))
    cell.run(0.5)
    assert cell.states()[-1][1].id == 40
    cell.ctrl.disconnect()
    cell.ctrl.connect(cell.clock.t)
    cell.sent.clear()
    cell.run(0.05)
    assert cell.states()[-1][1].id == 0
    cell.send(jrel(1))  # older than 40, but on a new connection
    cell.run(0.5)
    assert cell.replies(1)[0][1] == p.Reply.OK and cell.completed_at(1) is not None


def test_fault_motion_error_replies_0_moves_then_latches_the_error():
    cell = Cell()
    cell.ctrl.faults.set("motion_error", True)
    cell.send(jrel(1, 20.0))
    cell.run(0.5)
    assert cell.replies(1)[0][1] == p.Reply.OK and cell.completed_at(1) is None
    moved = cell.robot.joints()[0] - HOME[0]
    assert 0 < moved < math.radians(20.0)  # stopped on the way
    assert cell.states()[-1][1].status & p.Status.ERROR_LATCHED
    assert not cell.ctrl.faults["motion_error"]  # one shot
    cell.send(jrel(2))
    cell.run(0.5)
    assert cell.completed_at(2) is not None
    assert not cell.states()[-1][1].status & p.Status.ERROR_LATCHED  # cleared when taken


def test_fault_reply_code_and_motor_power():
    cell = Cell()
    cell.ctrl.faults.set("reply_code", 3)
    cell.send(jrel(1))
    cell.run(0.1)
    assert cell.replies(1)[0][1] == p.Reply.MOTION_ERROR and not cell.robot.moving()
    cell.ctrl.faults.set("reply_code", -1)
    cell.ctrl.faults.set("motor_power", False)
    cell.send(jrel(2))
    assert cell.replies(2)[0][1] == p.Reply.MOTION_ERROR
    cell.run(0.1)
    assert cell.send(p.Loop(4, p.LoopMode.POSITION))[0].code == p.Reply.MOTION_ERROR


def test_faults_drop_state_and_garbage_state():
    cell = Cell()
    cell.ctrl.faults.set("garbage_state", True)
    cell.run(0.05)
    garbage = [pk for _, pk in cell.sent if isinstance(pk, bytes)]
    assert len(garbage) == 1 and len(garbage[0]) == p.PACKET_SIZE
    cell.ctrl.faults.set("drop_state", True)
    n = len(cell.states())
    cell.run(0.2)
    assert len(cell.states()) == n


def test_speed_settings_are_checked_and_applied():
    cell = Cell()
    assert cell.send(p.Speed(1, 50, 50, 101, 1000))[0].code == p.Reply.OUT_OF_LIMITS
    assert cell.send(p.Speed(2, 50, 40, 30, 500))[0].code == p.Reply.OK
    s = cell.robot.settings
    assert (s.accel_percent, s.decel_percent, s.speed_percent, s.mech_speed) == \
        (50, 40, 30, 0.5)


def test_the_controller_side_loop_moves_along_the_wrench_and_refuses_motion_meanwhile():
    cell = Cell()
    z0 = cell.robot.controller_pose()[1][2]
    assert cell.send(p.Gains(1, p.GainKind.P, (0.0, 0.0, 1e-4, 0.0, 0.0, 0.0)))[0].code == 0
    assert cell.send(p.Loop(2, p.LoopMode.POSITION))[0].code == p.Reply.OK
    cell.send(p.ControllerWrench(3, (0.0, 0.0, 10.0, 0.0, 0.0, 0.0)))  # 1 mm per cycle, up
    cell.run(0.3)
    assert cell.states()[-1][1].status & p.Status.POSITION_LOOP
    assert cell.send(jrel(4)) == [p.CommandReply(4, p.Reply.BUSY)]
    assert cell.robot.controller_pose()[1][2] > z0 + 0.005
    cell.send(p.Loop(5, p.LoopMode.STOP))
    cell.run(0.1)
    assert not cell.states()[-1][1].status & p.Status.POSITION_LOOP
    z1 = cell.robot.controller_pose()[1][2]
    cell.run(0.2)
    assert cell.robot.controller_pose()[1][2] == pytest.approx(z1, abs=1e-9)


def test_the_loop_ignores_a_wrench_older_than_the_watchdog():
    cell = Cell()
    cell.send(p.Gains(1, p.GainKind.P, (0.0, 0.0, 1e-4, 0.0, 0.0, 0.0)))
    cell.send(p.ControllerWrench(2, (0.0, 0.0, 10.0, 0.0, 0.0, 0.0)))
    cell.run(0.6)  # the wrench is stale now
    z0 = cell.robot.controller_pose()[1][2]
    cell.send(p.Loop(3, p.LoopMode.POSITION))
    cell.run(0.3)
    assert cell.robot.controller_pose()[1][2] == pytest.approx(z0, abs=1e-9)


def test_next_deadline_names_the_next_thing_due():
    cell = Cell(state_rate=10.0, command_latency=0.05)
    cell.run(0.001)
    assert cell.ctrl.next_deadline(cell.clock.t) == pytest.approx(100.1)  # next state
    cell.send(jrel(1))
    assert cell.ctrl.next_deadline(cell.clock.t) == pytest.approx(cell.clock.t + 0.05)
