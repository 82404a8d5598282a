"""Run compiled AS programs: one robot task and PC tasks, concurrently, as on the D71.

Each task is a thread stepping through its program's closures. Global variables,
signals and timers are shared by all tasks, locals belong to a frame. A blocking statement
(TWAIT, WAIT, TCP_RECV, a motion wait) blocks only its task. A task that keeps stepping
without blocking is paused for ``slice_pause`` seconds every ``slice_steps`` steps, as a
controller shares its time between tasks, so a polling loop cannot starve the others.

The :mod:`profile <sim_cell.as_lang.profile>` (the module's, ``d71`` by default) adds the
controller's limits: a PC task runs at most ``pc_step_budget`` AS steps per 16 ms slice
(a fused run of assignments counts one step per statement), reals are float32, PCABORT of
a task blocked in a TCP instruction takes effect when the instruction returns.

Task control as on the controller: PCABORT stops a task after its current statement (it
can be PCKILLed then); PCEND ends it at the end of its current cycle; PCKILL removes a
stopped task and refuses a running one. TASK(n) is 1 running, 2 held (the robot program
after HOLD, until CONTINUE), 0 otherwise. LOAD (:meth:`Interpreter.load`) adds programs
but never overwrites one, and a running program cannot be deleted.

An error stops only the task it happens in (the controller stops that program) and is
kept in :attr:`Interpreter.errors` with file, line, statement and values.
"""

from __future__ import annotations

import logging
import random
import threading
import time
from collections import deque
from collections.abc import Callable

from ff_shutdown.stacks import join_or_dump
from sim_cell.as_lang import ast as A
from sim_cell.as_lang import profile as P
from sim_cell.as_lang import values as V
from sim_cell.as_lang.access import _bool
from sim_cell.as_lang.builtins import FmtSpec, as_int, encode, f32
from sim_cell.as_lang.compiler import Compiler, halt
from sim_cell.as_lang.errors import ASError, ASHalt, ASRuntimeError
from sim_cell.as_lang.pygen import translate

log = logging.getLogger(__name__)

ROBOT = 0  # task number of the robot program; PC tasks are 1..5
PC_TASKS = range(1, 6)
INPUT_SIGNALS = range(1001, 2001)  # external inputs: the program cannot set them
POLL = 0.002  # [s] WAIT / SWAIT poll period


class Frame:
    """One activation of a program: its code position, locals and parameter aliases."""

    __slots__ = ("code", "pc", "vals", "locs", "alias", "tmp", "task")

    def __init__(self, code, task: Task) -> None:
        self.code = code
        self.pc = 0
        self.vals: dict = {}
        self.locs: dict = {}
        self.alias: dict = {}
        self.tmp: dict = {}
        self.task = task


