#!/usr/bin/env python3
"""Start the whole force-feedback cell, each node its own process (no launch files).

    python scripts/bringup.py [--sim] [--params-file FILE] [--record DIR] [--restart]
                              [--live [PORT]] [--priority fifo[:N]|nice[:N]|off]

Simulation is the default: ``sim_cell`` stands in for the D71 and the Net F/T on loopback,
and DDS is confined to loopback (config/fastdds_loopback.xml). When the parameters name a
controller or sensor address off loopback, the cell runs against that hardware and no
simulator starts (``--sim`` forces simulation anyway). Start order: recorder (with
``--record``), sim_cell, kawasaki_bridge, netft_node, ff_control, state_publisher
(/robot_description, /tf); each must print "<name> ready". One live status line follows.
Ctrl-C or SIGTERM stops the children in order (state_publisher, ff_control first, the
recorder last, so the bag is finalised) and exits 0; further signals
cannot cut that stop short. If a child dies, bringup says which (name, pid) and why (exit
code or signal, last output lines, e.g. the traceback), stops the rest and exits 1; with
``--restart`` it restarts that child instead, up to ``--max-restarts`` times, and then stops
the cell saying so. A child started by bringup gets SIGTERM if bringup itself is killed.
Before anything starts, bringup refuses (exit 2, both values named) parameters whose
ff_control ``stream_accel`` is not the acceleration the bridge's Com 5 sets
(:func:`check_stream_accel`): ff_control sizes its streamed steps for it.

The PC's control-path nodes (kawasaki_bridge, netft_node, ff_control) run at a raised
scheduling priority once ready, as on a robot-cell PC: SCHED_FIFO 10 by default, falling
back to nice -10 and then to normal priority where the system refuses it (bringup says
which each node got, and why). ``--priority off`` leaves them at normal priority;
``--priority nice:-5`` or ``fifo:20`` ask for another one (:mod:`ff_tools.priority`).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

from ff_shutdown.stacks import enable_stack_dumps
from ff_tools import priority as prio
from ff_tools.cell import (
    STOP_ORDER,
    CellPorts,
    cell_children,
    decide_mode,
    load_params,
    parse_overrides,
)
from ff_tools.paths import CELL_YAML, LOOPBACK_PROFILE
from ff_tools.processes import (
    ChildSpec,
    StopRequested,
    Supervisor,
    SupervisorError,
    check_stop,
    describe_exit,
    stop_on_signals,
)


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sim", action="store_true",
                        help="simulate even if the parameters name real hardware")
    parser.add_argument("--params-file", type=Path, default=CELL_YAML,
                        help="ROS parameters of every node (default: %(default)s)")
    parser.add_argument("--record", type=Path, metavar="DIR",
                        help="record every topic into the bag folder DIR")
    parser.add_argument("--topics", nargs="+", help="with --record: only these topics")
    parser.add_argument("--live", type=int, nargs="?", const=8765, metavar="PORT",
                        help="serve the cell to Foxglove (WebSocket, 127.0.0.1:PORT, default "
                             "8765; layout config/foxglove_layout.json)")
    parser.add_argument("--restart", action="store_true",
                        help="restart a child that dies (up to --max-restarts) instead of "
                             "stopping the cell")
    parser.add_argument("--max-restarts", type=int, default=3)
    parser.add_argument("--ports", choices=("config", "free"), default="config",
                        help="simulation: ports from the parameters, or free loopback ports")
    parser.add_argument("--log-dir", type=Path,
                        help="child logs (default: DIR/../logs with --record, else a temp dir)")
    parser.add_argument("--ready-timeout", type=float, default=60.0,
                        help="time each child has to print its ready line [s]")
    parser.add_argument("--status-period", type=float, default=0.5,
                        help="status line refresh [s] (on a terminal; else every 10x this)")
    parser.add_argument("--no-status", action="store_true", help="no status line")
    parser.add_argument("--echo", action="store_true", help="copy the children's output")
    parser.add_argument("--priority", default="fifo", metavar="fifo[:N]|nice[:N]|off",
                        help="scheduling priority of kawasaki_bridge, netft_node and "
                             "ff_control (default %(default)s: SCHED_FIFO "
                             f"{prio.DEFAULT_FIFO}, else nice {prio.DEFAULT_NICE}, else "
                             "normal; off: normal)")
    parser.add_argument("-p", "--param", action="append", default=[], metavar="NODE.NAME=VALUE",
                        help="override one parameter of one node, e.g. sim_cell.noise=false")
    return parser.parse_args(argv)


def check_stream_accel(params: dict, overrides: dict[str, dict[str, str]]) -> None:
    """Refuse ff_control's ``stream_accel`` unless it is the bridge's Com 5 acceleration.

    The values are the parameters file's with the ``-p`` overrides (YAML scalars, as ROS
    reads them) over them, each node's default where neither sets one.

    Raises:
        ValueError: they disagree, or Com 5's decel % is not its accel %; the message names
            the settings of both nodes (:func:`ff_control.guiding.check_stream_accel`).
    """
    import yaml

    from ff_control import guiding
    from ff_control import params as ff_params
    from ff_control.errors import ControlError
    from kawasaki_bridge import params as bridge_params

    def value(node: str, name: str, default):
        if name in overrides.get(node, {}):
            return yaml.safe_load(overrides[node][name])
        return params.get(node, {}).get(name, default)

    bridge = {name: value("kawasaki_bridge", name, bridge_params.BY_NAME[name].default)
              for name in bridge_params.SPEED_PARAMETERS}
    accel = value("ff_control", "stream_accel", ff_params.defaults()["stream_accel"])
    try:
        guiding.check_stream_accel(accel, *(bridge[n] for n in bridge_params.SPEED_PARAMETERS))
    except (ControlError, TypeError, ValueError) as err:
        raise ValueError(f"ff_control.stream_accel = {accel} against kawasaki_bridge "
                         + ", ".join(f"{n} = {bridge[n]}" for n in bridge) + f": {err}; "
                         "change them together (config/cell.yaml)") from err


def build_specs(args: argparse.Namespace, params: dict, simulated: bool,
                overrides: dict[str, dict[str, str]]) -> list[ChildSpec]:
    """Return the children in start order (:func:`ff_tools.cell.cell_children`)."""
    ports = None
    env = {}
    if simulated:
        sim = params.get("sim_cell", {})
        ports = CellPorts() if args.ports == "free" else CellPorts.from_params(sim)
        env = {"FASTRTPS_DEFAULT_PROFILES_FILE": os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"],
               "FASTDDS_DEFAULT_PROFILES_FILE": os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"]}
    specs = cell_children(ports, args.params_file, overrides, record=args.record,
                          topics=args.topics, env=env, live_port=args.live)
    return with_priority(specs, prio.parse(args.priority))


def with_priority(specs: list[ChildSpec], setting: prio.Setting) -> list[ChildSpec]:
    """The specs with ``setting`` on the PC's control-path nodes (:data:`prio.PC_NODES`)."""
    if setting.mode == "off":
        return specs
    return [dataclasses.replace(s, priority=setting) if s.name in prio.PC_NODES else s
            for s in specs]


