"""Supervision of the cell's child processes: start in order, watch, stop in order.

Each child runs in its own session (a Ctrl-C at the terminal reaches only the supervisor,
which then stops the children in the order it chooses) and gets SIGTERM from the kernel if
the supervisor itself dies. Its output goes to ``<log_dir>/<name>.log``; the last lines are
kept to explain a death. A tool that starts children runs under :func:`stop_on_signals`, so
SIGINT and SIGTERM unwind it through the ``finally`` that stops them, and
:meth:`Supervisor.stop_all` finishes even if more signals arrive. No rclpy.

A child's exit is read without a lock and without reaping it first (:meth:`Child.poll`): an
exception that a signal handler raises in the middle (StopRequested, KeyboardInterrupt) can
never leave it unseen. ``Popen.poll`` holds a lock around its ``waitpid``, and such an
exception raised just after the lock's acquire keeps it held for good: every later
``wait(timeout)`` then times out and ``wait()`` blocks forever (CI: bringup's SIGINT came
inside it; sim_cell, long gone, "ignored SIGINT for 8 s, SIGTERM for 3 s", and bringup never
returned from its stop). A child still there at the SIGKILL is first asked for its threads'
stacks (:data:`ff_shutdown.stacks.DUMP_SIGNAL`), which go to its log and the supervisor's.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import logging
import os
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ff_shutdown.stacks import DUMP_SIGNAL
from ff_tools import priority as prio

log = logging.getLogger(__name__)
_PR_SET_PDEATHSIG = 1
_SIG_DFL = None   # signal(2)'s SIG_DFL, a null handler
KILL_WAIT = 10.0        # [s] a SIGKILLed child is reaped within this, or is named as stuck
DUMP_WAIT = 2.0         # [s] longest wait for a child's stack dump before its SIGKILL
DUMP_LINES = 400        # at most this many lines of a dump are repeated in our own log


class SupervisorError(RuntimeError):
    """A child that did not start, or died."""


class StopRequested(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived (raised by :func:`stop_on_signals` in the main thread).

    A KeyboardInterrupt, so code that already stops on Ctrl-C stops on SIGTERM alike.
    """


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_deferred: list[dict] = []     # the deferred stop_on_signals blocks now open (innermost last)


@contextlib.contextmanager
def stop_on_signals(deferred: bool = False):
    """Within the block, the first SIGINT or SIGTERM raises :class:`StopRequested`.

    Later ones are ignored, so a second Ctrl-C (or the SIGTERM a parent forwards after the
    terminal's SIGINT) cannot interrupt the clean-up that the first one started. The previous
    handlers come back on exit. Main thread only (Python runs signal handlers there).

    Args:
        deferred: the handler only records the signal, and :func:`check_stop` raises
            StopRequested where it is called: the supervisor's waits (:meth:`Child.
            wait_ready`, :meth:`Supervisor.start_all`, :meth:`Supervisor.check`) and the
            caller's own loop. Without it the handler raises wherever the main thread is,
            also inside the standard library between a lock's acquire and its release
            (CPython bpo-29988; ``logging``, ``threading.Event``, ``subprocess``): that lock
            then stays taken. A tool whose main thread only waits in such loops (bringup)
            defers; one that runs long blocking code of its own takes the immediate raise.

    Yields:
        The list of the signal numbers that arrived (the first one, then the ignored ones
        are not added).
    """
    requested: list[int] = []
    state = {"requested": requested, "raised": False}

    def handler(signum, _frame) -> None:
        if requested:
            log.warning("%s ignored: already stopping", signal.Signals(signum).name)
            return
        requested.append(signum)
        if not deferred:
            state["raised"] = True
            raise StopRequested(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, handler) for sig in _STOP_SIGNALS}
    if deferred:
        _deferred.append(state)
    try:
        yield requested
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        if deferred:
            _deferred.remove(state)


def check_stop() -> None:
    """Raise :class:`StopRequested` here if a deferred :func:`stop_on_signals` block got its
    first signal and has not raised it yet (a no-op outside such a block).

    Called from another thread it does nothing: the stop is the main thread's to raise.

    Raises:
        StopRequested: once per block, naming the signal.
    """
    if threading.current_thread() is not threading.main_thread():
        return
    for state in reversed(_deferred):
        if state["requested"] and not state["raised"]:
            state["raised"] = True
            raise StopRequested(signal.Signals(state["requested"][0]).name)


