"""The release time line (ff_tools.bench.release) from a wire log written by hand."""

import math

import numpy as np
import pytest

from ff_tools.bench import release

V = 0.1          # [m/s] flange speed along +X until the hold is taken
A = 2.5          # [m/s^2] hold_decel
END = 10.0       # push end at the tool
TAKEN = 10.016   # the PC scan after Com 9 at 10.008 (16 ms scan)


def position(t: float) -> float:
    if t <= TAKEN:
        return V * (t - 9.0)
    tau = min(t - TAKEN, V / A)
    return V * (TAKEN - 9.0) + V * tau - A * tau * tau / 2


def wire_log() -> str:
    lines = ["9.500000 EV operator 20.000 0.000 0.000 0.000 0.000 0.000",
             f"{END:.6f} EV operator 0.000 0.000 0.000 0.000 0.000 0.000",
             "10.008000 RX 000042 000009 000000 000000 000000 000000 000000 000000 000000",
             "10.009000 TX 000042 000022 000000 000000 000000 000000 000000 000000 000000"]
    for k in range(60):
        t = 9.0 + 0.02 * k + 0.003
        x = round(position(t) * 1e4)
        lines.append(f"{t:.6f} TX 000000 000020 000016 {x:06d} 005500 003900 000000 018000 "
                     "-18000")
    return "\n".join(sorted(lines, key=lambda line: float(line.split()[0]))) + "\n"


def test_the_time_line_of_a_braked_release_and_its_bound():
    samples_t = [9.9985, 10.0005, 10.0015, 10.0035]
    force = [20.0, 19.9, 10.0, 0.05]       # the block at 10.0015 straddles the release
    row = release.timeline(wire_log(), samples_t, force, 9.6, 11.0, push_n=20.0, drop_n=8.15,
                           deadband_n=0.5, scan_period=0.016, hold_decel=A,
                           holds_sent=[9.7, 10.004], callbacks=[(10.0015, 10.003),
                                                                (10.0035, 10.0049)],
                           bridge_holds=[9.701, 10.0065])
    assert row["t_push_end"] == END
    assert row["service_ms"] == pytest.approx(2.5) and row["d71_read_ms"] == pytest.approx(1.5)
    assert row["sense_ms"] == pytest.approx(1.5)
    assert row["delivery_ms"] == pytest.approx(1.5)
    assert row["decide_ms"] == pytest.approx(1.0)
    assert row["transit_ms"] == pytest.approx(4.0)
    assert row["scan_ms"] == pytest.approx(8.0)
    assert 40.0 <= row["brake_ms"] <= 40.0 + 20.0 + 1e-6     # V/A, to the next state
    assert row["v_mm_s"] == pytest.approx(100.0, abs=0.6)
    travel = V * (TAKEN - END) + V * V / (2 * A)              # 1.6 + 2.0 mm
    assert row["release_mm"] == pytest.approx(travel * 1e3, abs=0.1)
    assert row["bound_mm"] == pytest.approx(travel * 1e3, abs=0.1)
    assert row["brake_bound_mm"] == pytest.approx(2.0, abs=0.03)
    assert row["to_taken_mm"] == pytest.approx(1.6, abs=0.05)
    assert row["v_taken_mm_s"] == pytest.approx(100.0, abs=0.6)
    assert row["brake_taken_mm"] == pytest.approx(2.0, abs=0.03)


def test_a_flange_speeding_up_after_the_push_end_brakes_from_its_speed_at_the_hold():
    """The blend case: a queued step speeds the flange up from 100 to 120 mm/s between the
    push end and the hold taken; the bound from the speed at the push end is no bound."""
    accel = 20e-3 / (TAKEN - END)                 # 100 -> 120 mm/s over the 16 ms

    def speeding(t: float) -> float:
        if t <= END:
            return V * (t - 9.0)
        if t <= TAKEN:
            return V * (END - 9.0) + V * (t - END) + accel * (t - END) ** 2 / 2
        v1 = V + accel * (TAKEN - END)
        tau = min(t - TAKEN, v1 / A)
        return speeding(TAKEN) + v1 * tau - A * tau * tau / 2

    text = wire_log().splitlines()
    states = [line for line in text if " 000020 " not in line]
    for k in range(200):
        t = 9.0 + 0.01 * k + 0.003
        states.append(f"{t:.6f} TX 000000 000020 000016 {round(speeding(t) * 1e4):06d} "
                      "005500 003900 000000 018000 -18000")
    text = "\n".join(sorted(states, key=lambda line: float(line.split()[0]))) + "\n"
    row = release.timeline(text, [10.0035], [0.05], 9.6, 11.0, push_n=20.0, drop_n=15.8,
                           deadband_n=0.5, scan_period=0.016, hold_decel=A,
                           holds_sent=[10.004], callbacks=[(10.0035, 10.0037)])
    assert row["v_mm_s"] == pytest.approx(100.0, abs=12.0)
    # the speed over the last state interval before the hold: it lags a speeding flange
    assert 105.0 <= row["v_taken_mm_s"] <= 122.0 and row["v_taken_mm_s"] > row["v_mm_s"]
    assert row["to_taken_mm"] == pytest.approx(1.76, abs=0.1)     # 16 ms at 100..120
    assert row["brake_taken_mm"] == pytest.approx(row["v_taken_mm_s"] ** 2 / (2 * A) * 1e-3)
    travel = 1.76 + 0.12 ** 2 / (2 * A) * 1e3                      # 1.76 + 2.88 mm
    assert row["release_mm"] == pytest.approx(travel, abs=0.15)
    assert row["release_mm"] > row["bound_mm"] + 0.5               # v at the end: no bound
    assert 0.0 < row["release_mm"] - (row["to_taken_mm"] + row["brake_taken_mm"]) < 0.6