def main(argv: list[str] | None = None) -> int:
    enable_stack_dumps()    # SIGUSR1: every thread's stack to stderr (a hung stop says where)
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if not args.params_file.is_file():
        print(f"bringup: no parameters file {args.params_file}", file=sys.stderr)
        return 2
    params = load_params(args.params_file)
    simulated, notes = decide_mode(params, args.sim)
    if simulated:
        # Before rclpy is imported: this process's own node uses the profile too.
        os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", str(LOOPBACK_PROFILE))
        os.environ.setdefault("FASTDDS_DEFAULT_PROFILES_FILE",
                              os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"])
    try:
        overrides = parse_overrides(args.param)
        check_stream_accel(params, overrides)
        specs = build_specs(args, params, simulated, overrides)
    except ValueError as err:
        print(f"bringup: {err}", file=sys.stderr)
        return 2
    if args.record and args.record.exists() and any(args.record.iterdir()):
        print(f"bringup: bag folder {args.record} exists and is not empty", file=sys.stderr)
        return 2
    if args.log_dir is None:
        import tempfile
        args.log_dir = (args.record.parent / f"{args.record.name}-logs" if args.record
                        else Path(tempfile.mkdtemp(prefix="ffcell-bringup-")))
    mode = "simulation" if simulated else "hardware"
    print(f"bringup: {mode}, parameters {args.params_file}, logs {args.log_dir}", flush=True)
    for note in notes:
        print(f"bringup: {note}", flush=True)
    supervisor = Supervisor(specs, args.log_dir, restart=args.restart,
                            max_restarts=args.max_restarts, echo=args.echo)
    # Deferred: a signal never raises inside a lock's critical section (logging, Popen,
    # Event) of this thread; the supervisor's waits and the watch loop raise it instead.
    with stop_on_signals(deferred=True):
        return _run(supervisor, args, mode)


def _run(supervisor: Supervisor, args: argparse.Namespace, mode: str) -> int:
    """Start the cell, watch it until a signal or a death, stop it whatever happened."""
    client = None
    code = 0
    try:
        supervisor.start_all(args.ready_timeout, on_start=lambda c: print(
            f"bringup: started {c.name} (pid {c.pid})", flush=True))
        for child in supervisor.children:
            if child.priority is not None:
                print(f"bringup: priority of {child.name}: {child.priority.describe()}",
                      flush=True)
        print(f"cell ready ({mode})" + (f", recording to {args.record}" if args.record else "")
              + (f", live view ws://127.0.0.1:{args.live}" if args.live else ""),
              flush=True)
        if not args.no_status:
            from ff_tools.client import CellClient
            client = CellClient("cell_bringup", watch_sensor=True)
        _watch(supervisor, client, args)
    except StopRequested as stop:
        print(f"\nbringup: {stop}, stopping the cell", flush=True)
    except SupervisorError as err:
        print(f"\nbringup: {err}", flush=True)
        print("bringup: stopping the rest of the cell", flush=True)
        code = 1
    finally:
        if client is not None:
            client.close()
        codes = supervisor.stop_all(STOP_ORDER)
        print("bringup: stopped " + ", ".join(
            f"{name} ({describe_exit(rc)})" for name, rc in codes.items() if rc is not None),
            flush=True)
        if args.record:
            print(f"bringup: bag {args.record}", flush=True)
    return code


def _watch(supervisor: Supervisor, client, args: argparse.Namespace) -> None:
    from ff_tools.client import status_line

    tty = sys.stdout.isatty()
    period = args.status_period if tty else args.status_period * 10
    next_status = time.monotonic() + period
    recording = str(args.record) if args.record else ""
    while True:
        check_stop()
        supervisor.check(args.ready_timeout,
                         on_event=lambda event: print(f"\nbringup: {event}", flush=True))
        if client is not None and time.monotonic() >= next_status:
            line = status_line(client.state, recording)
            if tty:
                print("\r\033[K" + line, end="", flush=True)
            else:
                print("status: " + line, flush=True)
            next_status += period
        time.sleep(0.1)


if __name__ == "__main__":
    sys.exit(main())
