"""Plots and metrics of a recorded experiment, like the seed's figures 10-21 (no ROS).

The library of ``scripts/plot_experiment.py`` (its docstring lists the figures) and of the
demo's summary: :func:`load` a bag into a :class:`Series`, :func:`plot` it, :func:`metrics`
per goal and channel, :func:`write_metrics`.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .bag import BagReader
from .metrics import response_metrics

STATUS_EXECUTING, TERMINAL = 2, {4: "succeeded", 5: "canceled", 6: "aborted"}
TOPICS = ["/flange_pose", "/ff_control/wrench_base", "/joint_states",
          "/ff_control/reduced_moments", "/force_feedback/_action/status",
          "/force_feedback/_action/feedback", "/sim_cell/apply_wrench"]
DEADBAND = {"position": 0.5, "orientation": 0.02}  # cell.yaml defaults [N], [N·m]


@dataclass
class Goal:
    """One force-feedback goal seen in the bag (times in s from the bag's start)."""

    goal_id: str
    start: float
    end: float = math.nan
    outcome: str = "running"
    feedback_t: list[float] = field(default_factory=list)
    feedback_error: list[list[float]] = field(default_factory=list)

    @property
    def mode(self) -> str:
        err = np.asarray(self.feedback_error)
        # Position mode fills error[0:3] and leaves 3..5 zero; orientation fills 2..5.
        if err.size and np.any(err[:, 3:6] != 0.0):
            return "orientation"
        return "position"


@dataclass
class Series:
    """Time series pulled out of a bag."""

    t0: int = 0
    flange_t: list[float] = field(default_factory=list)
    flange_xyz: list[tuple[float, float, float]] = field(default_factory=list)
    force_t: list[float] = field(default_factory=list)
    force_xyz: list[tuple[float, float, float]] = field(default_factory=list)
    joint_t: list[float] = field(default_factory=list)
    joints: list[list[float]] = field(default_factory=list)
    moment_t: list[float] = field(default_factory=list)
    moments: list[list[float]] = field(default_factory=list)
    push_t: list[float] = field(default_factory=list)
    push: list[list[float]] = field(default_factory=list)
    goals: dict[str, Goal] = field(default_factory=dict)


def load(bag: Path) -> Series:
    """Read the experiment topics of a bag into time series."""
    reader = BagReader(bag)
    s = Series(t0=reader.start_ns())
    # Publish times: the recorder may receive a burst of messages at one instant.
    for topic, msg, stamp in reader.decoded(TOPICS, stamp="publish"):
        t = (stamp - s.t0) * 1e-9
        if topic == "/flange_pose":
            p = msg.pose.position
            s.flange_t.append(t)
            s.flange_xyz.append((p.x, p.y, p.z))
        elif topic == "/ff_control/wrench_base":
            f = msg.wrench.force
            s.force_t.append(t)
            s.force_xyz.append((f.x, f.y, f.z))
        elif topic == "/joint_states" and len(msg.position) >= 6:
            s.joint_t.append(t)
            s.joints.append(list(msg.position[:6]))
        elif topic == "/ff_control/reduced_moments":
            s.moment_t.append(t)
            s.moments.append(list(msg.moments))
        elif topic == "/sim_cell/apply_wrench":
            w = msg.wrench
            s.push_t.append(t)
            s.push.append([w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z])
        elif topic == "/force_feedback/_action/status":
            for status in msg.status_list:
                gid = bytes(status.goal_info.goal_id.uuid).hex()
                goal = s.goals.get(gid)
                if goal is None and status.status in (1, STATUS_EXECUTING):
                    goal = s.goals[gid] = Goal(gid, t)
                if goal is not None and status.status in TERMINAL and math.isnan(goal.end):
                    goal.end, goal.outcome = t, TERMINAL[status.status]
        elif topic == "/force_feedback/_action/feedback":
            gid = bytes(msg.goal_id.uuid).hex()
            goal = s.goals.setdefault(gid, Goal(gid, t))
            goal.feedback_t.append(t)
            goal.feedback_error.append(list(msg.feedback.error))
    end = max([0.0, *s.flange_t, *s.force_t, *s.joint_t])
    for goal in s.goals.values():
        if math.isnan(goal.end):
            goal.end = goal.feedback_t[-1] if goal.feedback_t else end
    return s


def _mark_goals(ax, series: Series) -> None:
    colours = {"position": "tab:green", "orientation": "tab:purple"}
    for goal in series.goals.values():
        colour = colours[goal.mode]
        ax.axvspan(goal.start, goal.end, color=colour, alpha=0.12, lw=0)
        ax.axvline(goal.start, color=colour, lw=1.0)
        ax.axvline(goal.end, color=colour, lw=1.0, ls=":")


def _mark_pushes(ax, series: Series, index: int, scale: float = 1.0) -> None:
    if series.push_t:
        t = np.repeat(series.push_t, 2)[1:]
        v = np.repeat(np.asarray(series.push)[:, index], 2)[:-1]
        ax.plot(np.append(t, t[-1]), np.append(v, v[-1]) * scale, "--", color="tab:red",
                lw=1.0, label="operator (sim)")


def _two_panel(plt, series: Series, top: tuple, bottom: tuple, title: str, path: Path,
               index: int | None = None) -> Path:
    """One figure: ``top`` = (t, values, ylabel) over ``bottom`` = (t, values, ylabel, label),
    goals shaded on both, the operator's pushes (component ``index``) on the bottom."""
    fig, (ax_top, ax_bottom) = plt.subplots(2, 1, sharex=True, figsize=(9, 5.5))
    ax_top.plot(top[0], top[1], color="tab:blue")
    ax_top.set_ylabel(top[2])
    ax_bottom.plot(bottom[0], bottom[1], color="tab:orange", lw=0.8, label=bottom[3])
    if index is not None:
        _mark_pushes(ax_bottom, series, index)
    ax_bottom.set_ylabel(bottom[2])
    ax_bottom.set_xlabel("time [s]")
    for ax in (ax_top, ax_bottom):
        _mark_goals(ax, series)
        ax.grid(alpha=0.3)
    ax_bottom.legend(loc="best", fontsize=8)
    ax_top.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def plot(series: Series, out: Path) -> list[Path]:
    """Write the figures; return their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    paths = []
    flange = np.asarray(series.flange_xyz).reshape(-1, 3)
    force = np.asarray(series.force_xyz).reshape(-1, 3)
    for i, axis in enumerate("XYZ"):
        paths.append(_two_panel(
            plt, series, (series.flange_t, flange[:, i] * 1e3, f"flange {axis} [mm]"),
            (series.force_t, force[:, i], f"F{axis.lower()} base [N]", "F* measured"),
            f"{axis}: flange position and base-frame force (goals shaded)",
            out / f"axis_{axis}.png", index=i))
    joints = np.asarray(series.joints).reshape(-1, 6)
    moments = np.asarray(series.moments).reshape(-1, 6)
    for j in (3, 4, 5):
        paths.append(_two_panel(
            plt, series, (series.joint_t, np.degrees(joints[:, j]), f"JT{j + 1} [deg]"),
            (series.moment_t, moments[:, j], f"m{j + 1} [N·m]", f"m{j + 1} reduced"),
            f"JT{j + 1}: joint angle and reduced moment (goals shaded)",
            out / f"joint_JT{j + 1}.png"))
    return paths


def metrics(series: Series) -> list[dict[str, object]]:
    """Return one metrics row per goal and channel, from the feedback error."""
    rows = []
    for number, goal in enumerate(sorted(series.goals.values(), key=lambda g: g.start), 1):
        if len(goal.feedback_t) < 2:
            continue
        err = np.asarray(goal.feedback_error)
        t = np.asarray(goal.feedback_t)
        channels = ({"Fx": 0, "Fy": 1, "Fz": 2} if goal.mode == "position"
                    else {"m3": 2, "m4": 3, "m5": 4, "m6": 5})
        for name, index in channels.items():
            m = response_metrics(t, err[:, index], name, band_min=DEADBAND[goal.mode])
            row = {"goal": number, "mode": goal.mode, "outcome": goal.outcome,
                   "start_s": goal.start, "duration_s": goal.end - goal.start}
            row.update(m.as_dict())
            rows.append(row)
    return rows


def write_metrics(rows: list[dict[str, object]], out: Path) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    csv_path, json_path = out / "metrics.csv", out / "metrics.json"
    with open(csv_path, "w", newline="") as f:
        if rows:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    clean = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
             for r in rows]
    json_path.write_text(json.dumps(clean, indent=2))
    return [csv_path, json_path]
