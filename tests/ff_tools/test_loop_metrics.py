"""ff_tools.loop_metrics: each metric on synthetic series built to pass and to fail."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ff_tools import loop_metrics as lm

STATE = 0.01          # [s] D71 state period of the ideal profile
RES = 1e-4            # [m] Com 20 pose resolution


def quantised(p: np.ndarray) -> np.ndarray:
    return np.round(p / RES) * RES


def smooth_push(speed: float = 0.1, onset: float = 0.5, lag: float = 0.03,
                end: float = 3.0, period: float = STATE):
    """Flange along X: still until onset + lag, then ``speed`` [m/s], poses every period."""
    t = np.arange(0.0, end, period)
    x = np.clip(t - onset - lag, 0.0, None) * speed
    return t, quantised(np.column_stack([x, np.zeros_like(x), np.full_like(x, 0.5)]))


def stepping_push(step: float = 2e-3, cycle: float = 0.07, busy: float = 0.033,
                  onset: float = 0.5, end: float = 3.0):
    """The seed's pattern: a 2 mm move taking ``busy`` s every ``cycle`` s."""
    t = np.arange(0.0, end, STATE)
    since = np.clip(t - onset, 0.0, None)
    whole, part = np.divmod(since, cycle)
    x = (whole + np.clip(part / busy, 0.0, 1.0)) * step * (t >= onset)
    return t, quantised(np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]))


def test_reaction_time_is_onset_to_0p1_mm():
    t, p = smooth_push(lag=0.03)
    r = lm.reaction_time(t, p, 0.5)
    assert 0.03 < r <= 0.03 + 2 * STATE
    assert lm.judge(lm.targets("ideal", 0.0)["reaction"], r * 1e3).ok
    slow_t, slow_p = smooth_push(lag=0.2)
    verdict = lm.judge(lm.targets("ideal", 0.0)["reaction"], lm.reaction_time(
        slow_t, slow_p, 0.5) * 1e3)
    assert not verdict.ok and verdict.miss > 100.0


def test_reaction_never_moving_is_inf_and_needs_a_sample_before_onset():
    t = np.arange(0.0, 2.0, STATE)
    p = np.zeros((len(t), 3))
    assert lm.reaction_time(t, p, 0.5) == math.inf
    assert not lm.judge(lm.targets("ideal", 0.0)["reaction"], math.inf).ok
    with pytest.raises(ValueError, match="before the onset"):
        lm.reaction_time(t + 1.0, p, 0.5)


def test_reaction_target_of_a_slow_profile_follows_its_command_latency():
    assert lm.targets("d71_conservative", 0.05)["reaction"].high == pytest.approx(120.0)
    assert lm.targets("ideal", 0.05)["reaction"].high == 60.0


def test_a_smooth_flange_passes_stepping_and_ripple():
    t, p = smooth_push(speed=0.1)
    v = lm.interval_speeds(t, p, 1.5, 3.0 - STATE)
    assert lm.stepping_share(v) == 0.0
    tr = lm.tracking(v, 20.0)
    assert tr.mean_speed_mm_s == pytest.approx(100.0, rel=0.02)
    assert tr.admittance_mm_s_per_n == pytest.approx(5.0, rel=0.02)
    assert tr.ripple_percent <= 20.0            # quantisation only
    tg = lm.targets("ideal", 0.0)
    assert all(lm.judge(tg[k], x).ok for k, x in (
        ("ripple", tr.ripple_percent), ("peak_speed", tr.peak_speed_mm_s),
        ("stepping", lm.stepping_share(v))))


def test_the_seed_pattern_fails_stepping_admittance_and_ripple():
    t, p = stepping_push()
    v = lm.interval_speeds(t, p, 1.5, 3.0 - STATE)
    share = lm.stepping_share(v)
    assert 40.0 < share < 60.0                   # ~37 ms of 70 ms stopped
    tr = lm.tracking(v, 20.0)
    assert tr.mean_speed_mm_s == pytest.approx(2.0 / 0.07, rel=0.05)
    tg = lm.targets("ideal", 0.0)
    for key, value in (("stepping", share), ("admittance", tr.admittance_mm_s_per_n),
                       ("ripple", tr.ripple_percent)):
        verdict = lm.judge(tg[key], value)
        assert not verdict.ok and verdict.miss > 0, key


def test_a_runaway_fails_the_peak_speed():
    t, p = smooth_push(speed=0.4)
    tr = lm.tracking(lm.interval_speeds(t, p, 1.5, 2.9), 20.0)
    assert not lm.judge(lm.targets("ideal", 0.0)["peak_speed"], tr.peak_speed_mm_s).ok


