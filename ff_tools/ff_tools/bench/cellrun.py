"""The simulated cell (ff_tools.simcell) driven for benchmarks: an operator pushing the
tool back and forth while a position-mode force-feedback goal runs, so that every cycle of
the loop sends an increment and the flange stays near its start."""

from __future__ import annotations

import contextlib
import os
import tempfile
import threading
import time
from pathlib import Path

from ..cell import cell_env
from ..domain import claim_domain_id


def use_own_domain() -> None:
    """Put this process (and the nodes it starts) on a ROS domain nobody else uses."""
    os.environ.update(cell_env(claim_domain_id()))


class PushingOperator:
    """Keeps a force-feedback goal running with the tool pushed ±``force`` N along X.

    The push flips sign every ``half_period`` s; a goal that ends (e.g. a refused move) is
    started again and counted in ``restarts``.
    """

    def __init__(self, op, force: float = 5.0, half_period: float = 1.5) -> None:
        self.op, self.force, self.half_period = op, force, half_period
        self.restarts = 0
        self.ends: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.run = None

    def start(self) -> PushingOperator:
        self.run = self.op.start_goal(0)
        self._thread.start()
        return self

    def _run(self) -> None:
        sign = 1.0
        while not self._stop.is_set():
            self.op.apply(force=(sign * self.force, 0.0, 0.0))
            sign = -sign
            if self._stop.wait(self.half_period):
                break
            if self.run is not None and self.run.done.is_set():
                result = self.run.result
                self.ends.append(getattr(result, "message", "") or str(self.run.status))
                self.restarts += 1
                self.op.release()
                self.run = self.op.start_goal(0)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        with contextlib.suppress(Exception):
            self.op.release()
        if self.run is not None and not self.run.done.is_set():
            self.op.cancel(self.run)
            self.run.done.wait(10.0)


def start_cell(prefix: str, sim_params: dict | None = None, ff_params: dict | None = None,
               env: dict | None = None, before_start=None):
    """Start the simulated cell and an operator at the working pose; return (cell, op).

    ``before_start(cell)``, if given, is called with the cell's ports chosen and nothing
    started yet (e.g. a capture of its D71 link from the first segment on).
    """
    from ..operator import Operator
    from ..simcell import WORK_JOINTS, Cell

    log_dir = Path(tempfile.mkdtemp(prefix=prefix))
    ff = {"sensor_timeout": 0.25}         # a loaded 2-core machine, as compare_loops.py
    ff.update(ff_params or {})
    cell = Cell(log_dir, env=env, ff_params=ff, sim_params=sim_params)
    if before_start is not None:
        before_start(cell)
    cell.start()
    op = None
    try:
        op = Operator()
        op.wait_ready(60.0)
        op.move_joints(WORK_JOINTS)
    except BaseException:
        if op is not None:
            op.close()
        cell.stop()
        raise
    return cell, op


def trim_series(op, keep_s: float = 30.0) -> None:
    """Drop the operator's recorded samples older than ``keep_s`` (long runs)."""
    cut = time.monotonic() - keep_s
    for series in (op.joints, op.flange, op.wrench_base, op.reduced, op.status):
        with series.lock:
            n = next((i for i, t in enumerate(series.t) if t >= cut), len(series.t))
            del series.t[:n]
            del series.v[:n]
