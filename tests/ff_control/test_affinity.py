"""ff_control's CPU pinning (ff_control.affinity, parameter pin_cpu): the setting, the CPU it
names, and real threads of a real process pinned (a child process: pytest's own stays free).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from ff_control import affinity
from ff_control.errors import ParameterError
from ff_control.params import defaults, validate


@pytest.mark.parametrize("setting", ["", "last", "0", "3", "12"])
def test_valid_settings_pass_the_pure_check(setting):
    assert affinity.check_setting(setting) == setting
    assert validate({"pin_cpu": setting}).pin_cpu == setting


@pytest.mark.parametrize("setting", ["-1", "first", "1,2", " 1", "1.0", "٣"])
def test_invalid_settings_are_refused_with_the_value_and_what_is_expected(setting):
    with pytest.raises(ParameterError, match=r"pin_cpu = .*expected '' \(not pinned\), "
                                             r"'last' or a CPU number"):
        validate({"pin_cpu": setting})


def test_the_default_pins_nothing():
    # Pinned, ff_control's threads at SCHED_FIFO (bringup's default) share one core without
    # time slices: opted into, never the default (session 10 review N1).
    assert defaults()["pin_cpu"] == ""


def test_resolve_names_the_cpu_or_none_and_refuses_one_the_process_may_not_use():
    assert affinity.resolve("", {0, 1}) is None
    assert affinity.resolve("last", {0, 1}) == 1
    assert affinity.resolve("last", {0, 2, 5}) == 5
    assert affinity.resolve("0", {0, 1}) == 0
    with pytest.raises(ParameterError, match=r"CPU 4 is not one this process may run on "
                                             r"\(\[0, 1\]\)"):
        affinity.resolve("4", {0, 1})
    with pytest.raises(ParameterError, match="no CPU at all"):
        affinity.resolve("last", set())


CHILD = textwrap.dedent("""
    import json, os, sys, threading
    from ff_control import affinity
    stop = threading.Event()
    before = threading.Thread(target=stop.wait, daemon=True)
    before.start()                                   # a thread that exists before the pin
    cpu = affinity.pin(sys.argv[1])
    child_of = {}
    def starter():                                   # a pinned thread starting another one
        t = threading.Thread(target=stop.wait, daemon=True); t.start(); child_of["t"] = t
        stop.wait()
    after = threading.Thread(target=starter, daemon=True)
    after.start()
    while "t" not in child_of:
        pass
    tids = [int(t) for t in os.listdir("/proc/self/task")]
    print(json.dumps({"cpu": cpu, "threads": {t: sorted(os.sched_getaffinity(t))
                                               for t in tids}}))
    stop.set()
""")


def _run_child(setting: str) -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, setting], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="one CPU: pinning changes nothing")
def test_pin_moves_every_thread_of_the_process_and_later_threads_inherit_it():
    allowed = sorted(os.sched_getaffinity(0))
    report = _run_child("last")
    assert report["cpu"] == allowed[-1]
    assert len(report["threads"]) == 4               # main, before, after and its child
    assert all(cpus == [allowed[-1]] for cpus in report["threads"].values()), report
    report = _run_child(str(allowed[0]))
    assert all(cpus == [allowed[0]] for cpus in report["threads"].values()), report


def test_not_pinned_leaves_every_thread_where_it_was():
    allowed = sorted(os.sched_getaffinity(0))
    report = _run_child("")
    assert report["cpu"] is None
    assert all(cpus == allowed for cpus in report["threads"].values()), report


def test_a_cpu_the_system_refuses_is_a_parameter_error_naming_it(monkeypatch):
    # The CPU passed resolve() but sched_setaffinity refuses it (a cpuset changed since,
    # EINVAL): ff_control must refuse to start (ParameterError: exit 2), not crash (exit 3).
    import errno

    calls = []

    def refuse(tid, cpus):
        calls.append((tid, cpus))
        raise OSError(errno.EINVAL, "Invalid argument")

    monkeypatch.setattr(affinity.os, "sched_setaffinity", refuse)
    cpu = max(os.sched_getaffinity(0))
    with pytest.raises(ParameterError, match=rf"pin_cpu = 'last': thread \d+ could not be "
                                             rf"pinned to CPU {cpu}: .*Invalid argument") as err:
        affinity.pin("last")
    assert isinstance(err.value.__cause__, OSError) and len(calls) == 1


MAIN_REFUSED = textwrap.dedent("""
    import errno, os, sys
    def refuse(tid, cpus):
        raise OSError(errno.EINVAL, "Invalid argument")
    os.sched_setaffinity = refuse
    from ff_control.node import main
    sys.exit(main(["--ros-args", "-p", "pin_cpu:=last"]))
""")


def test_ff_control_refuses_to_start_when_its_cpu_cannot_be_pinned(ros_domain_id):
    proc = subprocess.run([sys.executable, "-c", MAIN_REFUSED], capture_output=True,
                          text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 2, out
    assert "ff_control: refusing to start: pin_cpu = 'last': thread" in out, out
    assert "crashed" not in out, out