def test_the_let_go_sample_is_the_one_whose_callback_sent_the_hold():
    """This process's subscriber may miss that sample (best effort): ff_control's own trace
    names it."""
    row = release.timeline(wire_log(), [10.0035], [0.05], 9.6, 11.0, push_n=20.0,
                           drop_n=8.15, deadband_n=0.5, scan_period=0.016, hold_decel=A,
                           holds_sent=[10.004], callbacks=[(9.9995, 10.001), (10.0015, 10.003),
                                                           (10.0035, 10.0049)])
    assert row["t_sample"] == pytest.approx(10.0015)
    assert row["decide_ms"] == pytest.approx(1.0)


def test_without_a_fall_the_deadband_sample_is_the_let_go_and_missing_marks_are_nan():
    row = release.timeline(wire_log(), [10.0015, 10.0035], [10.0, 0.05], 9.6, 11.0,
                           push_n=20.0, drop_n=15.0, deadband_n=0.5, scan_period=0.0,
                           hold_decel=0.0)
    assert row["t_sample"] == pytest.approx(10.0035)
    assert math.isnan(row["delivery_ms"])
    assert math.isnan(row["decide_ms"]) and row["scan_ms"] == 0.0
    assert row["brake_bound_mm"] == 0.0


def test_the_bridges_hold_log_is_read_on_the_monotonic_clock():
    text = ("[INFO] [1797531869.479853707] [kawasaki_bridge]: hold sent: /kawasaki/hold\n"
            "[INFO] [1797531870.000000000] [kawasaki_bridge]: hold sent: move cancelled\n"
            "[INFO] [1797531871.5] [kawasaki_bridge]: hold sent: /kawasaki/hold\n")
    offset = 1797531869_000000000 - 100_000_000_000          # 100 s monotonic at 69 s
    assert release.bridge_hold_times(text, offset) == pytest.approx([100.479853707, 102.5])
    row = release.timeline(wire_log(), [10.0035], [0.05], 9.6, 11.0, push_n=20.0,
                           drop_n=15.8, deadband_n=0.5, scan_period=0.016, hold_decel=A,
                           holds_sent=[10.004])
    assert math.isnan(row["service_ms"]) and math.isnan(row["d71_read_ms"])


def test_with_the_kernels_arrival_the_hold_is_taken_at_the_scan_after_it():
    """The emulator read the hold 1.5 ms after it reached its socket, past the scan at
    10.016: it takes it as of that scan (sim_cell D71Controller.receive(arrival=))."""
    text = wire_log().replace(
        "10.008000 RX 000042 000009 000000 000000 000000 000000 000000 000000 000000",
        "10.017000 RX 000042 000009 000000 000000 000000 000000 000000 000000 000000\n"
        "10.017010 KA 10.015500 000042 000009 0")
    row = release.timeline(text, [10.0035], [0.05], 9.6, 11.0, push_n=20.0, drop_n=15.8,
                           deadband_n=0.5, scan_period=0.016, hold_decel=A,
                           holds_sent=[10.004], callbacks=[(10.0035, 10.0037)])
    assert row["t_arrival"] == pytest.approx(10.0155)
    assert row["to_socket_ms"] == pytest.approx(11.5)
    assert row["d71_read_ms"] == pytest.approx(1.5)
    assert row["t_taken"] == pytest.approx(TAKEN)          # not the scan after the read
    assert row["scan_ms"] == pytest.approx(-1.0)           # read after its scan had passed
    assert math.isnan(release.timeline(wire_log(), [10.0035], [0.05], 9.6, 11.0,
                                       push_n=20.0, drop_n=15.8, deadband_n=0.5,
                                       scan_period=0.016, hold_decel=A)["t_arrival"])


def test_a_window_without_a_push_end_is_refused():
    with pytest.raises(ValueError, match="no push end"):
        release.timeline(wire_log(), np.zeros(0), np.zeros(0), 10.5, 11.0, push_n=20.0,
                         drop_n=8.15, deadband_n=0.5, scan_period=0.0, hold_decel=0.0)


def test_the_log_readers():
    log = ("[INFO] [1.0] [ff_control]: release hold sent at monotonic 123.4567 s, 2.6 ms "
           "after the newest sample's stamp; 2 increments dropped\n")
    assert release.hold_log_times(log) == [123.4567]
    assert release.sample_callbacks("1000000000 2000000000 5\nbad\n") == {2000000000: 1.0}


