"""Every node process of the cell: its stop path and its stack dump, as real processes.

A node's stop must not depend on where its main thread was when the signal came: a signal
only sets a flag (ff_shutdown.StopSignals), never raises into rclpy or the thread pool
(rclpy's own handler did: a KeyboardInterrupt inside a lock's critical section, or the
context shut down while a message was being taken). A node that still hangs gives every
thread's stack on SIGUSR1 (ff_shutdown.stacks), which the supervisor asks for before it
kills it.
"""

from __future__ import annotations

import signal
import socket
import time

import pytest

from ff_shutdown.stacks import DUMP_SIGNAL
from ff_tools.processes import catches
from support import CellPorts, cell_children, free_port, node_argv

pytestmark = pytest.mark.integration


def test_every_node_of_the_cell_gives_its_stacks_on_sigusr1_and_goes_on(cell):
    procs = cell.procs
    assert {"sim_cell", "kawasaki_bridge", "netft_node", "ff_control",
            "state_publisher"} <= set(procs)
    for name, child in procs.items():
        assert catches(child.pid, DUMP_SIGNAL), f"{name} does not catch {DUMP_SIGNAL.name}"
    for name, child in procs.items():
        before = len(child.output())
        assert child.dump_stacks(), name
        dump = child.output()[before:]
        assert "(most recent call first)" in dump and " in main\n" in dump, (name, dump)
        assert child.alive(), f"{name} ended on {DUMP_SIGNAL.name}: {child.reason()}"
    sim = procs["sim_cell"].output()
    assert "in _tick_loop" in sim and "in spin_once" in sim, sim[-4000:]


def test_sim_cell_stops_on_its_flag_and_a_second_signal_does_not_cut_the_cleanup(processes):
    ports = [free_port(), free_port(), free_port()]
    sim = processes(node_argv("sim_cell", params={"noise": False}, extra=[
        "--d71-port", str(ports[0]), "--netft-port", str(ports[1]),
        "--http-port", str(ports[2])]), name="sim_cell")
    assert sim.wait_for_output("sim_cell ready", 30), sim.output()
    sim.signal(signal.SIGINT)
    assert sim.wait_for_output("SIGINT: stopping", 10.0), sim.output()
    sim.signal(signal.SIGTERM)          # a supervisor's second signal: ignored
    code = sim.wait(20.0)
    out = sim.output()
    assert code == 0, out
    assert "Traceback" not in out and "KeyboardInterrupt" not in out, out
    with pytest.raises(OSError):        # the emulators' sockets are closed
        socket.create_connection(("127.0.0.1", ports[0]), timeout=2.0).close()


def test_a_stop_during_the_imports_ends_every_node_at_once_with_0_and_no_traceback(
        processes, tmp_path):
    # Each node as bringup starts it. Once SIGTERM is caught (Python's own SIGINT handler is
    # there from the start; SIGTERM is caught only by ff_shutdown's flag) the node is still in
    # its imports (rclpy, numpy, scipy, pinocchio): the signal must end it there, with 0.
    specs = cell_children(CellPorts(), record=tmp_path / "bag", live_port=free_port())
    assert {s.name for s in specs} == {"recorder", "sim_cell", "kawasaki_bridge", "netft_node",
                                       "ff_control", "state_publisher", "live_view"}
    started = []
    for i, spec in enumerate(specs):
        sig = (signal.SIGINT, signal.SIGTERM)[i % 2]
        child = processes(spec.argv, name=spec.name, env=spec.env)
        deadline = time.monotonic() + 30.0
        while not catches(child.pid, signal.SIGTERM) and child.alive():
            assert time.monotonic() < deadline, f"{spec.name} never caught SIGTERM"
            time.sleep(0.001)
        child.signal(sig)
        started.append((spec.name, sig, child))
    for name, sig, child in started:
        code = child.wait(30.0)
        out = child.output()
        assert code == 0, (name, code, out)
        assert f"{name}: {sig.name} during start-up: stopping before the node is built" in out, (
            name, out)
        assert "Traceback" not in out and "ready" not in out, (name, out)