def test_a_still_flange_is_all_stepping_and_windows_must_be_covered():
    t = np.arange(0.0, 2.0, STATE)
    v = lm.interval_speeds(t, np.zeros((len(t), 3)), 0.2, 1.7)
    assert len(v) == 150
    assert lm.stepping_share(v) == 100.0
    with pytest.raises(ValueError, match="cover"):
        lm.interval_speeds(t, np.zeros((len(t), 3)), 0.2, 2.5)
    with pytest.raises(ValueError, match="decrease"):
        lm.interval_speeds(t[::-1], np.zeros((len(t), 3)), 0.2, 1.7)


def test_release_travel_counts_creep_and_overshoot():
    t = np.arange(0.0, 4.0, STATE)
    x = np.where(t < 2.0, t * 0.05, 0.1)         # stops dead at the release
    p = np.column_stack([x, 0 * x, 0 * x])
    assert lm.release_travel(t, p, 2.0) < 0.01
    creep = np.where(t < 2.0, t * 0.05, 0.1 + np.minimum(t - 2.0, 0.5) * 3e-3)
    travel = lm.release_travel(t, np.column_stack([creep, 0 * t, 0 * t]), 2.0)
    assert travel == pytest.approx(1.5, abs=0.05)
    verdict = lm.judge(lm.targets("ideal", 0.0)["release"], travel)
    assert not verdict.ok and verdict.miss == pytest.approx(0.5, abs=0.05)


def test_release_travel_starts_at_the_position_at_the_release_not_at_the_last_state():
    # 107 mm/s, states every 20 ms (d71_conservative), the arm stops dead at the release,
    # which falls 15 ms after a state: nothing travels after it.
    t = np.arange(0.0, 4.0, 0.02)
    release = 2.0 + 0.015
    x = np.minimum(t, release) * 0.107
    p = np.column_stack([x, 0 * x, 0 * x])
    assert lm.release_travel(t, p, release) == pytest.approx(0.0, abs=1e-9)
    # (the last state before it lags it by 15 ms: 1.6 mm that are not release travel)
    assert lm.release_travel(t, p, 2.0) == pytest.approx(1.605, abs=1e-3)
    # braking over 2.3 mm after the release is counted in full
    stop = np.where(t < release, x, release * 0.107 + 0.0023 * np.minimum((t - release) / 0.043,
                                                                           1.0))
    assert lm.release_travel(t, np.column_stack([stop, 0 * t, 0 * t]), release) == \
        pytest.approx(2.3, abs=1e-3)


def test_release_travel_takes_the_speed_over_more_than_two_states_a_moment_apart():
    # 110 mm/s, states every 10 ms at 0.1 mm resolution; the D71's state task woke late
    # and caught up: two states 0.4 ms apart, the last ones before the release (seen in
    # bench_release, -14.0 and -13.6 ms). The arm stops dead 5 ms after the release: 0.55 mm.
    speed, release, stop = 0.110, 2.0, 2.005
    t = np.concatenate([np.arange(1.5, 1.975, 0.01), [1.9860, 1.9864],
                        np.arange(2.0009, 2.1, 0.01)])
    x = np.round(np.minimum(t, stop) * speed / 1e-4) * 1e-4
    p = np.column_stack([x, 0 * x, 0 * x])
    # over the 0.4 ms the pose resolution says 0 or 250 mm/s; the release read 2.0 mm
    assert lm.release_travel(t, p, release) == pytest.approx(0.55, abs=0.15)
    assert np.linalg.norm(lm.velocity_before(t, p, int(np.searchsorted(t, release)) - 1)) \
        == pytest.approx(speed, abs=0.015)
    assert np.all(lm.velocity_before(t, p, 0) == 0.0)
    with pytest.raises(ValueError, match="outside"):
        lm.velocity_before(t, p, len(t))


def test_the_push_ends_when_the_zero_wrench_reaches_the_tool():
    text = "\n".join([
        "9.000 EV connect 127.0.0.1:5555",
        "10.000 EV operator 20.000 0.000 0.000 0.000 0.000 0.000",
        "12.486 RX 000009 000008 000000 000020 000000 000000 000000 000000 000000 ",
        "12.507 EV operator 0.000 0.000 0.000 0.000 0.000 0.000",
        "15.000 EV operator -20.000 0.000 0.000 0.000 0.000 0.000",
        "17.600 EV operator 0.000 0.000 0.000 0.000 0.000 0.000",
        "17.700 EV operator 0.000 0.0",            # cut short: skipped
    ])
    assert [w[0] for _, w in lm.operator_events(text)] == [20.0, 0.0, -20.0, 0.0]
    assert lm.push_ended(text, 12.5) == pytest.approx(12.507)
    assert lm.push_ended(text, 12.6) == pytest.approx(17.6)
    assert lm.push_ended(text, 12.6, 17.0) is None
    assert lm.push_ended("", 0.0) is None


