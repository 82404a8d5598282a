"""The robot program's motion queue of the simulated D71: running move, one waiting, CP.

DESIGN.md's streaming relative moves, as ffcell.as runs them: a relative move (Com 3, 8)
taken while one runs waits in the queue (the running move plus at most one waiting; an
absolute move, Com 1 or 2, only when nothing runs). A taken command first waits for the
robot program's check (:class:`PlanJob`, :meth:`MotionQueue.next_plan_job` /
:meth:`MotionQueue.finish_plan`: one at a time, planned from the target of the move before
it), then for its turn. Moves run in order:

- with CP on, a waiting move whose start (arrival + command latency) is due before the
  running one reaches its blend point (:meth:`SimRobot.blend_time`: where it begins to
  decelerate, or later where its remaining path is down to its accuracy,
  :func:`~sim_cell.d71_motion.accuracy`: a quarter of a Com 8 step) is blended into
  it (:meth:`SimRobot.blend_path`): the arm does not stop; the running move is reported
  complete when the waiting one is taken, a command latency before the blend point;
- otherwise the arm stops at the target: the move is complete the completion overhead
  (``step_latency``) after its time law ends, and the next starts no earlier than that.

A hold (Com 9, the end of a connection, a watchdog trip) or a motion error empties the
queue: the waiting move never runs and a move not yet complete never completes. Time is
given (``now`` [s], the robot's clock); nothing here blocks or owns a thread.
"""

from __future__ import annotations

import collections
import logging
from dataclasses import dataclass

from kawasaki_bridge import protocol as p
from sim_cell import d71_motion
from sim_cell.d71_config import D71Config
from sim_cell.d71_faults import D71Faults
from sim_cell.errors import MotionError
from sim_cell.robot import Motion, SimRobot
from sim_cell.wire_log import WireLog

log = logging.getLogger(__name__)

MOTION_ERROR_AFTER = 0.1  # [s] fault motion_error: the move runs this long, then fails
QUEUED_COMS = (p.Com.MOVE_JOINTS_REL, p.Com.MOVE_FLANGE_REL)
CAPACITY = 2  # the running move plus one waiting


@dataclass
class Move:
    """A motion command taken into the queue (replied 0 already).

    Attributes:
        cmd: the command.
        session: the connection it came on (its ID is reported there only).
        plan: its checked path, from the target of the move before it.
        start_at: [s] the earliest the arm may start it (taken + command latency).
    """

    cmd: p.Packet
    session: object
    plan: d71_motion.Plan
    start_at: float


@dataclass
class PlanJob:
    """A motion command taken by the receive task, waiting for the robot program's check.

    Attributes:
        cmd: the command; session: its connection; taken_at: [s] when it was taken.
        holds: the hold count then (a hold since: it is replied, but never queued).
        base: joints [rad] it is planned from (set when its check begins: the target of
            the move before it, or where the arm is).
    """

    cmd: p.Packet
    session: object
    taken_at: float
    holds: int
    base: object = None


@dataclass
class _Running:
    move: Move
    motion: Motion
    holds: int  # the hold count at its start: a hold since then cancels its completion
    blend_at: float | None  # [s] its blend point (None: it cannot be blended into)
    next: _Running | None = None  # the move blended into it (runs once this completes)
    done_at: float | None = None  # [s] when it is reported complete
    error_at: float | None = None  # [s] fault motion_error: fails here


