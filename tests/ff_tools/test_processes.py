"""ff_tools.processes: a crashed child is named with its exit and last output; restart policy;
signals turn into one StopRequested and cannot interrupt the stop."""

from __future__ import annotations

import contextlib
import logging
import os
import shutil
import signal
import sys
import threading

import pytest

from ff_shutdown.stacks import DUMP_SIGNAL
from ff_tools.processes import (
    Child,
    ChildSpec,
    StopRequested,
    Supervisor,
    SupervisorError,
    catches,
    check_stop,
    exit_status,
    pause,
    stop_on_signals,
)
from support import pid_gone, wait_until

CRASHING = ("import sys, time\n"
            "print('worker ready', flush=True)\n"
            "time.sleep(0.5)\n"
            "raise KeyError('goal handle 7')\n")


def _crashing(name: str = "worker") -> ChildSpec:
    return ChildSpec(name, [sys.executable, "-c", CRASHING], "worker ready")


def _check_until_it_raises(supervisor: Supervisor, **kwargs) -> None:
    def never() -> bool:
        supervisor.check(**kwargs)        # raises SupervisorError once it gives up
        return False

    wait_until(never, 60.0, 0.05)


def test_a_crash_after_ready_stops_naming_the_child_its_exit_and_its_traceback(tmp_path):
    sleeper = ChildSpec("sleeper", [sys.executable, "-c", "import time\nprint('ok')\n"
                                    "time.sleep(60)"], "ok")
    supervisor = Supervisor([sleeper, _crashing()], tmp_path)
    supervisor.start_all(ready_timeout=20)
    worker_pid = supervisor.child("worker").pid
    try:
        with pytest.raises(SupervisorError) as err:
            _check_until_it_raises(supervisor)
        text = str(err.value)
        assert f"worker (pid {worker_pid}) died: exit code 1" in text
        assert "KeyError: 'goal handle 7'" in text
    finally:
        sleeper_pid = supervisor.child("sleeper").pid
        supervisor.stop_all()
    assert pid_gone(sleeper_pid) and pid_gone(worker_pid)


def test_restart_policy_restarts_then_gives_up_after_max_restarts(tmp_path):
    supervisor = Supervisor([_crashing()], tmp_path, restart=True, max_restarts=2)
    supervisor.start_all(ready_timeout=20)
    events: list[str] = []
    try:
        with pytest.raises(SupervisorError, match="2 restarts used up") as err:
            _check_until_it_raises(supervisor, ready_timeout=20, on_event=events.append)
        assert "KeyError: 'goal handle 7'" in str(err.value)
    finally:
        supervisor.stop_all()
    died = [e for e in events if "died: exit code 1" in e]
    restarted = [e for e in events if "restarted (pid" in e]
    assert len(died) == 2 and len(restarted) == 2, events
    assert "restarting (1/2)" in died[0] and "restarting (2/2)" in died[1]
    assert supervisor.child("worker").starts == 3


def test_first_signal_raises_stop_requested_later_ones_are_ignored():
    previous = signal.getsignal(signal.SIGTERM)
    with pytest.raises(StopRequested, match="SIGTERM"), stop_on_signals() as requested:
        os.kill(os.getpid(), signal.SIGTERM)
        threading.Event().wait(5.0)         # the handler raises here
    assert signal.getsignal(signal.SIGTERM) is previous
    with stop_on_signals() as requested:
        try:
            os.kill(os.getpid(), signal.SIGINT)
            threading.Event().wait(5.0)
        except StopRequested:
            os.kill(os.getpid(), signal.SIGTERM)   # during the clean-up: ignored
            os.kill(os.getpid(), signal.SIGINT)
            threading.Event().wait(0.2)
    assert requested == [signal.SIGINT]


def test_stop_all_finishes_when_signals_arrive_meanwhile(tmp_path):
    # A child that takes 1 s to stop; SIGINT to this process meanwhile must not cut it short.
    slow = ChildSpec("slow", [sys.executable, "-c",
                              "import signal, time\n"
                              "signal.signal(signal.SIGINT, lambda *a: (time.sleep(1.0), "
                              "exit(0)))\n"
                              "print('up', flush=True)\n"
                              "time.sleep(60)"], "up")
    supervisor = Supervisor([slow], tmp_path)
    supervisor.start_all(ready_timeout=20)
    pid = supervisor.child("slow").pid
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    with stop_on_signals():
        timer.start()
        codes = supervisor.stop_all()
    timer.join()
    assert codes == {"slow": 0}
    assert pid_gone(pid)


# -- a signal's exception in the middle of the supervisor's own calls ---------------------------

class _Alarm(Exception):
    """What a signal handler raises at whatever bytecode the main thread is at."""


def _raise_alarm(_signum, _frame) -> None:
    raise _Alarm


def _poll_under_alarms(child, rounds: int) -> None:
    # Each round: an alarm 0.2-1.8 ms ahead, and child.alive() in a loop until its exception
    # lands somewhere inside (the handler runs at the next bytecode boundary of this thread).
    previous = signal.signal(signal.SIGALRM, _raise_alarm)
    try:
        for k in range(rounds):
            try:
                signal.setitimer(signal.ITIMER_REAL, 0.0002 + 0.0002 * (k % 9))
                while True:
                    child.alive()
            except _Alarm:
                pass
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)


