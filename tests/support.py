"""Test helpers: node subprocesses, the argv of single cell children, sockets of a process.

The cell's environment, ports and argv come from :mod:`ff_tools.cell`, supervision from
:mod:`ff_tools.processes`; this module adds what only tests need.
"""

from __future__ import annotations

import contextlib
import os
import socket
import sys
import threading
import time
from pathlib import Path

from ff_tools.cell import CellPorts, cell_children, cell_env, free_port, node_argv  # noqa: F401
from ff_tools.paths import CELL_YAML, CONFIG, LOOPBACK_PROFILE, ROOT  # noqa: F401
from ff_tools.processes import spawn, wait_until  # noqa: F401


def fifo_permitted() -> bool:
    """Whether this process may put a thread on SCHED_FIFO (tried on a helper thread)."""
    result = []

    def probe():
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
            result.append(True)
        except OSError:
            result.append(False)

    t = threading.Thread(target=probe)
    t.start()
    t.join()
    return result[0]


def assert_at_fifo_or_refused(tid: int, scheduling: str, priority: int) -> None:
    """Thread ``tid`` runs at SCHED_FIFO ``priority`` as ``scheduling`` (a ``run_at_fifo``
    answer) says, or, where this process may not, at normal priority saying it was refused
    (read back from the kernel)."""
    if fifo_permitted():
        assert scheduling == f"SCHED_FIFO {priority}", scheduling
        assert os.sched_getscheduler(tid) == os.SCHED_FIFO
        assert os.sched_getparam(tid).sched_priority == priority
    else:
        assert scheduling.startswith(f"normal (SCHED_FIFO {priority} refused"), scheduling
        assert os.sched_getscheduler(tid) == os.SCHED_OTHER


def socket_inodes(pid: int) -> set[str]:
    """Return the inodes of the sockets the process holds open (from /proc/<pid>/fd), as
    they stand in the inode column of /proc/<pid>/net/{tcp,udp,tcp6,udp6}."""
    inodes: set[str] = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = os.readlink(fd)
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    return inodes


def sockets_of(pid: int) -> list[tuple[str, str, int]]:
    """Return (proto, local address, port) of every inet socket the process holds bound.

    Matches the process's socket inodes in /proc/<pid>/net/{tcp,udp,...}.
    """
    inodes = socket_inodes(pid)
    found = []
    for proto in ("tcp", "udp", "tcp6", "udp6"):
        table = Path(f"/proc/{pid}/net/{proto}")
        if not table.exists():
            continue
        for line in table.read_text().splitlines()[1:]:
            cols = line.split()
            if len(cols) < 10 or cols[9] not in inodes:
                continue
            addr_hex, port_hex = cols[1].split(":")
            found.append((proto, decode_addr(addr_hex), int(port_hex, 16)))
    return found


def decode_addr(addr_hex: str) -> str:
    raw = bytes.fromhex(addr_hex)
    if len(raw) == 4:
        return socket.inet_ntop(socket.AF_INET, raw[::-1])
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
    return socket.inet_ntop(socket.AF_INET6, words)


def is_loopback(addr: str) -> bool:
    return addr.startswith("127.") or addr in ("::1", "::ffff:127.0.0.1") or \
        addr.startswith("::ffff:127.")


# --- simulated cell + bridge (issue 3) -------------------------------------------------------
def sim_cell_argv(ports: CellPorts, params: dict[str, object] | None = None) -> list[str]:
    """Return the argv of ``python -m sim_cell`` on ``ports`` with cell.yaml and ``params``.

    Start it with the ``processes`` fixture and wait for "sim_cell ready":
    ``sim = processes(sim_cell_argv(ports), name="sim")``,
    ``assert sim.wait_for_output("sim_cell ready", 30), sim.output()``.
    """
    return _child_argv("sim_cell", ports, {"sim_cell": dict(params or {})})