class Task:
    """A program running in its own thread (robot task 0, PC tasks 1..5)."""

    def __init__(self, interp: Interpreter, number: int, program: str, cycles: int) -> None:
        self.interp = interp
        self.number = number
        self.program = program
        self.cycles = cycles
        self.stack: list[Frame] = []
        self.aborted = False
        self.killed = False  # stop now, even inside a blocking TCP instruction
        self.end_requested = False  # PCEND: stop at the end of the current cycle
        self.wake = threading.Event()
        self.steps = 0
        self.total_steps = 0  # AS steps executed (the step budget's unit)
        self.budget = interp.profile.pc_step_budget if number != ROBOT else 0
        self.win_start = time.monotonic()
        self.win_steps = 0
        self.error: ASError | None = None
        self.thread = threading.Thread(target=self._run, daemon=True,
                                       name=f"as-{self.name}-{program}")

    @property
    def name(self) -> str:
        return "robot" if self.number == ROBOT else f"pc{self.number}"

    def push(self, frame: Frame) -> None:
        if len(self.stack) >= 20:
            raise ASRuntimeError("CALL nesting deeper than 20", values={"program": self.program})
        self.stack.append(frame)

    def sleep(self, seconds: float) -> None:
        """Block this task for ``seconds``; raise ASHalt when it is aborted meanwhile."""
        if self.aborted:
            raise ASHalt()
        if seconds > 0:
            self.wake.wait(seconds)
        if self.aborted:
            raise ASHalt()
        if self.number == ROBOT:
            # a move stopped by the controller (motor power lost) stops the robot program
            # whatever step it is at, as on the controller
            check = getattr(self.interp.motion, "check_fault", None)
            if check is not None:
                check()
        self.steps = 0
        if self.budget:
            now = time.monotonic()
            if now - self.win_start >= P.PC_SLICE:
                self.win_start, self.win_steps = now, 0

    def next_slice(self) -> None:
        """The step budget of this slice is spent: wait for the next 16 ms slice."""
        end = self.win_start + P.PC_SLICE
        left = end - time.monotonic()
        if left > 0:
            self.wake.wait(left)
        if self.aborted:
            raise ASHalt()
        self.win_start, self.win_steps = max(end, time.monotonic() - P.PC_SLICE), 0
        self.steps = 0

    def stop_now(self) -> bool:
        """True when a blocking instruction must give up at once: killed, or aborted
        under a profile where PCABORT does not wait for a TCP instruction to return."""
        return self.killed or (self.aborted and not self.interp.profile.abort_waits_tcp)

    def abort(self, hard: bool = False) -> None:
        self.aborted = True
        self.killed = self.killed or hard
        self.wake.set()

    def running(self) -> bool:
        return self.thread.is_alive()

    def _run(self) -> None:
        interp = self.interp
        cycles = self.cycles
        try:
            while cycles != 0 and not self.aborted and not self.end_requested:
                self.stack = [interp.new_frame(self.program, self)]
                self._execute()
                if cycles > 0:
                    cycles -= 1
        except ASHalt:
            pass
        except ASError as err:
            self.error = err
            interp.report_error(self, err)
        except Exception as err:  # noqa: BLE001 - an interpreter bug must not vanish
            wrapped = ASRuntimeError(f"internal error: {err!r}")
            if self.stack:
                fr = self.stack[-1]
                i = max(0, fr.pc - 1)
                wrapped.located(fr.code.program.file, fr.code.lines[i], fr.code.texts[i])
            self.error = wrapped
            interp.report_error(self, wrapped)
            log.exception("AS interpreter error in task %s", self.name)
        finally:
            interp.task_ended(self)

    def _execute(self) -> None:
        stack = self.stack
        interp = self.interp
        slice_steps = interp.slice_steps
        pause = interp.slice_pause
        budget = self.budget
        robot = self.number == ROBOT
        self.steps = 0
        while stack:
            fr = stack[-1]
            code = fr.code
            ins = code.ins
            weights = code.weights
            n = len(ins)
            i = fr.pc
            try:
                while i < n:
                    if robot and interp.held:
                        interp.wait_continue(self)
                    fr.pc = i + 1
                    ins[i](fr)
                    w = weights[i]
                    self.steps += w
                    self.total_steps += w
                    if budget:
                        self.win_steps += w
                        if self.win_steps >= budget:
                            self.next_slice()
                    if self.aborted:
                        raise ASHalt()  # after the statement, as PCABORT on the controller
                    if stack[-1] is not fr:
                        break  # CALL pushed a frame
                    if self.steps >= slice_steps:
                        self.sleep(pause)  # also notices an abort
                    i = fr.pc
                else:
                    stack.pop()
            except ASError as err:
                raise err.located(code.program.file, *_where(code, i, err)) from None
            except (KeyError, ZeroDivisionError, OverflowError, ValueError) as err:
                raise translate(err).located(code.program.file,
                                             *_where(code, i, err)) from None
            if self.aborted:
                raise ASHalt()


def _where(code, i: int, err: BaseException) -> tuple[int, str]:
    """Return (line, text) of the AS statement of instruction ``i`` that raised ``err``;
    for fused assignments the generated source line the traceback names tells which."""
    fused = code.fused.get(i)
    if fused is None:
        return code.lines[i], code.texts[i]
    tb, lineno = err.__traceback__, None
    while tb is not None:
        if tb.tb_frame.f_code.co_filename.startswith("<as:"):
            lineno = tb.tb_lineno
        tb = tb.tb_next
    k = 0 if lineno is None else min(max(lineno - 3, 0), len(fused) - 1)
    return fused[k]