def _stop_in_thread(child, timeout: float) -> list:
    result: list = []
    stopper = threading.Thread(target=lambda: result.append(child.stop(timeout)), daemon=True)
    stopper.start()
    stopper.join(30.0)      # Popen.wait() behind a lock left taken would block for ever
    return result


def test_an_exception_raised_inside_poll_never_hides_the_childs_exit(tmp_path):
    # CI (bringup): the SIGINT's StopRequested came inside Popen.poll, just after it took
    # its waitpid lock; the lock stayed taken, sim_cell (long gone) "ignored SIGINT for 8 s,
    # SIGTERM for 3 s", and bringup then waited for ever. Here the exception lands at every
    # point of Child.poll, while the child runs and as it exits: its exit code still comes.
    spec = ChildSpec("worker", [sys.executable, "-c", "import time\nprint('up', flush=True)\n"
                                "time.sleep(0.4)\nraise SystemExit(3)"], "up")
    child = Child(spec, tmp_path)
    child.start()
    try:
        child.wait_ready(20.0)
        _poll_under_alarms(child, 1500)       # ~1.5 s: over the exit at 0.4 s
        assert wait_until(lambda: child.poll() is not None, 10.0), "exit never seen"
        assert child.poll() == 3 and not child.alive()
        assert _stop_in_thread(child, 5.0) == [3]
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(child.pid, signal.SIGKILL)
    assert pid_gone(child.pid)


def test_an_exception_raised_inside_poll_does_not_slow_the_stop_of_a_running_child(tmp_path):
    spec = ChildSpec("sleeper", [sys.executable, "-c", "import time\nprint('up', flush=True)\n"
                                 "time.sleep(60)"], "up")
    child = Child(spec, tmp_path)
    child.start()
    try:
        child.wait_ready(20.0)
        _poll_under_alarms(child, 500)
        assert child.alive()
        # the SIGINT ends it (its KeyboardInterrupt), not the SIGKILL
        assert _stop_in_thread(child, 10.0) == [-signal.SIGINT]
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(child.pid, signal.SIGKILL)
    assert "KeyboardInterrupt" in child.output()


def test_a_child_stops_on_sigint_though_the_supervisor_was_started_with_it_ignored(tmp_path):
    # A non-interactive shell's `bringup &` starts it with SIGINT ignored; exec keeps that,
    # and a plain Python child then never raises KeyboardInterrupt: each stop waited out the
    # SIGINT's timeout. The child starts with the stop signals at their defaults.
    spec = ChildSpec("sleeper", [sys.executable, "-c", "import time\nprint('up', flush=True)\n"
                                 "time.sleep(60)"], "up")
    child = Child(spec, tmp_path)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        child.start()
    finally:
        signal.signal(signal.SIGINT, previous)
    try:
        child.wait_ready(20.0)
        with open(f"/proc/{child.pid}/status") as status:
            ignored = int(next(ln for ln in status if ln.startswith("SigIgn:")).split()[1], 16)
        assert not ignored & (1 << (signal.SIGINT - 1)), "the child inherited SIGINT ignored"
        assert _stop_in_thread(child, 10.0) == [-signal.SIGINT]
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(child.pid, signal.SIGKILL)
    assert "KeyboardInterrupt" in child.output()


def test_a_deferred_stop_raises_at_the_supervisors_wait_not_in_the_handler(tmp_path):
    never = ChildSpec("never", [sys.executable, "-c", "import time\ntime.sleep(60)"], "ready")
    supervisor = Supervisor([never], tmp_path)
    reached = []
    try:
        with pytest.raises(StopRequested, match="SIGINT"), \
                stop_on_signals(deferred=True) as requested:
            os.kill(os.getpid(), signal.SIGINT)
            threading.Event().wait(0.2)     # the handler does not raise in here ...
            reached.append("after the wait")
            os.kill(os.getpid(), signal.SIGTERM)     # ... later signals are ignored ...
            threading.Event().wait(0.2)
            reached.append("after the second")
            supervisor.start_all(ready_timeout=20)   # ... the supervisor raises it
    finally:
        codes = supervisor.stop_all()
    assert reached == ["after the wait", "after the second"]
    assert requested == [signal.SIGINT]
    assert codes == {"never": None}     # raised before the child started
    check_stop()                        # outside the block: nothing to raise


def test_a_deferred_stop_ends_a_wait_for_a_child_that_is_not_ready(tmp_path):
    # coreutils' sleep, not a Python child: under load a Python interpreter may still be
    # starting when the stop's SIGINT comes, and then exits 1 from its KeyboardInterrupt.
    never = ChildSpec("never", [shutil.which("sleep") or "/bin/sleep", "60"], "ready")
    supervisor = Supervisor([never], tmp_path)
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM))
    try:
        with pytest.raises(StopRequested, match="SIGTERM"), stop_on_signals(deferred=True):
            timer.start()
            supervisor.start_all(ready_timeout=60)
    finally:
        timer.join()
        pid = supervisor.child("never").pid
        codes = supervisor.stop_all()
    assert codes == {"never": -signal.SIGINT}       # it was running: stopped by the SIGINT
    assert pid_gone(pid)


