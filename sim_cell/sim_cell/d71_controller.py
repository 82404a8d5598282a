"""Semantics of the simulated D71 (ffcell.as on the controller), without sockets.

:class:`D71Controller` takes decoded packets and the time and returns the packets the
controller sends: it is what the AS program's three processes do, with the link left out.

- :meth:`D71Controller.receive` is the receive task: a packet is taken at the next PC task
  scan (``scan_period``; at once when 0); a command is answered then (Com 4, 5, 6, 7, 9,
  bad IDs, stale IDs, unknown commands), and a motion command (1, 2, 3, 8) is checked
  against the limits, replied (0 at acceptance, TEAM decision) and taken into the motion
  queue (:mod:`sim_cell.d71_queue`: the running move plus one waiting, CP blending), or
  replied 4 (busy) when there is no room;
- :meth:`D71Controller.step` is the robot program and the state task: it runs the queue,
  reports each completed move through the ID of the state packets (in order), runs the
  controller-side PI loop (:mod:`sim_cell.d71_loop`), sends the state pair (Com 20, 21)
  at the state rate and at once on a completion, and runs the watchdog, which ends the
  connection (:attr:`Output.close`);
- :meth:`D71Controller.connect` / :meth:`D71Controller.disconnect` begin and end a
  connection (per-connection last ID and completed ID; the robot is held at the end).

The server (:mod:`sim_cell.d71_server`) calls these under one lock and moves the bytes;
tests call them with a fake clock shared with the :class:`~sim_cell.robot.SimRobot`.
"""

from __future__ import annotations

import collections
import logging
import math
from dataclasses import dataclass, field

from kawasaki_bridge import protocol as p
from sim_cell import d71_motion
from sim_cell.d71_config import D71Config
from sim_cell.d71_faults import D71Faults
from sim_cell.d71_loop import ControllerLoop
from sim_cell.d71_queue import MotionQueue, PlanJob
from sim_cell.errors import MotionError
from sim_cell.robot import Motion, SimRobot, SpeedSettings
from sim_cell.wire_log import WireLog

log = logging.getLogger(__name__)

MECH_SPEED_MAX_MM_S = 8000
IDLE_POLL = 0.5  # [s] longest time between two steps when nothing is due
#: [s] A packet's arrival stamp (the kernel's, moved from the realtime clock) counts at most
#: this long before the emulator read it: beyond, it is the stamp that is off.
ARRIVAL_MAX_AGE = 0.05


@dataclass
class Session:
    """One connection as the controller remembers it.

    Attributes:
        number: connections served before this one, plus one.
        last_rx: [s] when the last packet arrived (the watchdog counts from it).
        last_id: ID of the last command taken (None: none yet).
        last_completed_id: reported in the states; 0 until a move completes here.
        open: False once the connection ended (nothing of it is taken or sent again).
    """

    number: int
    last_rx: float
    last_id: int | None = None
    last_completed_id: int = 0
    open: bool = True


@dataclass
class Output:
    """What one :meth:`D71Controller.step` sends, and whether the connection ends.

    Attributes:
        packets: packets (or raw bytes: fault garbage_state) for the current connection.
        close: non-empty: end the connection after sending ``packets``, for this reason.
        state_at: the robot clock time [s] the state pair among ``packets`` was read at
            (None: no state pair); the wire log stamps the pair with it, not with its write
            after the send (which a busy emulator makes up to milliseconds later).
    """

    packets: list[p.Packet | bytes] = field(default_factory=list)
    close: str = ""
    state_at: float | None = None