class Interpreter:
    """Runs one AS module: tasks, global variables, signals, timers, TCP and motion.

    Args:
        module: the parsed program file.
        motion: the motion binding (:class:`~sim_cell.as_lang.motion.RobotBinding`);
            None for programs without motion statements.
        tcp: the TCP stack (:class:`~sim_cell.as_lang.tcp.TcpStack`); a default one on
            127.0.0.1 when None.
        output: called with each PRINT / TYPE line.
        slice_steps: steps a task runs before it yields for ``slice_pause`` [s].
        switches: SWITCH(name) values (e.g. {"POWER": True}); a value may be a callable.
        seed: seed of RANDOM.
        on_error: called with each error that stops a task.
        watch: global real/string name -> called after each assignment statement to it
            (lets the emulator mirror program state, e.g. the loop mode, at once).
        profile: the controller profile (name or Profile); default: the module's.
        pc_step_budget: overrides the profile's PC step budget (steps per 16 ms per task).
    """

    def __init__(self, module: A.Module, motion=None, tcp=None,
                 output: Callable[[str], None] | None = None, slice_steps: int = 2000,
                 slice_pause: float = 0.0005, switches: dict[str, bool] | None = None,
                 seed: int = 1, on_error: Callable[[ASError], None] | None = None,
                 watch: dict[str, Callable[[], None]] | None = None,
                 profile: str | P.Profile | None = None,
                 pc_step_budget: int | None = None) -> None:
        from sim_cell.as_lang import motion as motion_mod
        from sim_cell.as_lang import tcp as tcp_mod

        self.module = module
        base = P.get(profile if profile is not None else module.profile)
        try:
            self.profile = base.with_budget(pc_step_budget)
        except ValueError as err:
            raise ASRuntimeError(str(err)) from None
        self.single_precision = self.profile.single_precision
        self.held = False  # the robot program is held (HOLD), until CONTINUE
        self._continued = threading.Condition()
        self.motion = motion if motion is not None else motion_mod.NoRobot()
        self.tcp = tcp if tcp is not None else tcp_mod.TcpStack()
        self.output = output or (lambda text: log.info("AS: %s", text))
        self.on_error = on_error
        self.watch = dict(watch or {})
        self.printed: deque[str] = deque(maxlen=1000)
        self.slice_steps = slice_steps
        self.slice_pause = slice_pause
        self.vals: dict = {}
        self.locs: dict = {}
        self.signals: set[int] = set()
        self._t0 = time.monotonic()
        self.timers: dict[int, float] = {}
        self.switches = {"POWER": True, "REPEAT": True, "CS": False, "ERROR": False,
                         "CP": lambda: bool(getattr(self.motion, "cp", True)),
                         **(switches or {})}
        self.errors: list[ASError] = []
        self.last_error = 0
        self.tasks: dict[int, Task] = {}
        self._lock = threading.Lock()
        self._random = random.Random(seed)
        self._load_data()
        commands = dict(CONTROL_COMMANDS)
        commands.update(tcp_mod.COMMANDS)
        commands.update(motion_mod.COMMANDS)
        self.compiler = Compiler(self, commands)
        self.codes = self.compiler.compile_all()

    def _load_data(self) -> None:
        if self.single_precision:
            self.vals.update({k: f32(v) for k, v in self.module.reals.items()})
        else:
            self.vals.update(self.module.reals)
        self.vals.update(self.module.strings)
        for key, v in self.module.trans.items():
            self.locs[key] = V.Trans.from_xyzoat(v)
        for key, v in self.module.joints.items():
            name = key if isinstance(key, str) else key[0]
            if not name.startswith("#"):
                key = "#" + name if isinstance(key, str) else ("#" + name, key[1])
            self.locs[key] = V.JointVals(v)

    # --- tasks ------------------------------------------------------------------------
    def new_frame(self, program: str, task: Task) -> Frame:
        return Frame(self.codes[program], task)

    def execute(self, program: str, cycles: int = 1) -> Task:
        """Start ``program`` as the robot program (EXECUTE); cycles -1: forever."""
        return self._start(ROBOT, program, cycles)

    def pcexecute(self, program: str, task: int = 1, cycles: int = 1) -> Task:
        """Start ``program`` as PC task ``task`` (1..5) (PCEXECUTE)."""
        if task not in PC_TASKS:
            raise ASRuntimeError(f"PC task number {task} outside 1..5")
        return self._start(task, program, cycles)

    def _start(self, number: int, program: str, cycles: int) -> Task:
        if program not in self.codes:
            raise ASRuntimeError(f"program {program} is not loaded")
        with self._lock:
            old = self.tasks.get(number)
            if old is not None and old.running():
                raise ASRuntimeError(f"task {old.name} is already running {old.program}")
            task = Task(self, number, program, cycles)
            self.tasks[number] = task
        task.thread.start()
        return task

    def abort(self, number: int, wait: float = 2.0) -> None:
        """Abort one task (PCABORT n / ABORT): it stops after its current statement (under
        d71 a blocking TCP instruction first returns); wait up to ``wait`` [s] for it."""
        task = self.tasks.get(number)
        if task is not None:
            task.abort()
            if number == ROBOT:
                self.motion.brake()
            if wait > 0 and task.thread is not threading.current_thread():
                task.thread.join(wait)

    def pcend(self, number: int) -> None:
        """PCEND n: the task stops at the end of its current cycle (no further cycles)."""
        task = self.tasks.get(number)
        if task is not None:
            task.end_requested = True

    def pckill(self, number: int) -> None:
        """PCKILL n: remove a stopped PC task (after PCABORT); a running one is refused.

        Raises:
            ASRuntimeError: the task is running.
        """
        task = self.tasks.get(number)
        if task is not None and task.running():
            raise ASRuntimeError(f"PCKILL {number}: the task is running {task.program}; "
                                 "PCABORT it first")
        self.tasks.pop(number, None)

    # --- the operator's monitor commands ----------------------------------------------
    def hold(self) -> None:
        """HOLD (the pendant's HOLD / the RUN-HOLD switch): the robot program stops where it
        is, its motion is held; TASK(1) is 2 until :meth:`cont`."""
        self.held = True
        self.motion.brake_for_hold()

    def cont(self) -> None:
        """CONTINUE: the held robot program goes on (a held move is resumed)."""
        with self._continued:
            self.held = False
            self._continued.notify_all()
        resume = getattr(self.motion, "resume_held", None)
        if resume is not None:
            resume()  # the held move goes on to its destination

    def wait_continue(self, task: Task) -> None:
        """Block the robot task while the program is held; ASHalt when aborted."""
        with self._continued:
            while self.held and not task.aborted:
                self._continued.wait(0.05)
        if task.aborted:
            raise ASHalt()

    def load(self, module: A.Module) -> list[str]:
        """LOAD another file into memory: its programs are added, an existing program of
        the same name is never overwritten (returned in the list of programs skipped, as
        LOAD reports them); its data sections set their variables.
        """
        new = [n for n in module.programs if n not in self.module.programs]
        skipped = [n for n in module.programs if n in self.module.programs]
        for name in new:
            self.module.programs[name] = module.programs[name]
        keep = self.module
        self.module = module
        try:
            self._load_data()
        finally:
            self.module = keep
        self.codes.update(self.compiler.compile_all(set(new)))
        return skipped

    def delete(self, program: str) -> None:
        """DELETE a program from memory.

        Raises:
            ASRuntimeError: no such program, or a task is running it.
        """
        if program not in self.module.programs:
            raise ASRuntimeError(f"DELETE: program {program} is not loaded")
        for task in self.tasks.values():
            if task.running() and any(fr.code.program.name == program for fr in task.stack):
                raise ASRuntimeError(f"DELETE: program {program} is running in task "
                                     f"{task.name}; ABORT / PCABORT and KILL / PCKILL first")
        del self.module.programs[program]
        self.codes.pop(program, None)

    def stop(self) -> None:
        """Abort every task, brake the robot and close every socket."""
        with self._continued:
            self.held = False
            self._continued.notify_all()
        for task in list(self.tasks.values()):
            task.abort(hard=True)
        self.motion.brake()
        self.tcp.close_all()
        # a task that does not end is named, with every thread's stack
        join_or_dump([task.thread for task in list(self.tasks.values())
                      if task.thread is not threading.current_thread()], 2.0)

    def task_status(self, number: int) -> int:
        """TASK(n): 1 running, 2 held (robot program after HOLD), 0 not running
        (n = 1: robot program, 1001..1005: PC tasks)."""
        key = ROBOT if number == 1 else number - 1000
        task = self.tasks.get(key)
        if task is None or not task.running():
            return 0
        return 2 if key == ROBOT and self.held else 1

    def running(self, number: int) -> bool:
        task = self.tasks.get(number)
        return task is not None and task.running()

    def report_error(self, task: Task, err: ASError) -> None:
        self.errors.append(err)
        self.last_error = err.code or -1
        self.switches["ERROR"] = True
        log.error("AS task %s stopped: %s", task.name, err)
        if self.on_error is not None:
            self.on_error(err)
        if task.number == ROBOT:
            self.motion.brake()

    def task_ended(self, task: Task) -> None:
        log.debug("AS task %s (%s) ended", task.name, task.program)

    # --- services used by statements and functions ------------------------------------
    def signal(self, number: int) -> bool:
        return number in self.signals

    def set_signal(self, number: int) -> None:
        n = abs(number)
        if n in INPUT_SIGNALS:
            raise ASRuntimeError(f"signal {n} is an input; SIGNAL cannot set it")
        if n == 0:
            raise ASRuntimeError("signal number 0")
        if number > 0:
            self.signals.add(n)
        else:
            self.signals.discard(n)

    def timer(self, number: int) -> float:
        t = time.monotonic() - self.timers.get(number, self._t0)
        return f32(t) if self.single_precision else t

    def set_timer(self, number: int, value: float) -> None:
        self.timers[number] = time.monotonic() - value

    def switch(self, name: str) -> bool:
        if name not in self.switches:
            raise ASRuntimeError(f"SWITCH({name}) is not simulated",
                                 values={"known": sorted(self.switches)})
        value = self.switches[name]
        return bool(value() if callable(value) else value)

    def random(self) -> float:
        return self._random.random()

    def print_line(self, text: str) -> None:
        self.printed.append(text)
        self.output(text)

    # --- access for tests and the emulator --------------------------------------------
    def get(self, name: str, *index: int):
        """Return a global variable (``get("x")``, ``get("$buf", 1)``)."""
        key = name.lower() if not index else (name.lower(), tuple(index))
        return self.vals[key]

    def set(self, name: str, value, *index: int) -> None:
        key = name.lower() if not index else (name.lower(), tuple(index))
        self.vals[key] = value if isinstance(value, str) else float(value)