def bridge_argv(ports: CellPorts, params: dict[str, object] | None = None) -> list[str]:
    """Return the argv of ``python -m kawasaki_bridge`` talking to the sim on ``ports``.

    It prints "kawasaki_bridge ready" once serving; /kawasaki/status shows ``connected``
    once the D71 link is up.
    """
    return _child_argv("kawasaki_bridge", ports, {"kawasaki_bridge": dict(params or {})})


def _child_argv(name: str, ports: CellPorts, overrides: dict) -> list[str]:
    # The same argv as the whole cell's (ff_tools.cell.cell_children), one child of it.
    return next(s.argv for s in cell_children(ports, CELL_YAML, overrides) if s.name == name)


class ProbeNode:
    """A test's own rclpy node on a single-threaded executor in ``context``, spun by the
    test's thread while it waits (subclasses add clients and subscriptions to ``node``)."""

    def __init__(self, name: str, context) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.node = rclpy.create_node(name, context=context)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate, timeout: float) -> bool:
        """Spin until ``predicate()`` holds (True) or ``timeout`` [s] passes (its last value)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return bool(predicate())

    def wait_future(self, future, timeout: float):
        """Spin until ``future`` is done (within ``timeout`` [s]) and return its result."""
        assert self.spin_until(future.done, timeout), "future not done in time"
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


#: The name this helper had before ff_tools.cell.node_argv (tests written against it).
python_module = node_argv


def NodeProcess(args: list[str], log_path: Path, env: dict[str, str] | None = None,  # noqa: N802
                cwd: Path = ROOT):
    """Start a node or script as a supervised subprocess (:func:`ff_tools.processes.spawn`)."""
    return spawn(args, log_path, env=env, cwd=cwd)


def descendants(pid: int) -> dict[int, str]:
    """Return {pid: command line} of every live descendant of ``pid`` (from /proc).

    Children in sessions of their own are found too: this follows parent pids, not groups.
    """
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        parents.setdefault(ppid, []).append(int(entry.name))
    found: dict[int, str] = {}
    todo = list(parents.get(pid, []))
    while todo:
        child = todo.pop()
        try:
            cmdline = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ")
        except OSError:
            continue
        found[child] = cmdline.decode(errors="replace").strip()
        todo += parents.get(child, [])
    return found


def pid_gone(pid: int) -> bool:
    """True when no process ``pid`` runs (a zombie awaiting its reaper counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state in ("Z", "X")


def ros2cli_env() -> dict[str, str]:
    """Return this environment as a stock install's setup.bash would give it to ros2cli.

    The real jazzy ros2cli (not on PyPI; built into a side venv that sees this project's
    venv, see ROS2_FROM_PYPI.md) needs the wheels' libraries on LD_LIBRARY_PATH, the
    bootstrap marker and the venv as the ament prefix.
    """
    site = Path(sys.prefix) / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    libs = [str(Path(sys.prefix) / "lib")] + sorted(
        str(p) for p in (site / "site-packages").glob("*.libs"))
    env = dict(os.environ)
    env["LD_LIBRARY_PATH"] = ":".join(libs + [env.get("LD_LIBRARY_PATH", "")])
    env["_ROS_WHEELS_BOOTSTRAP_COMPLETE"] = "1"
    env["AMENT_PREFIX_PATH"] = sys.prefix
    return env


@contextlib.contextmanager
def spinning(*executors):
    """Spin each executor on a thread of its own (``spin_once`` every 10 ms) until the block
    ends; yield the list that collects what a spin raised, for the test to assert on."""
    stop = threading.Event()
    errors: list[BaseException] = []

    def spin(executor) -> None:
        try:
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.01)
        except BaseException as err:  # noqa: BLE001 - reported by the test
            errors.append(err)

    threads = [threading.Thread(target=spin, args=(e,), daemon=True) for e in executors]
    for t in threads:
        t.start()
    try:
        yield errors
    finally:
        stop.set()
        for t in threads:
            t.join(5.0)
