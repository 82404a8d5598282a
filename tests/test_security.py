"""Security of the cell's network surface and parameters.

- Every socket of every node (sim_cell, kawasaki_bridge, netft_node, ff_control, DDS
  included) is bound to 127.0.0.1 unless configured otherwise; the simulator refuses a
  non-loopback host.
- The bridge's only TCP peer is the configured controller (host and port).
- The D71 (Python emulator and ffcell.as) serves one client: a second one is not served
  while the first is; ``allowed_client`` refuses every other address.
- Parameters out of range are refused with a message naming the parameter, the value and
  the limit: at start (each node exits non-zero) and at run time (the change is refused).
"""

from __future__ import annotations

import socket
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from fault_kit import report

from kawasaki_bridge import protocol as p
from support import CELL_YAML, decode_addr, is_loopback, socket_inodes, sockets_of, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600),
              pytest.mark.cell(ff={"sensor_timeout": 0.5})]

NODES = ("sim_cell", "kawasaki_bridge", "netft_node", "ff_control")


def tcp_peers(pid: int) -> list[tuple[str, int, str, int]]:
    """(local addr, local port, remote addr, remote port) of the process's connected TCP."""
    inodes = socket_inodes(pid)
    out = []
    for proto in ("tcp", "tcp6"):
        for line in Path(f"/proc/{pid}/net/{proto}").read_text().splitlines()[1:]:
            cols = line.split()
            if cols[9] not in inodes or cols[3] != "01":  # 01: ESTABLISHED
                continue
            la, lp = cols[1].split(":")
            ra, rp = cols[2].split(":")
            out.append((decode_addr(la), int(lp, 16), decode_addr(ra), int(rp, 16)))
    return out


def test_every_socket_of_every_node_is_on_loopback(cell, operator):
    counts = {}
    for name in NODES:
        bound = sockets_of(cell.procs[name].pid)
        outside = [b for b in bound if not is_loopback(b[1])]
        assert not outside, f"{name} has sockets off loopback: {outside}"
        counts[name] = len(bound)
    report("security: sockets", **{f"{n}_sockets_all_loopback": c for n, c in counts.items()})


def test_the_bridge_talks_tcp_only_to_the_configured_controller(cell, operator):
    peers = tcp_peers(cell.procs["kawasaki_bridge"].pid)
    assert peers, "the bridge holds no TCP connection"
    assert {(ra, rp) for _, _, ra, rp in peers} == {("127.0.0.1", cell.ports.d71)}, peers


def test_a_second_client_is_not_served_while_the_bridge_is(cell, operator):
    t_start = time.monotonic()        # the cell is shared: earlier tests' moves do not count
    with socket.create_connection(("127.0.0.1", cell.ports.d71), timeout=5.0) as s:
        s.settimeout(5.0)
        s.sendall(p.RawPacket(1, p.Com.MOVE_JOINTS_REL, 0, (0, 0, 0, 0, 0, 500)).pack())
        try:
            data = s.recv(4096)
        except ConnectionResetError:
            data = b""
        assert data == b"", f"the second client got {data[:63]!r}"
    time.sleep(0.5)
    assert operator.connected, "the bridge lost its link because of the intruder"
    assert not cell.commands(since=t_start), "the intruder's move ran"


@pytest.mark.parametrize("backend", ["python", "as"])
def test_allowed_client_refuses_other_addresses(backend):
    from sim_cell.as_d71 import ASD71
    from sim_cell.d71_config import D71Config
    from sim_cell.d71_server import D71Emulator
    from sim_cell.robot import SimRobot

    robot = SimRobot(np.radians([0.0, 20.0, -70.0, 0.0, -90.0, 0.0]))
    cls = ASD71 if backend == "as" else D71Emulator
    d71 = cls(robot, port=0, config=D71Config(allowed_client="127.0.0.2"))
    d71.start()

    def first_bytes(source: str) -> bytes:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.settimeout(3.0)
        try:
            s.bind((source, 0))
            s.connect(("127.0.0.1", d71.port))
            s.sendall(p.RawPacket(0, 0).pack())
            return s.recv(4096)
        except (ConnectionResetError, ConnectionRefusedError, TimeoutError):
            return b""
        finally:
            s.close()

    try:
        assert first_bytes("127.0.0.1") == b"", "a client from a refused address was served"
        assert wait_until(lambda: d71.refused_clients >= 1, 3.0)
        # The allowed address is served (ffcell.as listens again after closing the refused).
        got = b""
        deadline = time.monotonic() + 10.0
        while len(got) < p.PACKET_SIZE and time.monotonic() < deadline:
            got = first_bytes("127.0.0.2")
        assert len(got) >= p.PACKET_SIZE and p.RawPacket.unpack(got[:63]).com in (20, 21)
    finally:
        d71.stop()


def test_the_simulator_refuses_a_non_loopback_host(processes):
    from sim_cell.d71_config import validate_parameters
    from sim_cell.errors import SimCellError

    with pytest.raises(SimCellError, match="host = '0.0.0.0'.*loopback"):
        validate_parameters({"host": "0.0.0.0"})


BAD_START = {
    "sim_cell": ("state_rate", 5000.0, "1000"),
    "kawasaki_bridge": ("heartbeat_period", 0.5, "0.1"),
    "netft_node": ("receive_timeout", -1.0, "0.005"),
    "ff_control": ("force_limit", -5.0, "1.0"),
}


def test_each_node_refuses_to_start_with_a_parameter_out_of_range(processes):
    procs = {}
    for node, (name, value, _) in BAD_START.items():
        argv = [sys.executable, "-m", node, "--ros-args", "--params-file", str(CELL_YAML),
                "-p", f"{name}:={value}"]
        procs[node] = processes(argv, name=f"bad-{node}")
    for node, proc in procs.items():
        name, value, limit = BAD_START[node]
        proc.proc.wait(180)
        out = proc.output()
        assert proc.proc.returncode not in (0, None), f"{node} started: {out[-800:]}"
        assert name in out and str(value) in out and limit in out, \
            f"{node}: message does not name {name}, {value} and {limit}: {out[-800:]}"
        assert f"{node} ready" not in out
    report("security: bad parameters at start", refused=len(procs))


RUNTIME_BAD = {
    "sim_cell": {"state_rate": 5000.0},
    "kawasaki_bridge": {"speed_percent": 500},
    "netft_node": {"receive_timeout": -1.0},
    "ff_control": {"kp_force": [1.0, 1.0, 1.0]},
}


@pytest.mark.parametrize("node", list(RUNTIME_BAD))
def test_each_node_refuses_an_out_of_range_change_at_run_time(cell, operator, node):
    values = RUNTIME_BAD[node]
    results = operator.set_parameters(node, values)
    assert len(results) == 1
    assert not results[0].successful, f"{node} accepted {values}"
    name = next(iter(values))
    assert name in results[0].reason, results[0].reason


