#!/usr/bin/env python3
"""The main job: a scripted experiment on the simulated cell, recorded, plotted, measured.

    ./run demo [--out DIR] [--keep-going] [--profile d71_conservative|ideal]

Steps: bringup with recording; bias of the sensor; hand guiding in position mode while a
simulated operator pushes the tool along +X; orientation mode while the operator twists it;
a contact run pressing 10 N down on a table with a set point; stop; the cell shut down so the
bag is finalised; figures and metrics from the bag. Prints where the bag and the figures
are and a summary (also ``summary.json``). The simulated D71 runs on a controller timing
profile (``config/d71_timing_<profile>.yaml``; default ``d71_conservative``, issue 16: the
demo runs on the conservative one); the summary says which. Exits 1 as soon as a step fails
(``--keep-going`` runs the rest anyway), after stopping the cell and plotting what was
recorded.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from ff_tools.domain import claim_domain_id
from ff_tools.processes import ChildSpec, Supervisor, SupervisorError, pause, stop_on_signals

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

SIM_TOOL_TIP = 0.15  # [m] sim_cell's tool tip along the sensor's z axis (its default)
PUSH_FORCE = 20.0  # [N] operator's push along +X in base_link
PUSH_TORQUE = 1.5  # [N·m] operator's twist about base z
# [s] the push: at the default admittance (5.5 mm/s per N, auto) 20 N moves the flange
# ~107 mm/s, so 1 s is ~0.1 m; 3 s drove it into a singular configuration.
PUSH_S = 1.0
CONTACT_FORCE = 10.0  # [N] pressed down on the table
# The simulated cell shares a small machine with everything else: a scheduling hiccup of a
# few hundred ms must not end a goal as "sensor stale" (cell.yaml keeps 0.1 s for the robot).
SIM_SENSOR_TIMEOUT = 0.5  # [s]
PROFILE_FILES = {"d71_conservative": "d71_timing_conservative.yaml",
                 "ideal": "d71_timing_ideal.yaml"}


class StepFailed(Exception):
    """A demo step did not do what it should."""


@dataclass
class Step:
    name: str
    ok: bool = False
    seconds: float = 0.0
    detail: str = ""


@dataclass
class Demo:
    out: Path
    keep_going: bool
    steps: list[Step] = field(default_factory=list)
    started: float = field(default_factory=time.monotonic)
    profile: str = ""

    def run(self, name: str, fn) -> bool:
        step = Step(name)
        self.steps.append(step)
        print(f"\n== {name}", flush=True)
        t0 = time.monotonic()
        try:
            step.detail = fn() or ""
            step.ok = True
        except Exception as err:  # noqa: BLE001 - every failure is reported as the step's
            step.detail = f"{type(err).__name__}: {err}"
        step.seconds = time.monotonic() - t0
        print(f"   {'ok' if step.ok else 'FAILED'} ({step.seconds:.1f} s) {step.detail}",
              flush=True)
        return step.ok or self.keep_going

    @property
    def ok(self) -> bool:
        return bool(self.steps) and all(s.ok for s in self.steps)


def _flange(client):
    pose = client.state.flange.pose
    p, q = pose.position, pose.orientation
    return (p.x, p.y, p.z), (q.x, q.y, q.z, q.w)


def _sensor_z_in_base(q) -> tuple[float, float, float]:
    x, y, z, w = q  # third column of the rotation matrix of a unit quaternion
    return (2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))


def _force(client) -> tuple[float, float, float]:
    f = client.state.wrench_base.wrench.force
    return f.x, f.y, f.z


def _mean_force(client, seconds: float = 0.5) -> tuple[float, float, float]:
    samples = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        samples.append(_force(client))
        pause(0.02)
    return tuple(sum(s[i] for s in samples) / len(samples) for i in range(3))


def step_bias(client) -> str:
    """Tare the sensor at rest; the compensated force must stay near zero.

    The netft node announces the tare on /netft/bias_offset and ff_control adds it back
    before compensating (its tool and mounting model describes raw readings).
    """
    response = client.trigger("/netft/bias", 15.0)
    if not response.success:
        raise StepFailed(f"/netft/bias refused: {response.message}")
    pause(0.5)
    residual = _mean_force(client)
    if max(abs(v) for v in residual) > 2.0:
        raise StepFailed(f"F* at rest {_round(residual)} N after the tare")
    return f"{response.message}; F* at rest {_round(residual)} N"


def step_position(client) -> str:
    """Hand guiding: zero set point, the operator pushes +X, the robot must yield along +X."""
    from ff_tools.client import make_goal

    client.prime_push()     # pushes reach sim_cell at once from here (no ack wait per push)
    start, _ = _flange(client)
    handle = client.start_feedback(make_goal("position"))
    pause(1.0)
    client.push(force=(PUSH_FORCE, 0.0, 0.0))
    pause(PUSH_S)
    client.push()
    pause(2.0)
    pushed, _ = _flange(client)
    cancelled = client.cancel_all()
    status, result = client.result(handle, 20.0)
    moved = [1e3 * (b - a) for a, b in zip(start, pushed, strict=True)]
    if result.reason != result.REASON_CANCELLED:
        raise StepFailed(f"goal ended by itself ({result.reason}): {result.message}")
    if moved[0] < 5.0:
        raise StepFailed(f"flange moved {_round(moved)} mm; want > 5 mm along +X")
    return (f"{result.cycles} cycles, flange moved {_round(moved)} mm under a {PUSH_FORCE:g} N "
            f"push, {cancelled} goal cancelled")


def step_orientation(client) -> str:
    """Orientation mode: the operator twists the tool, the wrist joints must follow."""
    from ff_tools.client import make_goal

    before = list(client.state.joints.position)
    handle = client.start_feedback(make_goal("orientation"))
    pause(1.0)
    client.push(torque=(0.0, 0.0, PUSH_TORQUE))
    pause(3.0)
    client.push()
    pause(2.0)
    after = list(client.state.joints.position)
    client.cancel_all()
    _status, result = client.result(handle, 20.0)
    turned = [math.degrees(b - a) for a, b in zip(before, after, strict=True)]
    if result.reason != result.REASON_CANCELLED:
        raise StepFailed(f"goal ended by itself ({result.reason}): {result.message}")
    if max(abs(v) for v in turned[2:]) < 0.5:
        raise StepFailed(f"joints turned {_round(turned)} deg; want > 0.5 deg on JT3..JT6")
    return (f"{result.cycles} cycles, joints turned {_round(turned)} deg under a "
            f"{PUSH_TORQUE:g} N·m twist")


def step_contact(client) -> str:
    """Contact: a table 5 mm under the tool tip; press it with 10 N through the set point."""
    from ff_tools.client import make_goal

    position, q = _flange(client)
    axis = _sensor_z_in_base(q)
    if axis[2] > -0.5:
        raise StepFailed(f"tool axis {_round(axis)} does not point down; no table contact")
    tip_z = position[2] + SIM_TOOL_TIP * axis[2]
    with client.table(tip_z - 0.005):
        handle = client.start_feedback(make_goal("position", {"fz": -CONTACT_FORCE}, 10.0))
        _status, result = client.result(handle, 60.0)
        pressed = _mean_force(client, 0.5)
    if result.reason != result.REASON_DURATION:
        raise StepFailed(f"goal ended early ({result.reason}): {result.message}")
    if abs(pressed[2] - CONTACT_FORCE) > 2.0:
        raise StepFailed(f"F*z {pressed[2]:.1f} N at the end; want {CONTACT_FORCE:g} ± 2 N")
    return (f"{result.cycles} cycles, F*z {pressed[2]:.2f} N on the table (set point "
            f"fz=-{CONTACT_FORCE:g}), final error {_round(result.final_error[:3])} N")


def step_stop(client) -> str:
    """Stop: no goal left running, the operator released, the robot at rest."""
    client.push()
    client.cancel_all()
    client.wait_for(lambda: not client.state.active_goals(), 10.0, "no active goal")
    return "no goal running"


def _round(values, digits: int = 2) -> list[float]:
    return [round(float(v), digits) for v in values]


def _cell_params() -> dict:
    import yaml

    data = yaml.safe_load((ROOT / "config" / "cell.yaml").read_text())
    return {node: block["ros__parameters"] for node, block in data.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path,
                        help="output folder (default: out/demo-<date>-<time>)")
    parser.add_argument("--keep-going", action="store_true", help="run every step anyway")
    parser.add_argument("--profile", choices=tuple(PROFILE_FILES), default="d71_conservative",
                        help="controller timing profile of the simulated D71")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    out = args.out or ROOT / "out" / time.strftime("demo-%Y%m%d-%H%M%S")
    if out.exists() and any(out.iterdir()):
        print(f"demo: {out} exists and is not empty", file=sys.stderr)
        return 2
    bag, plots = out / "bag", out / "plots"
    # A domain of its own, so a cell already running elsewhere on this machine is not joined.
    if "ROS_DOMAIN_ID" not in os.environ:
        os.environ["ROS_DOMAIN_ID"] = str(claim_domain_id())
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE",
                          str(ROOT / "config" / "fastdds_loopback.xml"))
    demo = Demo(out, args.keep_going)
    demo.profile = args.profile
    timing_file = ROOT / "config" / PROFILE_FILES[args.profile]
    print(f"demo: output in {out} (ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']})", flush=True)
    print(f"demo: simulation on a shared machine: ff_control sensor_timeout "
          f"{SIM_SENSOR_TIMEOUT} s (cell.yaml: 0.1 s); controller timing profile "
          f"{args.profile} ({timing_file.relative_to(ROOT)})", flush=True)

    cell = Supervisor([ChildSpec(
        "bringup", [sys.executable, str(HERE / "bringup.py"), "--ports", "free", "--record",
                    str(bag), "--log-dir", str(out / "logs"), "--no-status",
                    "-p", f"ff_control.sensor_timeout={SIM_SENSOR_TIMEOUT}",
                    "-p", f"sim_cell.d71_timing_file={timing_file}"],
        "cell ready", stop_timeout=60.0)], out / "logs")
    client = None
    try:
        def start_cell() -> str:
            nonlocal client
            from ff_tools.client import CellClient

            cell.start_all(ready_timeout=150.0)
            client = CellClient("demo")
            client.wait_connected(30.0)
            client.wait_for(lambda: client.state.flange is not None
                            and client.state.joints is not None, 10.0, "robot state")
            return f"bringup pid {cell.child('bringup').pid}, recording to {bag}"

        steps = [("bringup with recording", start_cell),
                 ("bias", lambda: step_bias(client)),
                 ("hand guiding, position mode, operator push +X",
                  lambda: step_position(client)),
                 ("orientation mode, operator twist", lambda: step_orientation(client)),
                 (f"contact with set point fz=-{CONTACT_FORCE:g} N",
                  lambda: step_contact(client)),
                 ("stop", lambda: step_stop(client))]
        for name, fn in steps:
            if not demo.run(name, fn):
                break
            cell.check()
    except SupervisorError as err:
        demo.steps.append(Step("cell", False, 0.0, str(err)))
        print(f"demo: {err}", flush=True)
    finally:
        if client is not None:
            client.close()

        def shut_down() -> str:
            codes = cell.stop_all()
            if codes.get("bringup") not in (0, None):
                raise StepFailed(f"bringup exited with {codes['bringup']}: "
                                 f"{cell.child('bringup').last_lines()}")
            if not (bag / "metadata.yaml").is_file():
                raise StepFailed(f"no finalised bag in {bag}")
            return "cell stopped, bag finalised"

        demo.keep_going = True
        demo.run("shut down, finalise the bag", shut_down)
    if (bag / "metadata.yaml").is_file():
        demo.run("plots and metrics", lambda: _plots(bag, plots))
    return _summary(demo, bag, plots)


def _plots(bag: Path, plots: Path) -> str:
    from ff_tools import plots as plot_experiment

    series = plot_experiment.load(bag)
    figures = plot_experiment.plot(series, plots)
    rows = plot_experiment.metrics(series)
    plot_experiment.write_metrics(rows, plots)
    keys = ["goal", "mode", "channel", "peak", "settling_time", "overshoot_percent",
            "steady_state_error"]
    from ff_tools.metrics import format_table

    print(format_table([{k: r[k] for k in keys} for r in rows]), flush=True)
    return f"{len(figures)} figures, {len(rows)} metric rows in {plots}"


def _summary(demo: Demo, bag: Path, plots: Path) -> int:
    elapsed = time.monotonic() - demo.started
    counts, size = {}, 0
    if (bag / "metadata.yaml").is_file():
        import yaml

        info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        counts = {t["topic_metadata"]["name"]: t["message_count"]
                  for t in info["topics_with_message_count"]}
        size = sum(p.stat().st_size for p in bag.iterdir())
    summary = {"ok": demo.ok, "seconds": round(elapsed, 1), "timing_profile": demo.profile,
               "bag": str(bag),
               "bag_bytes": size, "message_counts": counts,
               "figures": sorted(str(p) for p in plots.glob("*.png")),
               "metrics": str(plots / "metrics.csv"),
               "steps": [s.__dict__ for s in demo.steps]}
    demo.out.mkdir(parents=True, exist_ok=True)
    (demo.out / "summary.json").write_text(json.dumps(summary, indent=2))
    print("\n== summary", flush=True)
    for s in demo.steps:
        print(f"  {'ok    ' if s.ok else 'FAILED'} {s.seconds:5.1f} s  {s.name}")
    print(f"  bag:     {bag} ({size / 1e6:.1f} MB, {sum(counts.values())} messages)")
    print(f"  figures: {plots}")
    print(f"  metrics: {plots / 'metrics.csv'}")
    print(f"  timing:  controller timing profile {demo.profile}")
    print(f"  total:   {elapsed:.0f} s — {'all steps passed' if demo.ok else 'FAILED'}")
    return 0 if demo.ok else 1


if __name__ == "__main__":
    # SIGTERM, like Ctrl-C, stops the cell it started. Deferred: raised where the main thread
    # waits (pause, the supervisor's and CellClient's polled waits), never inside a lock.
    with stop_on_signals(deferred=True):
        sys.exit(main())
