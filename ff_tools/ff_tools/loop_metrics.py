"""Hand-guiding and contact metrics that can fail (issue 16, section 3); pure, numpy only.

Every function works on recorded time series, so the same code judges a run of the
simulated cell (the D71 wire log, /flange_pose, the compensated wrench) and synthetic series
in the tests:

- :func:`reaction_time`: operator push onset -> flange moved 0.1 mm from where it was [s];
- :func:`interval_speeds`: flange speed over consecutive 10 ms intervals of a window, from
  poses linearly interpolated onto the interval grid (the D71 reports poses every state
  period, at 0.1 mm resolution);
- :func:`stepping_share`: share of those intervals whose speed is below 10 % of the mean [%];
- :func:`tracking`: mean speed per newton of push (the admittance the operator feels,
  [mm/s per N]) and the ripple of the interval speeds (std/mean) [%];
- :func:`release_travel`: largest distance from the release position afterwards [mm];
  :func:`push_ended`: when the release reached the tool (sim_cell's operator events);
- :func:`zero_increment_packets`: relative motion packets whose six values are all zero;
- :func:`contact_metrics`: time to enter and stay within a band of the force target,
  overshoot past it and the steady RMS error, over 50 ms means (the sensor noise is not the
  loop's error);
- :func:`percentiles_ms`: p50 / p99 of latency samples.

:func:`targets` gives the targets of issue 16 for a timing profile and :func:`judge` a
verdict with the margin by which a figure misses. Positions are in metres, times in seconds
(one monotonic clock); the returned figures are in the units their names say.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

MOVED_M = 1e-4                 # [m] "flange moving": 0.1 mm, the pose resolution of Com 20
INTERVAL_S = 0.01              # [s] speed intervals
STOPPED_FRACTION = 0.1         # an interval below 10 % of the mean speed is "stopped"
FORCE_MEAN_S = 0.05            # [s] force means for the contact metrics
MOTION_COMS = (3, 8)           # relative motion packets (joints, flange)
#: [s] The release's speed is taken over at least this long before the last state before
#: it. Two states can come a fraction of a millisecond apart (the D71's state task woke
#: late and caught up: seen 0.4 ms), and over that the 0.1 mm pose resolution makes any
#: speed from 0 to 250 mm/s (seen: 0 and 275 mm/s at ~110 mm/s, a release read 2.0 mm for
#: 0.5 mm). Over 8 ms the resolution is +-12 mm/s.
SPEED_BASE_S = 0.008


def _series(t, values, name: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    v = np.asarray(values, dtype=float)
    if v.ndim == 1:
        v = v[:, None]
    if t.ndim != 1 or v.ndim != 2 or len(t) != len(v):
        raise ValueError(f"{name}: times {t.shape} and values {v.shape} do not match")
    if len(t) and np.any(np.diff(t) < 0):
        raise ValueError(f"{name}: sample times must not decrease")
    return t, v


def _position_at(t: np.ndarray, p: np.ndarray, when: float) -> np.ndarray:
    """The last sample at or before ``when`` (the first one if none is)."""
    i = int(np.searchsorted(t, when, side="right")) - 1
    return p[max(i, 0)]


def reaction_time(t, position, t_onset: float, moved: float = MOVED_M) -> float:
    """Time from ``t_onset`` until the position is ``moved`` [m] away from where it was.

    Args:
        t: sample times [s], not decreasing.
        position: (n, 3) or (n,) positions [m].
        t_onset: push onset [s]; the reference is the last sample at or before it.
        moved: distance that counts as moving [m] (a hair below it counts: quantised poses).

    Returns:
        Reaction time [s]; ``inf`` if the flange never moved that far.

    Raises:
        ValueError: shapes differ, times decrease or no sample before the onset.
    """
    t, p = _series(t, position, "position")
    if not len(t) or t[0] > t_onset:
        raise ValueError(f"no position sample at or before the onset {t_onset:.3f} s")
    ref = _position_at(t, p, t_onset)
    after = t > t_onset
    dist = np.linalg.norm(p[after] - ref, axis=1)
    hit = np.flatnonzero(dist >= moved * (1 - 1e-6))
    return float(t[after][hit[0]] - t_onset) if len(hit) else math.inf


def interval_speeds(t, position, t0: float, t1: float, interval: float = INTERVAL_S
                    ) -> np.ndarray:
    """Flange speed [m/s] over each ``interval`` of [t0, t1] (interpolated poses).

    Raises:
        ValueError: the samples do not cover [t0, t1] or it holds no whole interval.
    """
    t, p = _series(t, position, "position")
    if not len(t) or t[0] > t0 or t[-1] < t1:
        span = f"{t[0]:.3f}..{t[-1]:.3f}" if len(t) else "none"
        raise ValueError(f"samples ({span} s) do not cover the window {t0:.3f}..{t1:.3f} s")
    n = int(math.floor((t1 - t0) / interval + 1e-9))
    if n < 1:
        raise ValueError(f"window {t1 - t0:.4f} s holds no {interval} s interval")
    grid = t0 + interval * np.arange(n + 1)
    g = np.column_stack([np.interp(grid, t, p[:, k]) for k in range(p.shape[1])])
    return np.linalg.norm(np.diff(g, axis=0), axis=1) / interval


def stepping_share(speeds, fraction: float = STOPPED_FRACTION) -> float:
    """Share of intervals whose speed is below ``fraction`` of the mean speed [%].

    A flange that does not move at all is 100 % stepping (it is stopped all the time).
    """
    v = np.asarray(speeds, dtype=float)
    if not len(v):
        raise ValueError("no interval speeds")
    mean = float(v.mean())
    if mean <= 0.0:
        return 100.0
    return float(np.mean(v < fraction * mean) * 100.0)


@dataclass(frozen=True)
class Tracking:
    """Flange speed under a held push."""

    mean_speed_mm_s: float
    admittance_mm_s_per_n: float
    ripple_percent: float
    peak_speed_mm_s: float


def tracking(speeds, push_n: float) -> Tracking:
    """Mean speed, speed per newton of ``push_n``, ripple (std/mean) and the peak speed.

    Raises:
        ValueError: no speeds or a push that is not positive.
    """
    v = np.asarray(speeds, dtype=float)
    if not len(v):
        raise ValueError("no interval speeds")
    if not push_n > 0:
        raise ValueError(f"push {push_n} N must be > 0")
    mean = float(v.mean())
    ripple = float(v.std() / mean * 100.0) if mean > 0 else math.inf
    return Tracking(mean * 1e3, mean * 1e3 / push_n, ripple, float(v.max()) * 1e3)


def release_travel(t, position, t_release: float, t_end: float = math.inf) -> float:
    """Largest distance [mm] from the position at ``t_release`` over (t_release, t_end].

    The position at the release is carried on from the last sample before it at the speed
    of the last interval before it (the local speed: a blended stream's speed varies
    within a step): the D71 reports every 10-20 ms, and the last sample
    before the release lags it by up to a state period (at 107 mm/s: up to 1-2 mm that
    the flange travelled while the hand still pushed). Interpolating to the next sample
    instead would count part of the braking after the release as before it. The speed is
    :func:`velocity_before` that sample (over at least :data:`SPEED_BASE_S`).
    """
    t, p = _series(t, position, "position")
    if not len(t) or t[0] > t_release:
        raise ValueError(f"no position sample at or before the release {t_release:.3f} s")
    i = int(np.searchsorted(t, t_release, side="right")) - 1
    ref = p[i] + velocity_before(t, p, i) * (t_release - t[i])
    after = (t > t_release) & (t <= t_end)
    if not after.any():
        return 0.0
    return float(np.max(np.linalg.norm(p[after] - ref, axis=1)) * 1e3)


def velocity_before(t, position, i: int) -> np.ndarray:
    """The velocity [m/s] (one row of ``position`` per second) at sample ``i``: from the
    latest earlier sample at least :data:`SPEED_BASE_S` before it (the first sample when
    none is; zeros for the first sample itself).

    The local speed (a blended stream's speed varies within a step), but never over a gap
    so short that the pose resolution decides it.
    """
    t, p = _series(t, position, "position")
    if not 0 <= i < len(t):
        raise ValueError(f"sample {i} outside 0..{len(t) - 1}")
    k = int(np.searchsorted(t, t[i] - SPEED_BASE_S, side="right")) - 1
    k = max(min(k, i - 1), 0)
    if k == i or t[i] <= t[k]:
        return np.zeros(p.shape[1])
    return (p[i] - p[k]) / (t[i] - t[k])


def operator_events(text: str) -> list[tuple[float, tuple[float, ...]]]:
    """The simulated cell's operator wrench changes in a D71 wire log.

    sim_cell writes ``<t> EV operator fx fy fz tx ty tz`` when the hand's wrench at the tool
    changes (a push begins or ends), on the wire log's monotonic clock.

    Returns:
        ``(monotonic time [s], (fx, fy, fz [N], tx, ty, tz [N·m]))`` per change, in order.
    """
    out = []
    for line in text.splitlines():
        parts = line.split()
        if len(parts) != 9 or parts[1] != "EV" or parts[2] != "operator":
            continue
        try:
            out.append((float(parts[0]), tuple(float(v) for v in parts[3:9])))
        except ValueError:
            continue
    return out


def push_ended(text: str, after: float, before: float = math.inf) -> float | None:
    """When the push ended at the tool: the first all-zero operator wrench in (after, before].

    The release travel counts from there: what the hand's release command spent reaching
    the simulated tool (the bench's DDS hop) is the test rig's, not the cell's (a real hand
    acts on the tool directly). None when the log has no such event (an older cell).
    """
    for t, wrench in operator_events(text):
        if after < t <= before and not any(wrench):
            return t
    return None


def zero_increment_packets(packets) -> int:
    """Count the relative motion packets (Com 3, 8) whose six wire values are all zero.

    Args:
        packets: iterable of ``(com, values)`` with the packet's integer wire values.
    """
    return sum(1 for com, values in packets
               if int(com) in MOTION_COMS and not any(int(v) for v in values))


def parse_wire_packets(text: str, direction: str = "RX"
                       ) -> list[tuple[float, int, tuple[int, ...]]]:
    """Packets of a D71 wire log (``<t> RX|TX <id> <com> <sub> <v1>..<v6>`` lines).

    Returns:
        ``(monotonic time [s], com, six wire values)`` per packet of ``direction``; lines
        that are events or cut short are skipped.
    """
    out = []
    for line in text.splitlines():
        parts = line.split()
        if len(parts) != 11 or parts[1] != direction:
            continue
        try:
            out.append((float(parts[0]), int(parts[3]), tuple(int(v) for v in parts[5:11])))
        except ValueError:
            continue
    return out


def busy_replies(text: str, t0: float = -math.inf, t1: float = math.inf) -> int:
    """Count the D71's replies 4 (busy: the motion was dropped) in a wire log between t0, t1."""
    count = 0
    for line in text.splitlines():
        parts = line.split()
        if len(parts) != 11 or parts[1] != "TX":
            continue
        try:     # fields are zero-padded on the wire log (000022)
            if int(parts[3]) == 22 and int(parts[4]) == 4 and t0 <= float(parts[0]) <= t1:
                count += 1
        except ValueError:
            continue
    return count


@dataclass(frozen=True)
class Contact:
    """Force response to a contact set point (from the goal start)."""

    settle_s: float
    overshoot_n: float
    steady_rms_n: float


def contact_metrics(t, force, t0: float, target: float, band: float = 0.5,
                    steady_s: float = 2.0, mean_s: float = FORCE_MEAN_S) -> Contact:
    """Settling into ``target ± band``, overshoot past it and the steady RMS error.

    The force is averaged over ``mean_s`` bins from ``t0``; settling is the start of the
    last bin after which every bin stays in the band (``inf`` if the last bin is outside);
    overshoot is the largest excursion past the target, on the far side from the force at
    ``t0``; the RMS error is over the bins of the last ``steady_s`` seconds.

    Raises:
        ValueError: no samples after ``t0``.
    """
    t, f = _series(t, force, "force")
    f = f[:, 0]
    keep = t >= t0
    t, f = t[keep], f[keep]
    if not len(t):
        raise ValueError(f"no force samples after {t0:.3f} s")
    bins = np.floor((t - t0) / mean_s).astype(int)
    idx, start = np.unique(bins, return_index=True)
    means = np.add.reduceat(f, start) / np.diff(np.append(start, len(f)))
    tt = t0 + idx * mean_s
    outside = np.abs(means - target) > band
    if not outside.any():
        settle = 0.0
    elif outside[-1]:
        settle = math.inf
    else:
        settle = float(tt[np.flatnonzero(outside)[-1] + 1] - t0)
    direction = 1.0 if target >= means[0] else -1.0
    overshoot = float(max(0.0, np.max((means - target) * direction)))
    tail = tt >= tt[-1] - steady_s
    rms = float(np.sqrt(np.mean((means[tail] - target) ** 2)))
    return Contact(settle, overshoot, rms)


def percentiles_ms(latencies_s) -> tuple[float, float]:
    """(p50, p99) of latencies [s], in ms (NaN for none)."""
    v = np.asarray(latencies_s, dtype=float)
    if not len(v):
        return math.nan, math.nan
    return float(np.percentile(v, 50) * 1e3), float(np.percentile(v, 99) * 1e3)


# --- targets ------------------------------------------------------------------------------

@dataclass(frozen=True)
class Target:
    """One target: ``low <= figure <= high`` (either side may be open)."""

    name: str
    unit: str
    low: float = -math.inf
    high: float = math.inf

    def text(self) -> str:
        if math.isfinite(self.low) and math.isfinite(self.high):
            return f"{self.low:g}..{self.high:g} {self.unit}"
        if math.isfinite(self.high):
            return f"<= {self.high:g} {self.unit}"
        return f">= {self.low:g} {self.unit}"


@dataclass(frozen=True)
class Verdict:
    """A figure against its target; ``miss`` is how far outside it is (0 when met)."""

    target: Target
    value: float
    ok: bool
    miss: float


def judge(target: Target, value: float) -> Verdict:
    """Judge ``value``; NaN never passes (a figure that could not be taken is a miss)."""
    if math.isnan(value):
        return Verdict(target, value, False, math.nan)
    if value > target.high:
        return Verdict(target, value, False, value - target.high)
    if value < target.low:
        return Verdict(target, value, False, target.low - value)
    return Verdict(target, value, True, 0.0)


def targets(profile: str, command_latency: float) -> dict[str, Target]:
    """The targets of issue 16 for a timing profile (reaction depends on it).

    Args:
        profile: the timing profile's name (``ideal`` or another).
        command_latency: the profile's packet-in -> motion-start latency [s].
    """
    reaction_ms = 60.0 if profile == "ideal" else 2e3 * command_latency + 20.0
    return {
        "reaction": Target("reaction", "ms", high=reaction_ms),
        "stepping": Target("stepping", "%", high=5.0),
        "admittance": Target("admittance", "mm/s/N", low=5.0),
        "peak_speed": Target("peak speed", "mm/s", high=250.0),
        "ripple": Target("ripple", "%", high=20.0),
        "release": Target("release travel", "mm", high=1.0),
        "zero_packets": Target("zero-increment packets", "", high=0.0),
        "contact_settle": Target("contact settle", "s", high=1.0),
        "contact_overshoot": Target("contact overshoot", "N", high=1.0),
        "latency_p99": Target("PC latency p99", "ms", high=5.0),
    }