# --- control statements ---------------------------------------------------------------
def _c_twait(c: Compiler, st: A.Cmd):
    seconds = c.expr(st.args[0])

    def twait(fr):
        t = seconds(fr)
        if isinstance(t, str) or t < 0:
            raise ASRuntimeError(f"TWAIT needs a time >= 0 s, got {t!r}")
        fr.task.sleep(t)
    return twait


def _c_wait(c: Compiler, st: A.Cmd):
    cond = c.expr(st.args[0])

    def wait(fr):
        while not _bool(cond(fr)):
            fr.task.sleep(POLL)
    return wait


def _c_swait(c: Compiler, st: A.Cmd):
    sigs = [c.expr(a) for a in st.args]
    interp = c.interp

    def swait(fr):
        while True:
            ok = True
            for s in sigs:
                n = as_int("SWAIT signal", s(fr))
                if interp.signal(abs(n)) != (n > 0):
                    ok = False
            if ok:
                return
            fr.task.sleep(POLL)
    return swait


def _c_signal(c: Compiler, st: A.Cmd):
    sigs = [c.expr(a) for a in st.args]
    interp = c.interp

    def signal(fr):
        for s in sigs:
            interp.set_signal(as_int("SIGNAL number", s(fr)))
    return signal


def _c_pulse(c: Compiler, st: A.Cmd):
    sig = c.expr(st.args[0])
    dur = c.expr(st.args[1]) if len(st.args) > 1 else (lambda fr: 0.2)
    interp = c.interp

    def pulse(fr):
        n = as_int("PULSE signal", sig(fr))
        interp.set_signal(abs(n))
        t = threading.Timer(float(dur(fr)), lambda: interp.signals.discard(abs(n)))
        t.daemon = True
        t.start()
    return pulse