@contextlib.contextmanager
def _signals_held():
    # Stopping children must finish: SIGINT/SIGTERM are ignored meanwhile (main thread only).
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, signal.SIG_IGN) for sig in _STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)


@dataclass
class ChildSpec:
    """How to run one child.

    Attributes:
        name: short name used in messages and the log file name.
        argv: the command.
        ready_text: text the child prints once it serves ("" : ready when started).
        env: variables added to the supervisor's environment.
        stop_timeout: time allowed after SIGINT before SIGTERM, then SIGKILL [s].
        cwd: working directory (None: the supervisor's).
        priority: scheduling priority given to every thread of the child once it is ready
            (:mod:`ff_tools.priority`, with its fallback); None leaves it as started.
    """

    name: str
    argv: list[str]
    ready_text: str = ""
    env: dict[str, str] = field(default_factory=dict)
    stop_timeout: float = 8.0
    cwd: Path | None = None
    priority: prio.Setting | None = None


def _die_with_parent() -> None:
    # Runs in the child between fork and exec: ask for SIGTERM when the supervisor dies, and
    # start with the stop signals at their defaults. A supervisor started from a
    # non-interactive shell's `cmd &` has SIGINT ignored, exec keeps an ignored signal, and
    # Python then never installs its KeyboardInterrupt: the child would sit out the SIGINT
    # of every stop until the SIGTERM (signal() and sigprocmask() are safe after a fork).
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        libc.signal.argtypes, libc.signal.restype = (ctypes.c_int, ctypes.c_void_p), None
        for sig in _STOP_SIGNALS:
            libc.signal(sig, _SIG_DFL)
    except (OSError, AttributeError):
        pass
    signal.pthread_sigmask(signal.SIG_UNBLOCK, _STOP_SIGNALS)


def describe_exit(returncode: int | None) -> str:
    """Return "exit code N" or "killed by SIGNAME" for a Popen return code."""
    if returncode is None:
        return "running"
    if returncode < 0:
        try:
            return f"killed by {signal.Signals(-returncode).name}"
        except ValueError:
            return f"killed by signal {-returncode}"
    return f"exit code {returncode}"