def test_a_deferred_stop_ends_a_tools_pause_and_event_wait_but_never_raises_in_a_thread():
    done = threading.Event()
    thread_saw: list[BaseException] = []

    def worker() -> None:       # a worker thread's wait: the stop is not its to raise
        try:
            wait_until(done.is_set, 60.0)
        except BaseException as err:  # noqa: BLE001 - any raise here is the failure
            thread_saw.append(err)

    thread = threading.Thread(target=worker)
    timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGINT))
    reached = []
    try:
        with stop_on_signals(deferred=True):
            thread.start()
            timer.start()
            with pytest.raises(StopRequested, match="SIGINT"):
                pause(60.0)                     # a tool's time.sleep: ends at the signal
            reached.append("pause")
            timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGTERM))
            timer.start()
            assert not wait_until(done.is_set, 0.6)    # later signals are ignored
            reached.append("wait")
    finally:
        timer.join()
        done.set()
        thread.join(10.0)
    assert reached == ["pause", "wait"]
    assert not thread.is_alive() and thread_saw == []


STUCK = ("import signal, sys, time\n"
         "from ff_shutdown.stacks import enable_stack_dumps\n"
         "enable_stack_dumps()\n"
         "for sig in (signal.SIGINT, signal.SIGTERM):\n"
         "    signal.signal(sig, signal.SIG_IGN)\n"
         "def stuck_in_its_cleanup():\n"
         "    print('stuck', flush=True)\n"
         "    while True:\n"
         "        time.sleep(0.05)\n"
         "stuck_in_its_cleanup()\n")


def test_a_child_that_ignores_the_stop_gives_its_stacks_before_the_sigkill(tmp_path, caplog):
    child = Child(ChildSpec("stuck", [sys.executable, "-c", STUCK], "stuck"), tmp_path)
    child.start()
    try:
        child.wait_ready(20.0)
        assert catches(child.pid, DUMP_SIGNAL)
        with caplog.at_level(logging.WARNING, logger="ff_tools.processes"):
            code = child.stop(0.5)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(child.pid, signal.SIGKILL)
    assert code == -signal.SIGKILL
    out = child.output()
    assert "most recent call first" in out and "in stuck_in_its_cleanup" in out, out
    said = caplog.text
    assert "stuck ignored SIGINT" in said and "stuck ignored SIGTERM" in said, said
    assert "threads' stacks" in said and "in stuck_in_its_cleanup" in said, said


def test_a_child_without_the_dump_handler_gets_no_dump_signal(tmp_path):
    plain = STUCK.replace("enable_stack_dumps()\n", "")
    child = Child(ChildSpec("plain", [sys.executable, "-c", plain], "stuck"), tmp_path)
    child.start()
    try:
        child.wait_ready(20.0)
        assert not catches(child.pid, DUMP_SIGNAL)
        assert not child.dump_stacks()
        assert child.alive()                # SIGUSR1 would have ended it
        code = child.stop(0.3)
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(child.pid, signal.SIGKILL)
    assert code == -signal.SIGKILL          # by the SIGKILL, not by SIGUSR1


def test_exit_status_is_read_without_reaping_the_child(tmp_path):
    child = Child(ChildSpec("quick", [sys.executable, "-c", "raise SystemExit(7)"]), tmp_path)
    child.start()
    assert wait_until(lambda: exit_status(child.pid) is not None, 20.0)
    assert exit_status(child.pid) == 7 and exit_status(child.pid) == 7     # still there
    assert child.poll() == 7
    with pytest.raises(ChildProcessError):
        exit_status(child.pid)              # reaped by the poll
    assert child.poll() == 7 and child.proc.wait(1.0) == 7


def test_a_child_that_fails_its_stop_has_its_last_words_in_the_supervisors_log(tmp_path, caplog):
    # As a node whose own clean-up limit fired: stacks on its output, exit 1.
    failing = ("import signal, sys, time\n"
               "def on_int(*_):\n"
               "    print('clean-up stuck in join of d71-tick', flush=True)\n"
               "    sys.exit(1)\n"
               "signal.signal(signal.SIGINT, on_int)\n"
               "print('earlier output', flush=True)\n"
               "print('up', flush=True)\n"
               "time.sleep(60)\n")
    child = Child(ChildSpec("failing", [sys.executable, "-c", failing], "up"), tmp_path)
    child.start()
    child.wait_ready(20.0)
    with caplog.at_level(logging.WARNING, logger="ff_tools.processes"):
        code = child.stop(10.0)
    assert code == 1
    said = caplog.text
    assert "failing ended at its stop with exit code 1" in said, said
    assert "clean-up stuck in join of d71-tick" in said and "earlier output" not in said, said
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="ff_tools.processes"):
        assert child.stop() == 1            # already ended: nothing more to say
    assert caplog.text == ""
