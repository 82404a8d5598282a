"""Flange speed under a held push, from a loops-bench bag (issue 16, "measured and reported").

The loops bench (:mod:`ff_tools.bench.loops`) records each timing profile's run into an MCAP
bag with the cell's recorder (:data:`BAG_TOPICS`) and writes the phase marks of every held
push into :data:`MARKS_FILE` in the bag folder: which loop mode ran, and the wall-clock
(ROS ``system_time``) instants of the goal start, the push onset, the release and the goal
end. :func:`traces` reads both back and turns the bag's ``/flange_pose`` (header stamps: the
bridge's receive time of each D71 state) into the flange speed over 10 ms intervals around
each push, with the figures of :mod:`ff_tools.loop_metrics` taken from the same poses;
:func:`figure` draws one panel per loop on a shared time axis from the push onset, the push
shaded, the admittance target and the speed cap as lines; :func:`plot_bag` writes the PNG.

No rclpy: the bag is decoded from its own schemas (:class:`ff_tools.bag.BagReader`).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import loop_metrics as lm
from .bag import BagReader

MARKS_FILE = "push_marks.json"
MARKS_VERSION = 1
POSE_TOPIC = "/flange_pose"
#: What the bench records: poses, joints, controller status, the compensated base wrench, the
#: simulated operator's pushes and the force-feedback goals' status and feedback.
BAG_TOPICS = [POSE_TOPIC, "/joint_states", "/kawasaki/status", "/ff_control/wrench_base",
              "/sim_cell/apply_wrench", "/force_feedback/_action/status",
              "/force_feedback/_action/feedback"]
ADMITTANCE_TARGET = 5.0        # [mm/s per N] issue 16's admittance target
SPEED_CAP_MM_S = 250.0         # [mm/s] issue 16: "never above 250 mm/s"
STEADY_WINDOW_S = 1.5          # [s] the last part of the push the figures judge
BEFORE_S = 0.3                 # [s] drawn before the onset
AFTER_S = 1.0                  # [s] drawn after the release


class PushPlotError(RuntimeError):
    """A bag or marks file that cannot give the flange speed of its pushes."""


@dataclass
class Push:
    """One held push of the bench: its loop, its run number and its phases [ns, wall clock]."""

    mode: str
    run: int
    force_n: float
    start_ns: int
    onset_ns: int
    release_ns: int
    end_ns: int


@dataclass
class Marks:
    """The phase marks of one profile's bag.

    Attributes:
        profile: the D71 timing profile the cell ran on.
        command_latency_s: that profile's command latency [s].
        modes: the loops in the order they ran.
        default_mode: the loop config/cell.yaml selects ("" if none of them).
        seed_mode: the seed-style loop's name.
        pushes: every held push, in order.
    """

    profile: str
    command_latency_s: float
    modes: list[str]
    default_mode: str
    seed_mode: str
    pushes: list[Push] = field(default_factory=list)


def write_marks(folder: Path | str, marks: Marks) -> Path:
    """Write (replace atomically) the marks file in ``folder``; return its path."""
    path = Path(folder) / MARKS_FILE
    tmp = path.with_name(f".{MARKS_FILE}.tmp")
    tmp.write_text(json.dumps({"version": MARKS_VERSION, **asdict(marks)}, indent=1) + "\n")
    os.replace(tmp, path)
    return path


def read_marks(folder: Path | str) -> Marks:
    """Read the marks file of a bench bag.

    Raises:
        PushPlotError: no marks file, not JSON, another version or a field missing.
    """
    path = Path(folder) / MARKS_FILE
    if not path.is_file():
        raise PushPlotError(f"no {MARKS_FILE} in {folder}: not a bag of the loops bench")
    try:
        data = json.loads(path.read_text())
        if data.get("version") != MARKS_VERSION:
            raise PushPlotError(f"{path}: version {data.get('version')!r}, this reader "
                                f"reads {MARKS_VERSION}")
        pushes = [Push(**p) for p in data["pushes"]]
        return Marks(data["profile"], float(data["command_latency_s"]), list(data["modes"]),
                     data["default_mode"], data["seed_mode"], pushes)
    except (ValueError, KeyError, TypeError) as err:
        raise PushPlotError(f"{path} is not a marks file: {err}") from err


@dataclass
class SpeedTrace:
    """Flange speed around one push, and the push's figures from the same poses.

    Attributes:
        t: start of each 10 ms interval, from the push onset [s].
        mm_s: flange speed over each interval [mm/s].
        release_s: the release, from the onset [s].
        stepping: share of stopped intervals in the last 1.5 s of the push [%].
        admittance: mean speed there per newton of push [mm/s per N].
        ripple: std/mean of the speed there [%].
        release_mm: flange travel after the release [mm].
    """

    push: Push
    t: np.ndarray
    mm_s: np.ndarray
    release_s: float
    stepping: float
    admittance: float
    ripple: float
    release_mm: float


def flange_poses(reader: BagReader) -> tuple[np.ndarray, np.ndarray]:
    """Return (header stamp [s, wall clock], flange position [m] (n, 3)) sorted by stamp.

    Raises:
        PushPlotError: the bag has no /flange_pose.
    """
    rows = []
    for _, msg, _ in reader.decoded([POSE_TOPIC]):
        p = msg.pose.position
        rows.append((msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, p.x, p.y, p.z))
    if not rows:
        raise PushPlotError(f"no {POSE_TOPIC} in {reader.folder}")
    a = np.array(rows)
    a = a[np.argsort(a[:, 0], kind="stable")]
    return a[:, 0], a[:, 1:]


def push_trace(t, position, push: Push, before: float = BEFORE_S, after: float = AFTER_S
               ) -> SpeedTrace:
    """The flange speed from ``before`` the onset to ``after`` the release, and the figures.

    Args:
        t: pose times [s, wall clock], not decreasing.
        position: (n, 3) flange positions [m].
        push: the push's marks.

    Raises:
        PushPlotError: the poses do not cover the push.
    """
    onset, release, end = push.onset_ns * 1e-9, push.release_ns * 1e-9, push.end_ns * 1e-9
    t = np.asarray(t, dtype=float)
    if not len(t) or t[0] > onset or t[-1] < release:
        span = f"{t[0] - onset:+.3f}..{t[-1] - onset:+.3f} s" if len(t) else "none"
        raise PushPlotError(f"{push.mode} run {push.run}: the poses ({span} from its onset) "
                            f"do not cover the push (0..{release - onset:.3f} s)")
    lo, hi = max(onset - before, float(t[0])), min(release + after, float(t[-1]))
    try:
        speeds = lm.interval_speeds(t, position, lo, hi)
        steady = lm.interval_speeds(t, position, release - STEADY_WINDOW_S, release)
        release_mm = lm.release_travel(t, position, release, end)
    except ValueError as err:
        raise PushPlotError(f"{push.mode} run {push.run}: {err}") from err
    tracking = lm.tracking(steady, push.force_n)
    return SpeedTrace(push, lo - onset + lm.INTERVAL_S * np.arange(len(speeds)), speeds * 1e3,
                      release - onset, lm.stepping_share(steady),
                      tracking.admittance_mm_s_per_n, tracking.ripple_percent, release_mm)


def traces(bag: Path | str) -> tuple[Marks, dict[str, list[SpeedTrace]]]:
    """Read a bench bag and its marks: {loop: its pushes' speed traces} in run order.

    Raises:
        PushPlotError: no marks, no poses or poses that do not cover a push.
        BagError: the bag cannot be read.
    """
    marks = read_marks(bag)
    t, p = flange_poses(BagReader(bag))
    out: dict[str, list[SpeedTrace]] = {m: [] for m in marks.modes}
    for push in marks.pushes:
        out.setdefault(push.mode, []).append(push_trace(t, p, push))
    return marks, out


def shown_modes(marks: Marks, all_modes: bool = False) -> list[str]:
    """The loops drawn: the seed-style one and the default (every loop with ``all_modes``)."""
    if all_modes:
        rest = [m for m in marks.modes if m != marks.seed_mode]
        return [marks.seed_mode, *rest] if marks.seed_mode in marks.modes else rest
    return [m for m in (marks.seed_mode, marks.default_mode) if m and m in marks.modes]


def _label(marks: Marks, mode: str) -> str:
    if mode == marks.default_mode:
        return f"{mode} (default)"
    if mode == marks.seed_mode:
        return f"{mode} (the seed's loop)"
    return mode


def figure(bag: Path | str, all_modes: bool = False):
    """Return the matplotlib figure of a bench bag: one panel per loop (Agg backend).

    Raises:
        PushPlotError: as :func:`traces`, or no push of the loops to draw.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    marks, by_mode = traces(bag)
    modes = [m for m in shown_modes(marks, all_modes) if by_mode.get(m)]
    if not modes:
        raise PushPlotError(f"{bag}: no push of {shown_modes(marks, all_modes)} in the marks")
    force = by_mode[modes[0]][0].push.force_n
    target = ADMITTANCE_TARGET * force
    peak = max(float(np.max(tr.mm_s, initial=0.0)) for m in modes for tr in by_mode[m])
    height = 1.6 + 2.3 * len(modes)            # [in]
    fig, axes = plt.subplots(len(modes), 1, sharex=True, sharey=True, squeeze=False,
                             figsize=(9.0, height))
    for ax, mode in zip(axes[:, 0], modes, strict=True):
        runs = by_mode[mode]
        for tr in runs[1:]:                    # later pushes behind, thin
            ax.plot(tr.t, tr.mm_s, color="0.6", lw=0.7, label="other pushes"
                    if tr is runs[1] else None)
        first = runs[0]
        ax.plot(first.t, first.mm_s, color="tab:blue", lw=1.2, label="first push")
        ax.axvspan(0.0, first.release_s, color="tab:orange", alpha=0.15, lw=0,
                   label=f"push {force:g} N")
        ax.axhline(target, color="tab:green", ls="--", lw=1.0,
                   label=f"target {target:g} mm/s ({ADMITTANCE_TARGET:g} mm/s/N)")
        ax.axhline(SPEED_CAP_MM_S, color="tab:red", ls=":", lw=1.2,
                   label=f"cap {SPEED_CAP_MM_S:g} mm/s")
        med = {k: float(np.median([getattr(tr, k) for tr in runs]))
               for k in ("stepping", "admittance", "ripple", "release_mm")}
        ax.set_title(f"{_label(marks, mode)}: stepping {med['stepping']:.0f} %, admittance "
                     f"{med['admittance']:.2f} mm/s/N, ripple {med['ripple']:.0f} %, release "
                     f"{med['release_mm']:.1f} mm", fontsize=10, loc="left")
        ax.set_ylabel("speed [mm/s]")
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylim(0.0, max(1.15 * SPEED_CAP_MM_S, 1.1 * peak))
    axes[-1, 0].set_xlabel("time from push onset [s]")
    n = len(by_mode[modes[0]])
    fig.suptitle(f"Flange speed under a held {force:g} N push, timing profile {marks.profile} "
                 f"(command latency {marks.command_latency_s * 1e3:g} ms)\n"
                 f"from the bench's bag: /flange_pose over 10 ms intervals; figures: median of "
                 f"{n} push(es), last {STEADY_WINDOW_S:g} s of the push", fontsize=10)
    handles, labels = [], []
    for ax in axes[:, 0]:
        for h, label in zip(*ax.get_legend_handles_labels(), strict=True):
            if label not in labels:
                handles.append(h)
                labels.append(label)
    fig.tight_layout(rect=(0.0, 0.3 / height, 1.0, 1.0))  # legend below
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8,
               frameon=False)
    return fig


def plot_bag(bag: Path | str, out: Path | str, all_modes: bool = False) -> Path:
    """Write ``flange_speed_<profile>.png`` (``..._all_modes.png``) of a bench bag into ``out``.

    Raises:
        PushPlotError, BagError: as :func:`figure`.
    """
    import matplotlib.pyplot as plt

    fig = figure(bag, all_modes)
    try:
        profile = read_marks(bag).profile
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"flange_speed_{profile}{'_all_modes' if all_modes else ''}.png"
        fig.savefig(path, dpi=100)
    finally:
        plt.close(fig)
    return path