class Child:
    """One supervised process (see :class:`ChildSpec`)."""

    def __init__(self, spec: ChildSpec, log_dir: Path, echo: bool = False) -> None:
        self.spec = spec
        self.log_path = Path(log_dir) / f"{spec.name}.log"
        self.echo = echo
        self.proc: subprocess.Popen | None = None
        self.tail: collections.deque[str] = collections.deque(maxlen=15)
        self.ready = threading.Event()
        self.starts = 0
        self.priority: prio.Applied | None = None   # what the last start's threads got
        self._reader: threading.Thread | None = None
        self._reaped = False

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc else None

    def start(self) -> None:
        """Start the process (again, after a death); output goes to the log file."""
        self.ready.clear()
        self.tail.clear()
        self.priority = None
        self._reaped = False
        env = dict(os.environ)
        env.update(self.spec.env)
        env["PYTHONUNBUFFERED"] = "1"
        self.proc = subprocess.Popen(
            self.spec.argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env,
            cwd=self.spec.cwd, start_new_session=True, preexec_fn=_die_with_parent)
        self.starts += 1
        if not self.spec.ready_text:
            self.ready.set()
        self._reader = threading.Thread(target=self._read, args=(self.proc,),
                                        name=f"{self.name}-output", daemon=True)
        self._reader.start()

    def _read(self, proc: subprocess.Popen) -> None:
        with open(self.log_path, "ab") as logfile:
            for raw in iter(proc.stdout.readline, b""):
                logfile.write(raw)
                logfile.flush()
                line = raw.decode(errors="replace").rstrip()
                self.tail.append(line)
                if self.echo:
                    print(f"[{self.name}] {line}", flush=True)
                if self.spec.ready_text and self.spec.ready_text in line:
                    self.ready.set()
        proc.stdout.close()

    def wait_ready(self, timeout: float) -> None:
        """Wait for the ready text, then give the child its spec's priority.

        The priority comes once the child is ready: its threads (DDS, executor, I/O) exist
        then, and threads it starts later inherit theirs. What it got (or why not) is in
        :attr:`priority` and the log.

        Raises:
            SupervisorError: the child died first, or ``timeout`` [s] passed.
        """
        deadline = time.monotonic() + timeout
        # No Event.wait here: an exception raised by a signal handler inside it can leave
        # the event's lock taken, and the reader thread then blocks on it for good.
        while not self.ready.is_set():
            check_stop()
            time.sleep(0.02)
            if self.ready.is_set():
                break
            if self.poll() is not None:
                raise SupervisorError(f"{self.name} died while starting: {self.reason()}")
            if time.monotonic() > deadline:
                raise SupervisorError(
                    f"{self.name} not ready after {timeout:.0f} s (no {self.spec.ready_text!r});"
                    f" last output: {self.last_lines()}")
        if self.spec.priority is not None and self.priority is None and self.alive():
            self.priority = prio.apply(self.proc.pid, self.spec.priority)
            (log.warning if self.priority.fallback else log.info)(
                "%s (pid %d) priority: %s", self.name, self.proc.pid,
                self.priority.describe())

    def poll(self) -> int | None:
        """Return the child's Popen-style return code, or None while it runs.

        Safe against an exception raised by a signal handler anywhere inside (see the module
        docstring): the exit status is read without reaping (``waitid`` ``WNOWAIT``) and
        stored before the child is reaped, and no lock is held.
        """
        proc = self.proc
        if proc is None:
            return None
        if proc.returncode is None:
            try:
                code = exit_status(proc.pid)
            except ChildProcessError:   # reaped by Popen itself (a caller's proc.wait())
                return proc.returncode
            if code is None:
                return None
            proc.returncode = code      # Popen's own wait()/poll() return it from now on
        if not self._reaped:
            with contextlib.suppress(ChildProcessError):
                os.waitpid(proc.pid, os.WNOHANG)
            self._reaped = True
        return proc.returncode

    def wait(self, timeout: float) -> int | None:
        """Wait up to ``timeout`` [s] for the child to end; its return code, None if not."""
        deadline = time.monotonic() + timeout
        delay = 0.001
        while (code := self.poll()) is None:
            left = deadline - time.monotonic()
            if left <= 0.0:
                return None
            time.sleep(min(delay, left))
            delay = min(2.0 * delay, 0.02)
        return code

    def output(self) -> str:
        """Return everything the child wrote so far (its log file)."""
        if self._reader is not None and self.poll() is not None:
            self._reader.join(1.0)
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return ""

    def wait_for_output(self, text: str, timeout: float = 20.0) -> bool:
        """Wait until ``text`` appears in the output; False on timeout or exit without it."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if text in self.output():
                return True
            if not self.alive():
                return text in self.output()
            time.sleep(0.05)
        return False

    def signal(self, sig: int) -> None:
        """Send ``sig`` to the child itself (not its group), if it still runs."""
        if self.poll() is None and self.proc is not None:   # not reaped: the pid is its
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.proc.pid, sig)

    def alive(self) -> bool:
        return self.proc is not None and self.poll() is None

    def last_lines(self, count: int = 5) -> str:
        if self._reader is not None and self.poll() is not None:
            self._reader.join(1.0)  # drain what the child wrote before it died
        lines = [line for line in self.tail if line.strip()][-count:]
        return " | ".join(lines) if lines else "(no output)"

    def reason(self) -> str:
        """Return why the child ended: exit status and its last output lines."""
        return f"{describe_exit(self.poll())}; last output: {self.last_lines()}"

    def stop(self, timeout: float | None = None) -> int | None:
        """Stop the child: SIGINT, then SIGTERM, then SIGKILL of its process group.

        Before the SIGKILL, a child that catches :data:`DUMP_SIGNAL` is asked for its
        threads' stacks: they go to its log, and are repeated in this module's log (a
        supervisor's output then says where the child was stuck). A child that was running
        and ends otherwise than with 0 has what it wrote since the SIGINT repeated there
        too (e.g. the stacks of its own clean-up limit, ``ff_shutdown``).

        Args:
            timeout: time allowed after SIGINT [s] (default: the spec's ``stop_timeout``).

        Returns:
            The return code (negative: the signal that ended it); None if never started,
            or still not reaped :data:`KILL_WAIT` s after its SIGKILL (logged as an error).
        """
        if self.proc is None:
            return None
        first = self.spec.stop_timeout if timeout is None else timeout
        running, since, dumped = self.poll() is None, _size(self.log_path), False
        for sig, wait in ((signal.SIGINT, first), (signal.SIGTERM, 3.0)):
            if self.poll() is not None:
                break
            self.signal(sig)
            if self.wait(wait) is None:
                log.warning("%s ignored %s for %.0f s", self.name, sig.name, wait)
        if self.poll() is None:
            dumped = self.dump_stacks()
            log.warning("%s killed", self.name)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, signal.SIGKILL)  # the child and anything it started
        code = self.wait(KILL_WAIT)
        if code is None:
            log.error("%s (pid %d) not gone %.0f s after SIGKILL: %s", self.name,
                      self.proc.pid, KILL_WAIT, process_state(self.proc.pid))
        if self._reader is not None:
            self._reader.join(2.0)
        if running and code not in (0, None) and not dumped:
            log.warning("%s ended at its stop with %s; its output since the SIGINT:\n%s",
                        self.name, describe_exit(code), self._output_since(since))
        return code

    def _output_since(self, offset: int) -> str:
        """The last :data:`DUMP_LINES` lines the child wrote past ``offset`` [bytes]."""
        try:
            with open(self.log_path, "rb") as logfile:
                logfile.seek(offset)
                lines = logfile.read().decode(errors="replace").splitlines()
        except OSError as err:
            return f"(log not readable: {err})"
        return "\n".join(lines[-DUMP_LINES:]) or "(nothing written)"

    def dump_stacks(self, wait: float = DUMP_WAIT) -> bool:
        """Ask the child for its threads' stacks (:data:`DUMP_SIGNAL`), if it catches it.

        Waits until its log stops growing (at most ``wait`` [s]), then repeats the dump in
        this module's log. Returns False, sending nothing, to a child that does not catch the
        signal (it would end it) or that has ended.
        """
        if self.poll() is not None or not catches(self.proc.pid, DUMP_SIGNAL):
            return False
        start = _size(self.log_path)
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.proc.pid, DUMP_SIGNAL)
        deadline = time.monotonic() + wait
        size, still_since = start, time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.05)
            now_size = _size(self.log_path)
            if now_size != size:
                size, still_since = now_size, time.monotonic()
            elif size > start and time.monotonic() - still_since >= 0.2:
                break
        log.warning("%s (pid %d) threads' stacks (also in %s):\n%s", self.name,
                    self.proc.pid, self.log_path, self._output_since(start))
        return True


def exit_status(pid: int) -> int | None:
    """Return how child ``pid`` ended as a Popen return code, None while it runs.

    The child is not reaped (``WNOWAIT``): asking again gives the same answer.

    Raises:
        ChildProcessError: ``pid`` is no (longer a) child of this process.
    """
    info = os.waitid(os.P_PID, pid, os.WEXITED | os.WNOHANG | os.WNOWAIT)
    if info is None:
        return None
    return info.si_status if info.si_code == os.CLD_EXITED else -info.si_status


def catches(pid: int, sig: int) -> bool:
    """Return True if process ``pid`` has a handler for ``sig`` (its SigCgt in /proc)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) >> (int(sig) - 1) & 1)
    except (OSError, ValueError, IndexError):
        pass
    return False