def _c_print(c: Compiler, st: A.Cmd):
    items = [c.expr(a) for a in st.args]
    interp = c.interp

    def print_(fr):
        text, _ = encode([i(fr) for i in items])
        interp.print_line(text)
    return print_


def _c_return(c: Compiler, st: A.Cmd):
    def return_(fr):
        fr.pc = len(fr.code.ins)
    return return_


def _c_timer(c: Compiler, st: A.Cmd):
    number, value = c.expr(st.args[0]), c.expr(st.args[1])
    interp = c.interp

    def timer(fr):
        v = value(fr)
        if isinstance(v, (str, FmtSpec)):
            raise ASRuntimeError(f"TIMER needs a number, got {v!r}")
        interp.set_timer(as_int("TIMER number", number(fr)), float(v))
    return timer


def _c_bits(c: Compiler, st: A.Cmd):
    start, count, value = (c.expr(a) for a in st.args)
    interp = c.interp

    def bits(fr):
        s, n = as_int("BITS start", start(fr)), as_int("BITS count", count(fr))
        v = as_int("BITS value", value(fr))
        if not 1 <= n <= 16 or not 0 <= v < (1 << n):
            raise ASRuntimeError(f"BITS {s},{n} = {v}: value outside 0..2^{n}-1 or count"
                                 " outside 1..16")
        for k in range(n):
            interp.set_signal(s + k if v >> k & 1 else -(s + k))
    return bits


