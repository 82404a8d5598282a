"""ff_tools.simcell.Cell reading the simulated D71's wire log (no cell process started)."""

from __future__ import annotations

import socket
import time

import numpy as np

from ff_tools.simcell import Cell
from kawasaki_bridge import protocol as p
from sim_cell.d71_config import D71Config
from sim_cell.d71_server import D71Emulator
from sim_cell.robot import SimRobot
from support import wait_until

HOME = np.radians([0.0, 20.0, -70.0, 0.0, -90.0, 0.0])


def test_a_command_is_timed_by_its_arrival_at_the_socket_not_by_the_emulators_read(tmp_path):
    """A motion command the emulator reads 0.3 s late (its receive task held off by the stall
    fault, as a loaded machine's scheduler can) is timed by the kernel's arrival stamp: a
    command sent before a goal's end never reads as sent after it."""
    cell = Cell(tmp_path)
    emu = D71Emulator(SimRobot(HOME), port=0, config=D71Config(wire_log=str(cell.wire_log)))
    emu.start()
    sock = socket.create_connection(("127.0.0.1", emu.port), timeout=2.0)
    try:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.sendall(p.Heartbeat().pack())
        emu.set_fault("stall", True)
        time.sleep(0.05)                    # the receive task is in its stall wait now
        before = time.monotonic()
        sock.sendall(p.MoveJointsRelative(7, (0.01,) + (0.0,) * 5).pack())
        after = time.monotonic()
        time.sleep(0.3)
        released = time.monotonic()
        emu.set_fault("stall", False)
        assert wait_until(lambda: cell.commands(), 5.0)
    finally:
        sock.close()
        emu.stop()
    [(t, com)] = cell.commands()
    assert com == 3
    assert before - 1e-3 <= t <= after + 1e-3
    rx = [float(ln.split()[0]) for ln in cell.wire_log.read_text().splitlines()
          if ln.split()[1] == "RX" and ln.split()[3] == "000003"]
    assert rx and rx[0] >= released          # the emulator's own read: 0.3 s later
    assert cell.commands(since=after + 1e-3) == []