def process_state(pid: int) -> str:
    """Return the state line of /proc/<pid>/status (e.g. "D (disk sleep)"), or why not."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("State:"):
                return "state " + line.split(":", 1)[1].strip()
    except OSError as err:
        return f"no /proc entry ({err.strerror})"
    return "state unknown"


def _size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def wait_until(predicate, timeout: float, interval: float = 0.02) -> bool:
    """Poll ``predicate`` until it is true (True) or ``timeout`` [s] passes (its last value).

    A deferred stop (:func:`stop_on_signals`) raises here (:func:`check_stop`) within
    ``interval``; so ``wait_until(event.is_set, t)`` is the ``event.wait(t)`` of a tool's main
    thread that stays responsive to Ctrl-C without a raise inside the event's lock.
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        check_stop()
        if predicate():
            return True
        time.sleep(max(0.0, min(interval, deadline - time.monotonic())))
    return bool(predicate())


def pause(seconds: float, interval: float = 0.02) -> None:
    """``time.sleep(seconds)`` that a deferred stop (:func:`check_stop`) ends within
    ``interval``."""
    wait_until(lambda: False, seconds, interval)


def spawn(argv: list[str], log_path: Path, env: dict[str, str] | None = None,
          cwd: Path | None = None, stop_timeout: float = 10.0) -> Child:
    """Start one supervised process whose output goes to ``log_path``; return it.

    Stop it with :meth:`Child.stop` (SIGINT, SIGTERM, then SIGKILL of its group).
    """
    log_path = Path(log_path)
    log_path.parent.mkdir(parents=True, exist_ok=True)
    spec = ChildSpec(log_path.stem, list(argv), env=dict(env or {}), stop_timeout=stop_timeout,
                     cwd=cwd)
    child = Child(spec, log_path.parent)
    child.start()
    return child