def test_the_let_go_record_out_of_the_emulator_and_netft_nodes_publish_split_the_sense():
    """A 1 kHz emulator that fell 3.4 ms behind across the push end (10.000): its first
    burst generated after it (4 records) left at 10.0036; netft_node published the let-go
    sample (stamp 10.0015, read ahead of the publish) at 10.0038, ff_control's callback
    began at 10.0042."""
    offset = 5_000_000_000          # the traces' clock less this is the bench's monotonic
    trace = "\n".join(" ".join(str(round(v * 1e9) + offset) for v in row[:3])
                      + f" {row[3]} {row[4]} {round(row[5] * 1e9) + offset}"
                      for row in [(9.9990, 9.9990, 9.9990, 100, 1, 9.99905),
                                  (10.0034, 10.0000, 10.0030, 101, 4, 10.0036),
                                  (10.0041, 10.0040, 10.0040, 105, 1, 10.00415)])
    bursts = release.emulator_bursts(trace + "\n12 torn\n", offset)
    assert bursts.shape == (3, 6) and bursts[1, 3] == 101 and bursts[1, 4] == 4
    assert bursts[1, 5] == pytest.approx(10.0036)
    stream = release.stream_figures(bursts)
    assert stream["record_late_max_ms"] == pytest.approx(3.4)
    assert stream["burst_gap_max_ms"] == pytest.approx(4.4)
    assert stream["records_per_burst"] == pytest.approx(2.0)
    # a row per batch, with its newest stamp: the let-go sample (10.0015) is the batch's
    # older average, stamped a publish period (2 ms) before its newest
    published = release.published_samples(
        [(0, round(10.0035e9) + offset, round(10.0038e9) + offset),
         (0, round(9.9995e9) + offset, round(9.9996e9) + offset)], offset)
    assert list(published[0]) == pytest.approx([9.9995, 10.0035])     # sorted by stamp
    row = release.timeline(wire_log(), [10.0015], [10.0], 9.6, 11.0, push_n=20.0,
                           drop_n=8.15, deadband_n=0.5, scan_period=0.016, hold_decel=A,
                           holds_sent=[10.005], callbacks=[(10.0015, 10.0042)],
                           bursts=bursts, published=published)
    assert row["emit_ms"] == pytest.approx(3.6)
    assert row["netft_ms"] == pytest.approx(0.2)
    assert row["dds_ms"] == pytest.approx(0.4)
    # without the traces the split is NaN, the rest as before
    plain = release.timeline(wire_log(), [10.0015], [10.0], 9.6, 11.0, push_n=20.0,
                             drop_n=8.15, deadband_n=0.5, scan_period=0.016, hold_decel=A,
                             holds_sent=[10.005], callbacks=[(10.0015, 10.0042)])
    assert math.isnan(plain["emit_ms"]) and math.isnan(plain["dds_ms"])
    assert plain["release_mm"] == row["release_mm"]
    assert release.stream_figures(bursts[:1]) == {}


def test_the_hold_s_way_through_the_bridge_is_split_by_its_log_line():
    # The bridge's own line (kawasaki_bridge.node._hold_times), read back by the bench.
    from kawasaki_bridge.client import CommandHandle
    from kawasaki_bridge.node import _hold_times
    from kawasaki_bridge.protocol import Hold

    class Header:                     # an rmw_service_info_t's two stamps [system ns]
        source_timestamp, received_timestamp = 1797531870_000_500_000, 1797531870_000_600_000

    offset = 1797531870_000_000_000 - 10_000_000_000    # system - monotonic: 10 s at 70 s
    handle = CommandHandle(Hold())
    handle.written_ns = 10_002_100_000
    assert _hold_times(handle, 0, Header()) == ""        # not a hold of /kawasaki/hold
    with pytest.MonkeyPatch.context() as mp:
        from kawasaki_bridge import node
        mp.setattr(node._rclpy, "rmw_service_info_t", Header)
        line = _hold_times(handle, 10_001_500_000, Header())
    text = (f"[INFO] [1797531870.002200000] [kawasaki_bridge]: hold sent: /kawasaki/hold{line}\n"
            "[INFO] [1797531870.5] [kawasaki_bridge]: hold sent: move cancelled\n")
    marks = release.bridge_hold_marks(text, offset)
    assert marks == [pytest.approx((10.0005, 10.0015, 10.0021))]
    assert release.bridge_hold_times(text, offset) == pytest.approx([10.0022])
    row = release.timeline(wire_log(), [10.0035], [0.05], 9.6, 11.0, push_n=20.0,
                           drop_n=15.8, deadband_n=0.5, scan_period=0.016, hold_decel=A,
                           holds_sent=[10.0], hold_marks=[(9.5, 9.6, 9.7), marks[0]])
    assert row["hold_call_ms"] == pytest.approx(0.5)
    assert row["hold_wake_ms"] == pytest.approx(1.0)
    assert row["hold_write_ms"] == pytest.approx(0.6)
    assert math.isnan(row["hold_wire_ms"])               # no KA line in this wire log
    queued = release.bridge_hold_marks(text.replace("written 10002100000", "written 0"),
                                       offset)
    assert math.isnan(queued[0][2])
