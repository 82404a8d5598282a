"""Fault: the D71 link freezes with an increment in flight; nothing moves after the goal ends.

Issue 17.1, outside in: the bridge and the simulated D71 run as real processes with a real
TCP relay (tests/relay.py) between them. Increments (Move kind 8, +2 mm X, as the force loop
sends them) stream back to back; right after one completes the relay freezes, the next one
is sent and the bridge writes it into its socket, where the frozen path keeps it. The link
stays frozen for 2 s, then comes back. Both ends must keep that stale increment from ever
running: the bridge gives the link up after 0.5 s and resets it (nothing queued is
delivered), the controller ends the connection on its watchdog (nothing more is read). So:
the increment's goal fails at once (not at its timeout), the D71 receives no motion packet
after the freeze, and its own states show 0 mm of flange motion from the goal's end on.

Variants, each proving one end on its own or both: ``both`` (controller watchdog 0.5 s, the
relay discards what a resetting side had in the frozen path, as TCP does with an
unacknowledged send queue), ``pc`` (watchdog 30 s: the controller keeps the connection
through the freeze, only the bridge's reset protects), ``controller`` (the relay delivers
the held bytes even after the bridge's reset, as bytes already in the network would be:
only the controller's watchdog close protects). Backends: the Python emulator and
ffcell.as under the AS interpreter, for all three. Each runs the freeze at several
delays between the freeze and the next increment; figures go to the report (``-s``).
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np
import pytest
from bridge_probe import Probe
from fault_kit import motions_rx, report, wire_events, wire_packets
from relay import Relay

from ff_interfaces.action import Move
from kawasaki_bridge import protocol as p
from support import CellPorts, bridge_argv, sim_cell_argv

pytestmark = [pytest.mark.integration, pytest.mark.timeout(600)]

FREEZE = 2.0  # [s] the path stays frozen this long
INCREMENT = (0.002, 0.0, 0.0, 0.0, 0.0, 0.0)  # +2 mm X, base axes (Move kind 8)
LAGS = (0.0, 0.15, 0.35)  # [s] freeze -> next increment sent (all before the bridge's 0.5 s)
WORK_DEG = [0.0, 20.0, -70.0, 0.0, -90.0, 0.0]
VARIANTS = {"both": (0.5, False), "pc": (30.0, False), "controller": (0.5, True)}
CASES = [("python", "both"), ("python", "pc"), ("python", "controller"),
         ("as", "both"), ("as", "pc"), ("as", "controller")]


@pytest.fixture(params=CASES, ids=lambda v: f"{v[0]}-{v[1]}")
def cell(request, processes, rclpy_context, tmp_path: Path):
    backend, variant = request.param
    watchdog, deliver_after_reset = VARIANTS[variant]
    ports = CellPorts()
    wire_log = tmp_path / "wire.log"
    sim = processes(sim_cell_argv(ports, {"wire_log": str(wire_log), "d71_backend": backend,
                                          "watchdog": watchdog,
                                          "initial_joints_deg": WORK_DEG}), name="sim")
    assert sim.wait_for_output("sim_cell ready", 90), sim.output()
    relay = Relay(ports.d71, log_path=tmp_path / "relay.log",
                  deliver_after_reset=deliver_after_reset).start()
    # The bridge's D71 is the relay: its ports say so (bridge_argv takes the port from them).
    bridge = processes(bridge_argv(dataclasses.replace(ports, d71=relay.port)), name="bridge")
    probe = None
    try:
        assert bridge.wait_for_output("kawasaki_bridge ready", 90), bridge.output()
        probe = Probe(rclpy_context)
        assert probe.move.wait_for_server(timeout_sec=60.0), bridge.output()
        assert probe.spin_until(lambda: probe.connected() and probe.joints is not None, 60.0)
        yield {"backend": backend, "variant": variant, "relay": relay, "probe": probe,
               "wire_log": wire_log, "bridge": bridge, "sim": sim}
    finally:
        if probe is not None:
            probe.close()
        relay.stop()


def d71_positions(log: Path, t0: float, t1: float) -> np.ndarray:
    """Flange X, Y, Z [m] of the D71's own pose states (TX Com 20) between t0 and t1."""
    rows = [pk.vec[:3] for pk in wire_packets(log)
            if pk.direction == "TX" and pk.com == 20 and t0 <= pk.t <= t1]
    return np.array(rows, dtype=float).reshape(-1, 3) * 1e-4


