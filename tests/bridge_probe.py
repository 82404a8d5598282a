"""Test helper: the bridge's probe node and the two-process bridge cell of the bridge tests.

:class:`Probe` is a test's view of ``kawasaki_bridge`` (the Move client, the hold and loop
services, the joint, pose and status topics); :func:`bridge_cell` starts ``python -m
sim_cell`` (wire log on) and ``python -m kawasaki_bridge`` as real processes and gives the
probe once the D71 link is up; :func:`wire_commands` reads the emulator's wire log.
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Iterator
from pathlib import Path

from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionClient
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ff_interfaces.action import Move
from ff_interfaces.msg import ControllerStatus
from ff_interfaces.srv import ControllerLoop
from support import CellPorts, ProbeNode, bridge_argv, sim_cell_argv


class Probe(ProbeNode):
    """A test node: Move client, hold/loop service clients, joint/pose/status listeners."""

    def __init__(self, context) -> None:
        super().__init__("bridge_probe", context)
        self.move = ActionClient(self.node, Move, "/kawasaki/move")
        self.hold = self.node.create_client(Trigger, "/kawasaki/hold")
        self.loop = self.node.create_client(ControllerLoop, "/kawasaki/controller_loop")
        self.joints: list[float] | None = None
        self.pose: PoseStamped | None = None
        self.status: ControllerStatus | None = None
        self.status_log: list[tuple[float, bool]] = []
        self.node.create_subscription(JointState, "/joint_states", self._on_joints, 10)
        self.node.create_subscription(PoseStamped, "/flange_pose", self._on_pose, 10)
        self.node.create_subscription(ControllerStatus, "/kawasaki/status", self._on_status, 10)

    def _on_joints(self, msg: JointState) -> None:
        assert list(msg.name) == [f"joint_{i}" for i in range(1, 7)]
        self.joints = list(msg.position)

    def _on_pose(self, msg: PoseStamped) -> None:
        self.pose = msg

    def _on_status(self, msg: ControllerStatus) -> None:
        self.status = msg
        self.status_log.append((time.monotonic(), msg.connected))

    def connected(self) -> bool:
        return self.status is not None and self.status.connected

    def send_move(self, kind: int, target, timeout: float = 0.0):
        goal = Move.Goal(kind=kind, target=[float(v) for v in target], timeout=timeout)
        handle = self.wait_future(self.move.send_goal_async(goal), 10.0)
        assert handle.accepted
        return handle

    def run_move(self, kind: int, target, timeout: float = 0.0) -> Move.Result:
        handle = self.send_move(kind, target, timeout)
        return self.wait_future(handle.get_result_async(), 20.0).result


@contextlib.contextmanager
def bridge_cell(processes, context, tmp_path: Path, sim_params: dict | None = None,
                bridge_params: dict | None = None) -> Iterator[dict]:
    """Start sim_cell and the bridge (the ``processes`` fixture stops them) and a Probe in
    ``context``; yield once the Move server is seen and the D71 link is up.

    Yields:
        {"ports", "sim", "bridge", "probe", "wire_log", "processes", "backend"}; on exit the
        probe is closed and a bridge a test stopped (SIGSTOP) is continued.
    """
    ports = CellPorts()
    wire_log = tmp_path / "wire.log"
    sim_params = {"wire_log": str(wire_log), **(sim_params or {})}
    sim = processes(sim_cell_argv(ports, sim_params), name="sim")
    assert sim.wait_for_output("sim_cell ready", 90), sim.output()
    bridge = processes(bridge_argv(ports, bridge_params), name="bridge")
    assert bridge.wait_for_output("kawasaki_bridge ready", 90), bridge.output()
    probe = Probe(context)
    try:
        assert probe.move.wait_for_server(timeout_sec=60.0), bridge.output()
        assert probe.spin_until(lambda: probe.connected() and probe.joints is not None, 60.0), \
            bridge.output()
        yield {"ports": ports, "sim": sim, "bridge": bridge, "probe": probe,
               "wire_log": wire_log, "processes": processes,
               "backend": sim_params.get("d71_backend", "python")}
    finally:
        probe.close()
        if bridge.alive():
            bridge.signal(signal.SIGCONT)  # a test may have stopped it: never for the teardown


def wire_commands(path: Path) -> list[list[int]]:
    """Received (RX) non-heartbeat packets of the emulator's wire log, as integers."""
    out = []
    for line in path.read_text().splitlines():
        parts = line.split(" ", 2)
        if len(parts) == 3 and parts[1] == "RX":
            values = [int(v) for v in parts[2].split()]
            if values[1] != 0:
                out.append(values)
    return out
