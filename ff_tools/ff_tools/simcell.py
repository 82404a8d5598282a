"""The whole simulated cell as supervised processes, and what its D71 wire log says.

``Cell`` starts ``python -m sim_cell``, the bridge, the Net F/T node and ``ff_control`` as
real subprocesses on free loopback ports, through :func:`ff_tools.cell.cell_children` (the
same children bringup starts) and :class:`ff_tools.processes.Supervisor`; it reads the
simulated D71's wire log to tell which commands reached the controller and which states it
sent. Driven by :class:`ff_tools.operator.Operator` in tests, benchmarks and the soak.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .cell import STOP_ORDER, CellPorts, cell_children
from .paths import CELL_YAML
from .processes import Child, Supervisor, SupervisorError

WORK_JOINTS = np.radians([0.0, 0.0, -90.0, 0.0, -90.0, 0.0])   # tool pointing down
READY_TIMEOUT = 60.0


class Cell:
    """sim_cell + kawasaki_bridge + netft_node + ff_control, each its own process.

    Args:
        log_dir: folder of the children's ``<name>.log`` and the D71 wire log.
        env: variables added to every child's environment.
        ff_params: ff_control parameters given after cell.yaml.
        sim_params: sim_cell parameters given after cell.yaml (and the working pose).
        record: bag folder: the cell's recorder (``python -m ff_tools.recorder``) starts
            first and is stopped last, so the bag is finalised; None records nothing.
        topics: with ``record``: only these topics (hidden ones included).
    """

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None,
                 ff_params: dict | None = None, sim_params: dict | None = None,
                 record: Path | None = None, topics: list[str] | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.env = env
        self.ff_params = dict(ff_params or {})
        self.sim_params = dict(sim_params or {})
        self.ports = CellPorts()
        self.wire_log = self.log_dir / "d71_wire.log"
        self.bag = Path(record) if record is not None else None
        self._wire_offset = 0
        self._rx: list[tuple[float, int]] = []
        self._tx: dict[int, list[tuple[float, np.ndarray]]] = {20: [], 21: []}
        sim = {"initial_joints_deg": [float(v) for v in np.degrees(WORK_JOINTS)],
               "wire_log": str(self.wire_log)}
        sim.update(self.sim_params)
        specs = cell_children(self.ports, CELL_YAML,
                              {"sim_cell": sim, "ff_control": self.ff_params}, env=env,
                              record=self.bag, topics=topics)
        self.supervisor = Supervisor(specs, self.log_dir)

    @property
    def procs(self) -> dict[str, Child]:
        """The children started so far, by name."""
        return {c.name: c for c in self.supervisor.children if c.proc is not None}

    def start(self) -> Cell:
        """Start every child in order, each ready before the next.

        Raises:
            RuntimeError: a child died or was not ready in time (the cell is stopped).
        """
        try:
            self.supervisor.start_all(READY_TIMEOUT)
        except SupervisorError as err:
            self.stop()
            raise RuntimeError(f"cell not started: {err}") from err
        except BaseException:
            self.stop()
            raise
        return self

    def stop(self) -> dict[str, int | None]:
        """Stop the children (ff_control first); return their exit codes."""
        return self.supervisor.stop_all(STOP_ORDER)

    def stop_proc(self, name: str) -> int | None:
        """Stop one child (e.g. ``ff_control``); :meth:`start_control` starts it again."""
        return self.supervisor.child(name).stop()

    def start_control(self, **params) -> Child:
        """(Re)start ff_control with the cell's ff_params and ``params`` over them."""
        merged = dict(self.ff_params)
        merged.update(params)
        spec = next(s for s in cell_children(self.ports, CELL_YAML, {"ff_control": merged},
                                             env=self.env) if s.name == "ff_control")
        child = self.supervisor.child("ff_control")
        child.stop()
        child.spec = spec
        child.start()
        child.wait_ready(READY_TIMEOUT)
        return child

    def _read_wire(self) -> None:
        if not self.wire_log.exists():
            return
        with open(self.wire_log) as f:
            f.seek(self._wire_offset)
            chunk = f.read()
        end = chunk.rfind("\n") + 1          # a line being written stays for next time
        self._wire_offset += len(chunk[:end].encode())
        for line in chunk[:end].splitlines():
            parts = line.split(maxsplit=2)
            if len(parts) == 3 and parts[1] == "KA":
                self._arrived(parts[2].split())
                continue
            if len(parts) < 3 or parts[1] not in ("RX", "TX"):
                continue
            fields = parts[2].split()
            if len(fields) != 9:
                continue
            t, com = float(parts[0]), int(fields[1])
            if parts[1] == "RX":
                self._rx.append((t, com))
            elif com in (20, 21):
                vec = np.array([int(v) for v in fields[3:9]], dtype=float)
                if com == 20:
                    vec[:3] *= 1e-4
                    vec[3:] = np.radians(vec[3:] * 0.01)
                else:
                    vec = np.radians(vec * 0.01)
                self._tx[com].append((t, vec))

    def _arrived(self, fields: list[str]) -> None:
        # A KA line follows its packet's RX line: the kernel's receive time of the newest
        # segment read with it, which is no earlier than the packet's arrival and no later than
        # the emulator's read. The RX time is when the emulator's task got round to reading
        # it (up to tens of ms late on a loaded machine); judged by it, a command the PC sent
        # before a goal's end could read as after it.
        if len(fields) != 4 or not self._rx or self._rx[-1][1] != int(fields[2]):
            return
        t, com = self._rx[-1]
        self._rx[-1] = (min(t, float(fields[0])), com)

    def commands(self, since: float = -math.inf, coms=(1, 2, 3, 8)) -> list[tuple[float, int]]:
        """Return (monotonic time, Com) of the motion commands the simulated D71 received.

        The time is the packet's arrival in the kernel at the D71's socket where the wire log
        has it (its ``KA`` line), else the emulator's read (``RX``).
        """
        self._read_wire()
        return [(t, com) for t, com in self._rx if t > since and com in coms]

    def states(self, com: int, t0: float = -math.inf, t1: float = math.inf
               ) -> tuple[np.ndarray, np.ndarray]:
        """Return the simulated D71's own state packets (no DDS delay) between t0 and t1.

        Args:
            com: 20 (pose: X, Y, Z [m], O, A, T [rad]) or 21 (joints [rad]).
        """
        self._read_wire()
        rows = [(t, v) for t, v in self._tx[com] if t0 <= t <= t1]
        if not rows:
            return np.zeros(0), np.zeros((0, 6))
        t, v = zip(*rows, strict=True)
        return np.array(t), np.array(v)