class MotionQueue:
    """The running move and the waiting one, over a :class:`SimRobot` (thread-unsafe).

    Args:
        robot: the cell's robot.
        config: the knobs in force (``cp``, ``accuracy``, ``command_latency``,
            ``step_latency``); the controller replaces it on a change.
        faults: the fault store (motion_error is taken here).
        wire_log: where motion errors are logged.
    """

    def __init__(self, robot: SimRobot, config: D71Config, faults: D71Faults,
                 wire_log: WireLog) -> None:
        self.robot = robot
        self.config = config
        self.faults = faults
        self.wire_log = wire_log
        self._waiting: collections.deque[Move] = collections.deque()
        self._jobs: collections.deque[PlanJob] = collections.deque()  # taken, not checked
        self._job_out: PlanJob | None = None  # being checked
        self._running: _Running | None = None
        self._holds = 0

    @property
    def busy(self) -> bool:
        """True while a motion command is in its check, waits or runs."""
        return len(self) > 0

    def __len__(self) -> int:
        """Motion commands taken and not complete: in the check, waiting, running."""
        r = self._running
        return (r is not None) + (r is not None and r.next is not None) + \
            len(self._waiting) + len(self._jobs) + (self._job_out is not None)

    def has_room(self, com: int) -> bool:
        """Whether a motion command ``com`` may be taken now (else it is replied busy)."""
        return len(self) < CAPACITY if com in QUEUED_COMS else not self.busy

    @property
    def checks_waiting(self) -> bool:
        """True while a taken motion command waits for the robot program's check."""
        return bool(self._jobs)

    def take_for_check(self, cmd: p.Packet, session, now: float) -> None:
        """The receive task took ``cmd`` at ``now`` [s] (its room was checked)."""
        self._jobs.append(PlanJob(cmd, session, now, self._holds))

    def next_plan_job(self) -> PlanJob | None:
        """Hand out the next command to check, one at a time (each is planned from the
        target of the one before it); None when there is none or one is out."""
        if self._job_out is not None or not self._jobs:
            return None
        job = self._jobs.popleft()
        job.base = self.base_joints()
        self._job_out = job
        return job

    def finish_plan(self, job: PlanJob, planned: d71_motion.Plan) -> bool:
        """The check of ``job`` gave ``planned``; queue it unless refused or held since.
        Return True when it was queued."""
        if self._job_out is job:
            self._job_out = None
        if planned.code != p.Reply.OK or job.holds != self._holds:
            return False
        self._waiting.append(Move(job.cmd, job.session, planned,
                                  job.taken_at + self.latency()))
        return True

    def base_joints(self):
        """Joints [rad] the next move starts from: the last taken move's target, or here."""
        r = self._running
        if self._waiting:
            return self._waiting[-1].plan.target
        if r is not None:
            return (r.next or r).move.plan.target
        return self.robot.joints()

    def hold(self) -> None:
        """Empty the queue: the waiting move never runs, the running one never completes."""
        self._waiting.clear()
        self._jobs.clear()
        self._running = None
        self._holds += 1

    def step(self, now: float) -> list[Move]:
        """Advance to ``now`` [s]; return the moves complete now, in order."""
        done: list[Move] = []
        if self._running is not None:
            self._follow(self._running, now, done)
        if self._running is None and self._waiting and now >= self._waiting[0].start_at:
            self._start(self._waiting.popleft(), now)
        r = self._running
        if r is not None and self._waiting and r.next is None:
            self._try_blend(r, now)
        return done

    def next_deadline(self) -> float | None:
        """[s] when :meth:`step` has something to do next (None: nothing)."""
        r = self._running
        if r is None:
            return self._waiting[0].start_at if self._waiting else None
        if r.error_at is not None:
            return r.error_at
        return r.done_at if r.done_at is not None else r.motion.end

    # --- internals ----------------------------------------------------------------------
    def latency(self) -> float:
        """[s] from the planner taking a move to the arm moving: the config's command
        latency is the mean from packet in, half a PC scan of waiting included."""
        return max(0.0, self.config.command_latency - self.config.scan_period / 2.0)

    def _follow(self, r: _Running, now: float, done: list[Move]) -> None:
        """The running move: error, hold, arrival, completion (then the blended next)."""
        if r.error_at is not None:
            if now >= r.error_at:
                self.motion_error(r.move.cmd.id, MotionError(
                    f"injected motion error during command {r.move.cmd.id}"))
            return
        if r.holds != self._holds or r.motion.held:
            self._running = None  # held: the command does not complete
            return
        if r.done_at is None:
            if now < r.motion.end:
                return
            r.done_at = r.motion.end + self.config.step_latency
        if now < r.done_at:
            return
        done.append(r.move)
        self._running = r.next

    def _try_blend(self, r: _Running, now: float) -> None:
        """CP: blend the waiting move into ``r`` when it is there before the blend point."""
        n = self._waiting[0]
        if not self.config.cp or r.blend_at is None or r.error_at is not None or \
                r.done_at is not None or n.start_at > r.blend_at:
            return  # the arm stops at the target first (CP off, or the move is late)
        if not n.session.open:
            return  # dropped when its turn comes (_start)
        try:
            motion = self.robot.blend_path(n.plan.waypoints, n.plan.linear_length,
                                           max(r.blend_at, now), r.motion)
        except MotionError as err:
            log.debug("no blend (%s): the arm stops at the target", err)
            r.blend_at = None
            return
        self._waiting.popleft()
        r.next = self._run(n, motion, now)
        # the planner takes the blended move a latency before the blend point: the running
        # one counts as complete then (ffcell.as: its LMOVE returns)
        r.done_at = max(now, r.blend_at - self.latency())

    def _start(self, n: Move, now: float) -> None:
        if not n.session.open:
            # Its connection ended meanwhile (watchdog, close): it is not executed.
            self.wire_log.write("EV", f"command {n.cmd.id} dropped: its connection ended")
            return
        try:
            motion = d71_motion.start(self.robot, n.plan)
        except MotionError as err:
            self.motion_error(n.cmd.id, err)
            return
        self._running = self._run(n, motion, now)

    def _run(self, n: Move, motion: Motion, now: float) -> _Running:
        # the running move's own ACCURACY sets where the next one may blend in
        blend_at = self.robot.blend_time(
            motion, d71_motion.accuracy(n.cmd, n.plan, self.config.accuracy))
        running = _Running(n, motion, self._holds, blend_at)
        if self.faults.take("motion_error"):
            running.error_at = max(now, motion.t0) + MOTION_ERROR_AFTER
        return running

    def motion_error(self, cmd_id: int, err: MotionError) -> None:
        """A move failed: stop, latch the error, empty the queue."""
        log.warning("D71 emulator: motion error for command %d: %s", cmd_id, err)
        self.wire_log.write("EV", f"motion error: command {cmd_id}: {err}")
        self.hold()
        self.robot.hold()
        self.robot.latch_error()