def test_zero_increment_packets_from_a_wire_log():
    text = "\n".join([
        "10.000 RX 000000 000000 000000 000000 000000 000000 000000 000000 000000 ",
        "10.010 RX 000007 000008 000000 000020 000000 000000 000000 000000 000000 ",
        "10.020 RX 000008 000008 000000 000000 000000 000000 000000 000000 000000 ",
        "10.030 RX 000009 000003 000000 000000 000000 000000 000000 000000 -00001 ",
        "10.040 TX 000000 000020 000016 000000 005500 003900 000000 018000 -18000 ",
        "10.050 EV connect 127.0.0.1:4000",
        "10.060 RX 000010 000008 000000 000000 0000",
    ])
    rx = lm.parse_wire_packets(text)
    assert [(t, com) for t, com, _ in rx] == [(10.0, 0), (10.01, 8), (10.02, 8), (10.03, 3)]
    n = lm.zero_increment_packets((com, v) for _, com, v in rx)
    assert n == 1                                # the heartbeat (Com 0) is not a motion
    assert not lm.judge(lm.targets("ideal", 0.0)["zero_packets"], n).ok
    assert lm.judge(lm.targets("ideal", 0.0)["zero_packets"],
                    lm.zero_increment_packets((com, v) for _, com, v in rx[:2])).ok
    assert len(lm.parse_wire_packets(text, "TX")) == 1


def contact_series(tau: float, overshoot: float = 0.0, seed: int = 1):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 6.0, 0.002)
    wn = 4.0 / tau
    if overshoot:
        zeta = 0.3
        wd = wn * math.sqrt(1 - zeta ** 2)
        f = 10.0 * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t)
                                                   + zeta / math.sqrt(1 - zeta ** 2)
                                                   * np.sin(wd * t)))
    else:
        f = 10.0 * (1 - np.exp(-t * wn))
    return t + 100.0, f + rng.normal(0.0, 0.3, len(t))


def test_contact_fast_and_damped_passes():
    t, f = contact_series(tau=0.5)
    c = lm.contact_metrics(t, f, 100.0, 10.0)
    tg = lm.targets("ideal", 0.0)
    assert 0.2 < c.settle_s <= 1.0
    assert c.overshoot_n < 0.5                   # noise on 50 ms means only
    assert c.steady_rms_n < 0.2
    assert lm.judge(tg["contact_settle"], c.settle_s).ok
    assert lm.judge(tg["contact_overshoot"], c.overshoot_n).ok


def test_contact_slow_or_ringing_fails():
    tg = lm.targets("ideal", 0.0)
    slow = lm.contact_metrics(*contact_series(tau=2.5), 100.0, 10.0)
    assert not lm.judge(tg["contact_settle"], slow.settle_s).ok
    ringing = lm.contact_metrics(*contact_series(tau=1.5, overshoot=1.0), 100.0, 10.0)
    assert ringing.overshoot_n > 3.0
    assert not lm.judge(tg["contact_overshoot"], ringing.overshoot_n).ok
    t, f = contact_series(tau=0.5)
    never = lm.contact_metrics(t, f * 0.5, 100.0, 10.0)
    assert never.settle_s == math.inf and never.steady_rms_n > 4.0


def test_percentiles_and_nan_never_passes():
    p50, p99 = lm.percentiles_ms(np.linspace(0.001, 0.010, 1000))
    assert p50 == pytest.approx(5.5, abs=0.01) and p99 == pytest.approx(9.91, abs=0.01)
    assert all(math.isnan(v) for v in lm.percentiles_ms([]))
    assert not lm.judge(lm.targets("ideal", 0.0)["latency_p99"], math.nan).ok


def test_busy_replies_are_counted_from_the_wire_log_in_their_window():
    text = "\n".join([
        "10.000 TX 5 22 0 0 0 0 0 0 0",       # ok
        "10.010 TX 6 22 4 0 0 0 0 0 0",       # busy
        "10.020 RX 7 8 0 0 0 0 0 0 0",
        "10.030 TX 000007 000022 000004 000000 000000 000000 000000 000000 000000",  # busy
        "12.000 TX 9 22 4 0 0 0 0 0 0",       # busy, outside the window
        "10.040 EV busy 4",
    ])
    assert lm.busy_replies(text, 10.0, 11.0) == 2
    assert lm.busy_replies(text) == 3
    assert lm.busy_replies("") == 0