class Supervisor:
    """Start children in order, report deaths, restart them if allowed, stop them in order.

    Args:
        specs: the children, in start order.
        log_dir: folder for the ``<name>.log`` files (created).
        restart: restart a child that dies instead of failing.
        max_restarts: restarts allowed per child before failing anyway.
        echo: copy every child's output to stdout with a ``[name]`` prefix.
    """

    def __init__(self, specs: list[ChildSpec], log_dir: Path, restart: bool = False,
                 max_restarts: int = 3, echo: bool = False) -> None:
        Path(log_dir).mkdir(parents=True, exist_ok=True)
        self.log_dir = Path(log_dir)
        self.children = [Child(spec, self.log_dir, echo) for spec in specs]
        self.restart = restart
        self.max_restarts = max_restarts

    def child(self, name: str) -> Child:
        return next(c for c in self.children if c.name == name)

    def start_all(self, ready_timeout: float = 60.0, on_start=None) -> None:
        """Start each child and wait until it is ready before starting the next.

        Raises:
            SupervisorError: a child died or was not ready in time.
        """
        for child in self.children:
            check_stop()
            child.start()
            if on_start is not None:
                on_start(child)
            child.wait_ready(ready_timeout)

    def check(self, ready_timeout: float = 60.0, on_event=None) -> list[str]:
        """Look for dead children; restart them when allowed; return what happened.

        Args:
            on_event: called with each event line as it happens (before a restart is tried,
                so the death is told even if the restart fails).

        Raises:
            SupervisorError: a child died and may not be restarted (restarts off, or its
                ``max_restarts`` used up), naming the child, its exit and its last output.
        """
        check_stop()
        events: list[str] = []

        def tell(line: str) -> None:
            events.append(line)
            if on_event is not None:
                on_event(line)

        for child in self.children:
            if child.proc is None or child.alive():
                continue
            reason = child.reason()
            if not self.restart:
                raise SupervisorError(f"{child.name} (pid {child.pid}) died: {reason}")
            if child.starts > self.max_restarts:
                raise SupervisorError(
                    f"{child.name} (pid {child.pid}) died: {reason}; not restarted: "
                    f"{self.max_restarts} restarts used up")
            tell(f"{child.name} (pid {child.pid}) died: {reason}; restarting "
                 f"({child.starts}/{self.max_restarts})")
            child.start()
            child.wait_ready(ready_timeout)
            tell(f"{child.name} restarted (pid {child.pid})" + (
                f", priority {child.priority.describe()}" if child.priority else ""))
        return events

    def stop_all(self, order: list[str] | None = None) -> dict[str, int | None]:
        """Stop every child, in ``order`` (names) first, then the rest in reverse start order."""
        names = list(order or [])
        names += [c.name for c in reversed(self.children) if c.name not in names]
        codes = {}
        with _signals_held():
            for name in names:
                try:
                    child = self.child(name)
                except StopIteration:
                    continue
                codes[name] = child.stop()
        return codes