class D71Controller:
    """The simulated D71's command semantics over a :class:`SimRobot` (thread-unsafe).

    Args:
        robot: the cell's shared robot (its clock is the one ``now`` is read from).
        config: runtime knobs (state rate, latencies, watchdog, loop period).
        faults: the fault store; the controller acts on drop_state, garbage_state,
            motion_error, reply_code and motor_power (the link faults are the server's).
        wire_log: where events are logged (the server logs the packets).
    """

    def __init__(self, robot: SimRobot, config: D71Config | None = None,
                 faults: D71Faults | None = None, wire_log: WireLog | None = None) -> None:
        self.robot = robot
        self.config = config or D71Config()
        self.faults = faults or D71Faults()
        self.wire_log = wire_log or WireLog()
        self.loop = ControllerLoop(self.config.watchdog)
        self.session: Session | None = None
        self._sessions = 0
        self.queue = MotionQueue(robot, self.config, self.faults, self.wire_log)
        # The robot program checks a taken motion command (limits, path) before replying.
        # Inline (default, tests): at once. The server sets it False and runs the check in a
        # thread of its own (next_plan_job / finish_plan): planning a long linear path takes
        # up to ~0.6 s and must stop neither the receive task nor the state task.
        self.inline_planning = True
        self._inbox: collections.deque[tuple[float, p.RawPacket]] = collections.deque()
        self._next_state = 0.0
        self._state_now = False
        #: [s] robot clock time of the newest state pair sent: the past the PC has been told.
        self._reported_at = -math.inf
        self._loop_next = 0.0
        self._loop_motion: Motion | None = None

    # --- connection ---------------------------------------------------------------------
    def connect(self, now: float) -> Session:
        """A client connected at ``now`` [s]: a new session (last ID none, completed 0)."""
        self._sessions += 1
        self.session = Session(self._sessions, now)
        self._next_state = now
        return self.session

    def disconnect(self, session: Session | None = None) -> None:
        """The connection of ``session`` (default: the current one) ended: hold the robot,
        stop the loop, empty the queue; nothing of that session runs or completes."""
        session = session or self.session
        if session is not None:
            session.open = False
            if self.session is session:
                self.session = None
                self._inbox.clear()  # what waited for the next scan is never taken
        self.hold()

    def configure(self, config: D71Config) -> None:
        """Apply new knobs (already validated)."""
        self.config = config
        self.queue.config = config
        self.loop.wrench_timeout = config.watchdog

    @property
    def connected(self) -> bool:
        return self.session is not None

    @property
    def last_completed_id(self) -> int:
        """The completed ID the states report: the current session's (0: none)."""
        return self.session.last_completed_id if self.session is not None else 0

    @property
    def busy(self) -> bool:
        """True while a motion runs or waits, or the controller-side loop is on."""
        return self.queue.busy or self.loop.running

    def hold(self, at: float | None = None) -> None:
        """Com 9 (and every end of a connection): queue emptied, loop off, stop now (or as
        of ``at`` [s], the PC scan that took it: SimRobot.hold).

        A hold is never dated before the newest state pair sent: the positions and the
        completed ID the PC was told stay true (a late emulator is at most as late as its
        last report, never rosier than the controller it stands in for).
        """
        self.queue.hold()
        self._stop_loop()
        self.robot.hold(None if at is None else max(at, self._reported_at))

    # --- receive task -------------------------------------------------------------------
    def receive(self, raw: p.RawPacket, now: float, arrival: float | None = None
                ) -> list[p.Packet]:
        """A packet was read at ``now`` [s]; return the replies to send at once (none when
        it waits for the next PC scan: then :meth:`step` answers it).

        ``arrival``: when it reached the controller's socket [s] (the kernel's stamp), if
        known. The receive task's scan is counted from then, and a hold takes effect as of
        that scan (at the arrival with no scan): the emulator's own late read (its thread
        waiting for a core the PC's nodes share with it) is no controller's delay. Other
        commands are taken when read, as before.
        """
        session = self.session
        if session is None or not session.open:
            return []
        session.last_rx = now  # the watchdog counts whole packets, heartbeats included
        if raw.com == p.Com.HEARTBEAT:
            return []
        # (never from after the read, nor from longer ago than a stepped clock could make it)
        came = now if arrival is None else min(max(arrival, now - ARRIVAL_MAX_AGE), now)
        scan = self.config.scan_period
        if scan > 0:
            taken = math.ceil(came / scan - 1e-9) * scan  # the receive task's next scan
            if taken > now or self._inbox:
                self._inbox.append((taken, raw))
                return []
            return self._take(session, raw, now, taken)
        return self._take(session, raw, now, came)

    def _take(self, session: Session, raw: p.RawPacket, now: float,
              scan: float | None = None) -> list[p.Packet]:
        """The receive task takes ``raw`` at ``now`` [s] (its PC scan was due at ``scan``
        [s], default now); return its reply (if any)."""
        try:
            if raw.com not in p.PACKET_TYPES or raw.com >= p.Com.POSE_STATE:
                raise p.UnknownCommandError(f"unknown Com {raw.com}")
            cmd = p.decode(raw)
        except p.UnknownCommandError:
            log.warning("D71 emulator: unknown command %s", raw)
            return [_reply(raw.id, p.Reply.UNKNOWN_COMMAND)]
        if not 1 <= raw.id <= p.ID_MAX:
            log.warning("D71 emulator: command ID %d outside 1..%d", raw.id, p.ID_MAX)
            return [_reply(raw.id, p.Reply.OUT_OF_LIMITS)]
        if not self._take_id(session, raw.id):
            return [_reply(raw.id, p.Reply.STALE)]
        if p.Com(raw.com) in p.MOTION_COMS:
            return self._accept(session, cmd, now)
        return [_reply(raw.id, self._immediate(cmd, now, scan))]

    def _accept(self, session: Session, cmd: p.Packet, now: float) -> list[p.Packet]:
        """Take a motion command for the robot program's check, or refuse it at once."""
        if self.loop.running or not self.queue.has_room(cmd.COM):
            return [_reply(cmd.id, p.Reply.BUSY)]
        forced = self.faults["reply_code"]
        if forced >= 0 and forced != p.Reply.OK:
            return [_reply(cmd.id, forced)]
        self.queue.take_for_check(cmd, session, now)
        return self._check_inline(now) if self.inline_planning else []

    @property
    def checks_waiting(self) -> bool:
        """True while a taken motion command waits for its check (:meth:`next_plan_job`)."""
        return self.queue.checks_waiting

    def next_plan_job(self) -> PlanJob | None:
        """The next motion command to check (see :meth:`MotionQueue.next_plan_job`)."""
        return self.queue.next_plan_job()

    def finish_plan(self, job: PlanJob, planned: d71_motion.Plan, now: float
                    ) -> list[p.Packet]:
        """The check of ``job`` is done: its reply (the move is queued if it may run)."""
        if not job.session.open:
            self.queue.finish_plan(job, d71_motion.Plan(p.Reply.MOTION_ERROR))
            return []
        code = planned.code
        if code == p.Reply.OK and not self.faults["motor_power"]:
            code = p.Reply.MOTION_ERROR
            planned = d71_motion.Plan(code)
        if self.queue.finish_plan(job, planned):
            self.robot.latch_error(False)  # as ffcell.as: cleared when a command is taken
        return [_reply(job.cmd.id, code)]

    def _check_inline(self, now: float) -> list[p.Packet]:
        out: list[p.Packet] = []
        while (job := self.next_plan_job()) is not None:
            out += self.finish_plan(job, d71_motion.plan(self.robot, job.cmd, job.base), now)
        return out

    def _take_id(self, session: Session, cmd_id: int) -> bool:
        """Return True (and remember the ID) unless ``cmd_id`` is stale on ``session``.

        Stale: not newer than the last command taken on this connection, wrap-aware
        (:func:`kawasaki_bridge.protocol.id_is_newer`); a replayed or renumbered command.
        """
        last = session.last_id
        if last is not None and not p.id_is_newer(cmd_id, last):
            log.warning("D71 emulator: command ID %d is stale (last %d): refused", cmd_id, last)
            self.wire_log.write("EV", f"stale ID {cmd_id} (last {last})")
            return False
        session.last_id = cmd_id
        return True

    def _immediate(self, cmd: p.Packet, now: float, scan: float | None = None) -> p.Reply:
        """Commands the receive task applies at once (AS: global variables); a hold as of
        its ``scan`` [s]."""
        if isinstance(cmd, p.Hold):
            self.hold(scan)
            return p.Reply.OK
        if isinstance(cmd, p.ControllerWrench):
            self.loop.set_wrench(cmd.values, now)
            return p.Reply.OK
        if isinstance(cmd, p.Speed):
            pct = (cmd.accel_percent, cmd.decel_percent, cmd.speed_percent)
            if not all(1 <= v <= 100 for v in pct) or \
                    not 1 <= cmd.mech_speed_mm_s <= MECH_SPEED_MAX_MM_S:
                log.warning("D71 emulator: speed settings out of range: %s", cmd)
                return p.Reply.OUT_OF_LIMITS
            self.robot.set_speed(SpeedSettings(cmd.speed_percent, cmd.accel_percent,
                                               cmd.decel_percent, cmd.mech_speed_mm_s / 1000))
            return p.Reply.OK
        if isinstance(cmd, p.Gains):
            if not self.loop.set_gains(cmd.kind, cmd.gains):
                log.warning("D71 emulator: gains refused: %s", cmd)
                return p.Reply.OUT_OF_LIMITS
            return p.Reply.OK
        if isinstance(cmd, p.Loop):
            if cmd.mode not in (0, 1, 2):
                return p.Reply.OUT_OF_LIMITS
            if cmd.mode == p.LoopMode.STOP:
                self._stop_loop()
                return p.Reply.OK
            if self.queue.busy:
                return p.Reply.BUSY
            if not self.faults["motor_power"]:
                return p.Reply.MOTION_ERROR
            self.loop.start(p.LoopMode(cmd.mode))
            self._loop_next = now
            self.robot.set_loop_bits(cmd.mode == p.LoopMode.POSITION,
                                     cmd.mode == p.LoopMode.ORIENTATION)
            return p.Reply.OK
        return p.Reply.UNKNOWN_COMMAND

    def _stop_loop(self) -> None:
        self.loop.stop()
        self._loop_motion = None
        self.robot.set_loop_bits(False, False)

    # --- time: robot program, state task, watchdog --------------------------------------
    def step(self, now: float) -> Output:
        """Advance to ``now`` [s]; return what the controller sends now."""
        out = Output()
        session = self.session
        if session is not None and now - session.last_rx > self.config.watchdog:
            self._watchdog(session, now, out)
            return out
        while self._inbox and self._inbox[0][0] <= now + 1e-9 and self.session is session:
            # Taken at its scan: a hold brakes from then, even when this thread comes late
            # (a busy emulator: seen 9 ms at load 3, the flange at 129 mm/s meanwhile).
            scan, raw = self._inbox.popleft()
            out.packets += self._take(session, raw, now, scan)
        if self.inline_planning:
            out.packets += self._check_inline(now)
        try:
            self._robot_program(now)
        except Exception:  # the robot program never dies on one command
            log.exception("D71 emulator: robot program error")
            self.queue.hold()
            self.robot.latch_error()
        if session is not None:
            if self._state_now:
                self._state_now = False
                self._next_state = now
            if now >= self._next_state:
                self._next_state = max(self._next_state + 1.0 / self.config.state_rate, now)
                out.packets += self.state_packets(session, now)
                out.state_at = now
        return out

    def next_deadline(self, now: float) -> float:
        """[s] when :meth:`step` has something to do next (at the latest ``now`` + 0.5)."""
        due = [now + IDLE_POLL]
        if self.session is not None:
            due.append(now if self._state_now else self._next_state)
            due.append(self.session.last_rx + self.config.watchdog)
        if self._inbox:
            due.append(self._inbox[0][0])
        queued = self.queue.next_deadline()
        if queued is not None:
            due.append(queued)
        elif self.loop.running:
            due.append(self._loop_motion.end if self._loop_motion is not None
                       else self._loop_next)
        return min(due)

    def state_packets(self, session: Session, at: float | None = None
                      ) -> list[p.Packet | bytes]:
        """The state pair (Com 20, 21) as the state task sends it (faults applied): the
        joints at robot clock time ``at`` [s] (default: now)."""
        out: list[p.Packet | bytes] = []
        if self.faults.take("garbage_state"):
            out.append(b"garbage!" * 7 + b"\n" * 7)
        if self.faults["drop_state"]:
            return out
        at = self.robot.now() if at is None else at
        q = self.robot.joints_at(at)
        self._reported_at = max(self._reported_at, at)
        pose = self.robot.controller_xyzoat(q)
        bits = self.robot.status_bits()
        done = session.last_completed_id
        return out + [p.PoseState(done, bits, tuple(pose)), p.JointState(done, bits, tuple(q))]

    def _watchdog(self, session: Session, now: float, out: Output) -> None:
        """End the session: nothing has arrived on it for longer than the watchdog.

        A watchdog trip is the end of that connection: hold, stop the loop, empty the queue,
        one last (held) state pair, and the server closes the socket without reading what
        waits in it, so nothing queued behind the silence ever runs.
        """
        silent = now - session.last_rx
        log.warning("D71 emulator: watchdog: nothing for %.3f s: hold, stop loop, close",
                    silent)
        self.wire_log.write("EV", f"watchdog {silent:.3f}")
        self.disconnect(session)
        out.packets += self.state_packets(session, now)  # as ffcell.as sends
        out.state_at = now
        out.close = f"watchdog: nothing for {silent:.3f} s"

    def _robot_program(self, now: float) -> None:
        for move in self.queue.step(now):
            if move.session.open:
                move.session.last_completed_id = move.cmd.id
                self._state_now = True
        if not self.queue.busy and self.loop.running:
            self._loop_cycle(now)

    def _loop_cycle(self, now: float) -> None:
        """One cycle of the controller-side PI loop (ffcell.as ff.cycle), when it is due."""
        moving = self._loop_motion
        if moving is not None:
            if moving.held:
                self._loop_next = now + self.config.loop_period
            elif now >= moving.end:
                self._loop_next = moving.end + self.config.loop_period
            else:
                return
            self._loop_motion = None
        if now < self._loop_next:
            return
        out = self.loop.output(now)
        try:
            move = self.loop.target(out, self.robot.joints(), self.robot.nominal)
            if move is None:
                motion = None
            elif move[0] == "linear":
                motion = self.robot.move_linear(*move[1])
            else:
                motion = self.robot.move_joints(move[1])
        except MotionError as err:
            log.warning("D71 emulator: controller loop stopped: %s", err)
            self.wire_log.write("EV", f"loop stopped: {err}")
            self.robot.latch_error()
            self._stop_loop()
            return
        if motion is None:
            self._loop_next = now + self.config.loop_period
        else:
            self._loop_motion = motion


def _reply(cmd_id: int, code: int) -> p.CommandReply:
    return p.CommandReply(max(p.VALUE_MIN, min(p.VALUE_MAX, cmd_id)), int(code))