def first_event(log: Path, prefixes: tuple[str, ...], after: float) -> float:
    times = [t for t, ev in wire_events(log) if t > after and ev.startswith(prefixes)]
    return times[0] if times else math.nan


def one_freeze(cell, lag: float) -> dict[str, float]:
    probe: Probe = cell["probe"]
    relay: Relay = cell["relay"]
    log: Path = cell["wire_log"]
    for _ in range(3):  # the stream is running
        res = probe.run_move(Move.Goal.KIND_FLANGE_RELATIVE, INCREMENT, timeout=5.0)
        assert res.success, res.message
    t_freeze = relay.freeze()  # right after a move completed
    try:
        time.sleep(lag)
        handle = probe.send_move(Move.Goal.KIND_FLANGE_RELATIVE, INCREMENT, timeout=10.0)
        t_sent = time.monotonic()
        result = probe.wait_future(handle.get_result_async(), 10.0).result
        t_goal_end = time.monotonic()
        probe.spin_until(lambda: False, max(0.0, t_freeze + FREEZE - time.monotonic()))
    finally:
        t_resume = relay.resume()
    # The increment went out into the frozen path (not refused for a link already lost),
    # and its goal ended with the link, long before its 10 s timeout.
    assert not result.success, result.message
    assert "not sent" not in result.message, result.message
    assert "controller lost" in result.message, result.message
    assert t_goal_end - t_sent < 5.0, result.message

    assert probe.spin_until(lambda: probe.connected(), 30.0), "the bridge did not reconnect"
    t_back = time.monotonic()
    # At least 1 s of states after the reconnect, counted in the D71's own log (under load
    # the new session's first states can take longer than 1 s to come).
    probe.spin_until(lambda: time.monotonic() - t_back >= 1.0 and
                     len(d71_positions(log, t_back, math.inf)) >= 50, 20.0)
    t_end = time.monotonic()
    stale = motions_rx(log, since=t_freeze)
    assert not stale, f"motion packets reached the D71 after the freeze: {stale}"
    pos = d71_positions(log, t_goal_end - 0.05, t_end)
    assert len(pos) > 20, "no D71 states after the link came back"
    moved = float(np.max(np.ptp(pos, axis=0)))
    assert moved < 0.5e-4, f"the flange moved {moved * 1e3:.2f} mm after the goal ended"
    t_hold = first_event(log, ("watchdog", "close"), t_freeze)
    t_close = first_event(log, ("close",), t_freeze)
    lost = [t for t, c in probe.status_log if t > t_freeze and not c]
    return {"lag_s": lag, "freeze_to_bridge_lost_s": (lost[0] - t_freeze) if lost else math.nan,
            "freeze_to_d71_hold_s": t_hold - t_freeze,
            "freeze_to_d71_close_s": t_close - t_freeze,
            "goal_end_after_send_s": t_goal_end - t_sent,
            "reconnected_after_resume_s": t_back - t_resume,
            "motion_packets_after_goal_end": len(stale), "motion_mm_after_goal_end":
                moved * 1e3, "goal_message": result.message[:80]}


def test_a_frozen_link_never_delivers_the_increment_in_flight(cell):
    probe: Probe = cell["probe"]
    start = probe.run_move(Move.Goal.KIND_JOINTS_ABSOLUTE, np.radians(WORK_DEG), timeout=20.0)
    assert start.success, start.message
    for lag in LAGS:
        figures = one_freeze(cell, lag)
        report(f"stale increment ({cell['backend']} D71, {cell['variant']} protect)",
               **figures)
    # Across the reconnections the bridge's IDs went on: each command the D71 received has
    # an ID newer than the one before it, none was used twice, none was refused as stale.
    ids = [pk.id for pk in wire_packets(cell["wire_log"]) if pk.direction == "RX" and pk.com]
    assert len(ids) >= 4 * len(LAGS) and len(set(ids)) == len(ids)
    assert all(p.id_is_newer(b, a) for a, b in zip(ids, ids[1:], strict=False)), ids
    assert not [ev for _, ev in wire_events(cell["wire_log"]) if ev.startswith("stale")]
    assert "Traceback" not in cell["bridge"].output()