def _c_execute(c: Compiler, st: A.Cmd):
    interp = c.interp
    program = st.opts["program"]
    task_expr = st.args[0]
    task = c.expr(task_expr) if task_expr is not None else (lambda fr: 1.0)
    cycles = c.expr(st.args[1])
    robot = st.keyword == "EXECUTE"

    def execute(fr):
        n = as_int("cycles", cycles(fr))
        if robot:
            interp.execute(program, n)
        else:
            interp.pcexecute(program, as_int("PC task", task(fr)), n)
    return execute


def _c_pcabort(c: Compiler, st: A.Cmd):
    """PCABORT / PCEND / PCKILL [n:] (no number: the task itself; from the robot program,
    PC task 1). PCABORT returns at once: the task stops after its current statement."""
    interp = c.interp
    task = c.expr(st.args[0]) if st.args[0] is not None else None
    kw = st.keyword

    def pcabort(fr):
        n = as_int("PC task", task(fr)) if task is not None else \
            (fr.task.number if fr.task.number != ROBOT else 1)
        if n not in PC_TASKS:
            raise ASRuntimeError(f"{kw}: PC task number {n} outside 1..5")
        if kw == "PCKILL":
            interp.pckill(n)
        elif kw == "PCEND":
            interp.pcend(n)
        elif n == fr.task.number:
            raise ASHalt()
        else:
            interp.abort(n, wait=0)
    return pcabort


def _c_ereset(c: Compiler, st: A.Cmd):
    interp = c.interp

    def ereset(fr):
        interp.switches["ERROR"] = False
        interp.last_error = 0
    return ereset


CONTROL_COMMANDS = {
    "TWAIT": _c_twait, "WAIT": _c_wait, "SWAIT": _c_swait, "SIGNAL": _c_signal,
    "PULSE": _c_pulse, "PRINT": _c_print, "TYPE": _c_print,
    "HALT": lambda c, st: halt, "STOP": lambda c, st: halt, "RETURN": _c_return,
    "TIMER": _c_timer, "UTIMER": _c_timer, "BITS": _c_bits, "PCEXECUTE": _c_execute,
    "EXECUTE": _c_execute, "PCABORT": _c_pcabort, "PCEND": _c_pcabort,
    "PCKILL": _c_pcabort, "ERESET": _c_ereset,
}
