"""Fault: the PC stops heartbeating (SIGSTOP of the bridge) while the robot moves.

For both simulated D71s, the Python emulator and the shipped ffcell.as under the AS
interpreter: the controller must hold the robot within 500 ms of the last packet it
received (DESIGN.md: hold when nothing arrives for 500 ms). Measured on the wire log: the
last RX packet, then the first joint state (TX Com 21) whose moving bit is clear and after
which the joints no longer change, or the watchdog's end of the connection (issue 17.1: the
controller holds and closes; its states on the next connection show the robot still).
After SIGCONT the bridge is connected again, the interrupted move is not resumed, and a new
move works.
"""

from __future__ import annotations

import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from bridge_probe import bridge_cell
from fault_kit import motions_rx, report, wire_events, wire_packets

from ff_interfaces.action import Move

pytestmark = [pytest.mark.integration, pytest.mark.timeout(400)]

WATCHDOG = 0.5  # [s]
MARGIN = 0.25  # [s] state period (10 ms) and thread latency on a loaded 2-core machine
HOME_DEG = [0.0, 20.0, -70.0, 0.0, -90.0, 0.0]


@pytest.fixture(params=["python", "as"])
def cell(request, processes, rclpy_context, tmp_path: Path):
    with bridge_cell(processes, rclpy_context, tmp_path, {"d71_backend": request.param},
                     {"speed_percent": 10}) as c:
        yield c


def test_sigstop_bridge_the_controller_holds_within_500ms(cell):
    probe, bridge, log = cell["probe"], cell["bridge"], cell["wire_log"]
    target = np.radians(HOME_DEG) + np.radians([50.0, 0, 0, 0, 0, 0])  # ~2 s at 10 %
    # The held move never completes: its goal ends at this timeout (then hold and abort).
    handle = probe.send_move(Move.Goal.KIND_JOINTS_ABSOLUTE, target, timeout=5.0)
    result_future = handle.get_result_async()
    assert probe.spin_until(lambda: probe.joints is not None and
                            abs(probe.joints[0]) > math.radians(5.0), 15.0), "not moving"
    bridge.signal(signal.SIGSTOP)
    t_stop = time.monotonic()
    time.sleep(WATCHDOG + 1.0)
    packets = wire_packets(log)
    rx = [pk for pk in packets if pk.direction == "RX" and pk.t < t_stop + 0.5]
    t_last_rx = rx[-1].t
    closed = [t for t, ev in wire_events(log)
              if t > t_last_rx and ev.startswith(("watchdog", "close"))]
    states = [pk for pk in packets if pk.direction == "TX" and pk.com == 21
              and pk.t > t_last_rx]
    if not closed and states and states[-1].param & 1 and \
            time.monotonic() - states[-1].t > 0.3:
        closed = [states[-1].t]  # states stopped while moving: the connection ended there
    if closed:
        # The watchdog ended the connection (holding the robot); the still states are
        # checked on the next connection below.
        t_hold = closed[0]
    else:
        assert states, "the controller sent no state after the PC went silent"
        moving = [pk for pk in states if pk.param & 1]
        assert not moving or moving[-1] is not states[-1], "still moving at the end"
        # The first still state after the last moving one, and the joints frozen from there.
        i_hold = states.index(moving[-1]) + 1 if moving else 0
        t_hold = states[i_hold].t
        frozen = {pk.vec for pk in states[i_hold:]}
        assert len(frozen) == 1, f"joints still change after the hold: {len(frozen)} values"
        assert abs(states[-1].vec[0] - round(math.degrees(target[0]) * 100)) > 100, \
            "the move reached its target: nothing was held"
    held_after = t_hold - t_last_rx
    assert held_after <= WATCHDOG + MARGIN, f"held {held_after:.3f} s after the last packet"

    bridge.signal(signal.SIGCONT)
    t_cont = time.monotonic()
    result = probe.wait_future(result_future, 20.0).result
    assert not result.success, "the interrupted move must not report success"
    # Connected again: either it found the state stale on waking and reconnected, or (woken
    # inside select with the states queued) it read them and never lost the link.
    def reconnected() -> float | None:
        log_after = [(t, c) for t, c in probe.status_log if t > t_cont]
        lost = [i for i, (_, c) in enumerate(log_after) if not c]
        again = [t for t, c in log_after[lost[0] if lost else 0:] if c]
        return again[0] if again else None

    assert probe.spin_until(lambda: reconnected() is not None, 20.0), \
        f"bridge not connected again: {probe.status_log[-5:]}"
    t_connected = reconnected()
    probe.spin_until(lambda: False, 0.5)
    assert not motions_rx(log, since=t_last_rx), "the interrupted move was re-sent"
    after = [pk for pk in wire_packets(log) if pk.direction == "TX" and pk.com == 21
             and pk.t > t_cont]
    assert after and not any(pk.param & 1 for pk in after), "moving after the hold"
    assert len({pk.vec for pk in after}) == 1, "the joints changed after the hold"
    assert abs(after[-1].vec[0] - round(math.degrees(target[0]) * 100)) > 100, \
        "the move reached its target: nothing was held"
    back = probe.run_move(Move.Goal.KIND_JOINTS_ABSOLUTE, np.radians(HOME_DEG), timeout=30.0)
    assert back.success, back.message
    report(f"watchdog, bridge SIGSTOP ({cell['backend']} D71)",
           held_after_last_packet_s=held_after, held_after_sigstop_s=t_hold - t_stop,
           connected_after_sigcont_s=t_connected - t_cont, interrupted_move=result.message)
