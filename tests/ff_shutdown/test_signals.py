"""ff_shutdown.signals: a real node process (tests/procs/stop_signals_child.py) stopped by
real signals: the signal only sets the flag (the spin loop ends, the context stays up for
the clean-up), later signals are ignored, and a stuck clean-up ends at the time limit with
every thread's stack on the output."""

from __future__ import annotations

import signal
import sys

import pytest

from support import ROOT

pytestmark = pytest.mark.integration    # a real rclpy process

CHILD = [sys.executable, str(ROOT / "tests/procs/stop_signals_child.py")]


def test_a_signal_ends_the_spin_and_a_second_one_does_not_cut_the_cleanup(processes):
    child = processes([*CHILD, "30"], name="child")
    assert child.wait_for_output("child ready", 30.0), child.output()
    child.signal(signal.SIGINT)
    assert child.wait_for_output("cleaning up", 10.0), child.output()
    child.signal(signal.SIGTERM)    # a supervisor's second signal, during the clean-up
    code = child.proc.wait(10.0)
    out = child.output()
    assert code == 0, out
    assert "stopped by SIGINT; context ok: True; timer ran: True" in out, out
    assert "clean exit" in out and "Traceback" not in out, out


def test_a_stuck_cleanup_ends_at_the_limit_with_the_stacks(processes):
    first = signal.SIGTERM
    child = processes([*CHILD, "1.0", "hang"], name="child")
    assert child.wait_for_output("child ready", 30.0), child.output()
    child.signal(first)
    assert child.wait_for_output("cleaning up", 10.0), child.output()
    child.signal(signal.SIGINT)     # ignored: the clean-up is not cut by a KeyboardInterrupt
    code = child.proc.wait(20.0)
    out = child.output()
    assert code == 1, out
    assert f"stopped by {first.name}; context ok: True" in out, out
    assert "Timeout" in out and "in stuck_cleanup" in out, out
    assert "KeyboardInterrupt" not in out and "clean exit" not in out, out
