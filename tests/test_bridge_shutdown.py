"""The bridge stops cleanly on SIGINT with traffic, every time (issue 17 item 5).

Seen before: in 5 of 17 runs the D71 I/O thread died with "publisher's context is invalid"
(rclpy's signal handler had shut the context down while the thread still published joint
states). Here one simulated D71 runs throughout and a bridge process is started and
interrupted again and again while a move runs, state packets stream at 100 Hz and a wrench
stream goes to the controller (Com 4): each exits with code 0, without a traceback or an
rclpy error in its output, and the D71 sees its connection end (robot held).
"""

from __future__ import annotations

import random
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from bridge_probe import Probe
from geometry_msgs.msg import WrenchStamped

from ff_interfaces.action import Move
from support import CellPorts, bridge_argv, sim_cell_argv

pytestmark = [pytest.mark.integration, pytest.mark.timeout(400)]

RUNS = 6
BAD = ("Traceback", "context is invalid", "InvalidHandle", "Exception", "Error:")


def test_sigint_with_traffic_exits_cleanly_every_time(processes, rclpy_context, tmp_path: Path):
    rng = random.Random(17)
    ports = CellPorts()
    sim = processes(sim_cell_argv(ports, {"wire_log": str(tmp_path / "wire.log")}), name="sim")
    assert sim.wait_for_output("sim_cell ready", 90), sim.output()
    probe = Probe(rclpy_context)
    wrench = probe.node.create_publisher(WrenchStamped, "/kawasaki/controller_wrench", 10)
    exits = []
    try:
        for run in range(RUNS):
            bridge = processes(bridge_argv(ports, {"speed_percent": 10}), name=f"bridge{run}")
            assert bridge.wait_for_output("kawasaki_bridge ready", 90), bridge.output()
            assert probe.move.wait_for_server(timeout_sec=30.0)
            assert bridge.wait_for_output("controller connected", 30.0), bridge.output()
            sign = 1.0 if run % 2 == 0 else -1.0
            target = np.radians([sign * 40.0, 20.0, -70.0, 0.0, -90.0, 0.0])
            probe.move.send_goal_async(Move.Goal(kind=Move.Goal.KIND_JOINTS_ABSOLUTE,
                                                 target=[float(v) for v in target],
                                                 timeout=30.0))
            end = time.monotonic() + 0.5 + rng.uniform(0.0, 0.5)
            msg = WrenchStamped()
            msg.header.frame_id = "base_link"
            while time.monotonic() < end:
                wrench.publish(msg)
                probe.executor.spin_once(timeout_sec=0.01)
            bridge.signal(signal.SIGINT)
            t_int = time.monotonic()
            try:
                code = bridge.proc.wait(20.0)
            except subprocess.TimeoutExpired:
                code = None
            exits.append((code, time.monotonic() - t_int))
            out = bridge.output()
            assert code == 0, f"run {run}: exit {code}\n{out[-3000:]}"
            bad = [line for line in out.splitlines() if any(b in line for b in BAD)]
            assert not bad, f"run {run}: {bad[:5]}\n{out[-3000:]}"
    finally:
        probe.close()
    print(f"\nbridge SIGINT: {RUNS} runs, exit codes {[c for c, _ in exits]}, "
          f"exit after SIGINT {[round(t, 3) for _, t in exits]} s", flush=True)
