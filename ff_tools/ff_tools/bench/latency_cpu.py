"""The latency benchmark's CPU figures of the cell's nodes: per process and per thread
group (from /proc), wake-ups, run-queue waits, collector passes and CPU per message.
"""

from __future__ import annotations

import bisect
import contextlib


def gc_summary(passes: list[tuple[int, ...]], window: tuple[float, float]
               ) -> dict[str, dict[str, float]]:
    """ff_control's collector passes in the goal window, per generation: count, per second,
    the longest and the total pause [ms]."""
    start, end = int(window[0] * 1e9), int(window[1] * 1e9)
    out: dict[str, dict[str, float]] = {}
    seconds = (end - start) * 1e-9
    for begin, duration, generation, _collected in passes:
        if start <= begin < end:
            g = out.setdefault(str(generation), {"count": 0, "max_ms": 0.0, "total_ms": 0.0})
            g["count"] += 1
            g["max_ms"] = max(g["max_ms"], duration * 1e-6)
            g["total_ms"] += duration * 1e-6
    for g in out.values():
        g["per_s"] = round(g["count"] / seconds, 1) if seconds else 0.0
        g["max_ms"], g["total_ms"] = round(g["max_ms"], 3), round(g["total_ms"], 1)
    return out


def runqueue_wait(sched: dict[str, list[int]], elapsed: float, cycles: int
                  ) -> dict[str, dict[str, float]]:
    """Per node, its threads' run-queue wait (runnable, no CPU) over the goal window.

    ``ms_per_s``: summed over threads, per second of the window; ``us_per_wake``: per time
    slice (a wake-up that got a CPU); ``us_per_cycle``: per traced increment. The
    scheduling share of the latency, apart from the work: a node whose threads wait for a
    CPU adds that wait to every hop they serve.
    """
    out = {}
    for name, (_run_ns, wait_ns, slices) in sched.items():
        out[name] = {"ms_per_s": round(wait_ns / 1e6 / elapsed, 2) if elapsed else 0.0,
                     "us_per_wake": round(wait_ns / 1e3 / slices, 1) if slices else 0.0,
                     "us_per_cycle": round(wait_ns / 1e3 / cycles, 1) if cycles else 0.0}
    return out


def cpu_per_message(shares: dict[str, dict[str, float]],
                    windows: dict[str, tuple[float, float]],
                    times_ns: dict[str, list[int]]) -> dict[str, dict[str, float]]:
    """CPU per message handled [µs] of each traced node, per window (idle, goal).

    A share of a core falls when a loaded machine drops best-effort samples; CPU per
    sample does not. ff_control's messages are its sample callbacks, netft_node's its
    /netft/wrench publishes (both traced, monotonic ns).

    Args:
        shares: per window, each node's CPU share of one core in it.
        windows: per window, its (start, end) monotonic times [s].
        times_ns: per node, the monotonic times [ns] of its messages.
    """
    out: dict[str, dict[str, float]] = {}
    for node, stamps in times_ns.items():
        ordered = sorted(stamps)
        for window, (start, end) in windows.items():
            share = shares.get(window, {}).get(node)
            n = (bisect.bisect_left(ordered, int(end * 1e9))
                 - bisect.bisect_left(ordered, int(start * 1e9)))
            if share is None or n == 0:
                continue
            out.setdefault(node, {})[window] = round(share * (end - start) / n * 1e6, 1)
            out[node][f"{window}_per_s"] = round(n / (end - start), 1)
    return out


def thread_cpu_of(pids: dict[str, int], name: str) -> dict:
    """Per thread of the named process (``netft_ingest.thread_cpu``); {} if it is gone."""
    from .netft_ingest import thread_cpu

    with contextlib.suppress(FileNotFoundError, ProcessLookupError, KeyError):
        return thread_cpu(pids[name])
    return {}


def thread_groups(pid: int | None, before: dict, after: dict, elapsed: float,
                  process_share: float | None) -> dict[str, float]:
    """A node's CPU by thread group between two :func:`thread_cpu_of` snapshots [share of
    one core]: ``executor`` (the main thread, which spins the executor), ``fast_dds`` (the
    ``dds.*`` threads) and ``other`` (the process's share less those two: the goal thread,
    the rest, and threads that ended in the window). Empty without the process."""
    if pid is None or not after or not elapsed or process_share is None:
        return {}

    def used(pick) -> float:
        return sum(cpu - before.get(tid, (name, 0.0, 0))[1]
                   for tid, (name, cpu, _) in after.items() if pick(tid, name)) / elapsed

    executor = used(lambda tid, _name: tid == pid)
    fast_dds = used(lambda tid, name: tid != pid and name.startswith("dds."))
    return {"executor": round(executor, 3), "fast_dds": round(fast_dds, 3),
            "other": round(max(0.0, process_share - executor - fast_dds), 3)}


def thread_wakes(pid: int | None, before: dict, after: dict, elapsed: float
                 ) -> dict[str, float]:
    """A node's wake-ups per second by thread group between two :func:`thread_cpu_of`
    snapshots (voluntary context switches: each one a sleep, then a wake-up that starts
    cold): ``executor``, ``fast_dds`` and ``other`` as :func:`thread_groups` (``other`` of the
    threads alive at both snapshots: the goal thread starts with its goal, so threads new
    in the window count from zero). Empty without the process."""
    if pid is None or not after or not elapsed:
        return {}

    def woke(pick) -> float:
        return sum(switches - before.get(tid, (name, 0.0, 0))[2]
                   for tid, (name, _, switches) in after.items() if pick(tid, name)) / elapsed

    return {"executor": round(woke(lambda tid, _name: tid == pid), 1),
            "fast_dds": round(woke(lambda tid, name: tid != pid and name.startswith("dds.")), 1),
            "other": round(woke(lambda tid, name: tid != pid and not name.startswith("dds.")),
                           1)}


def cell_pids(cell) -> dict[str, int]:
    """The pids of the cell's node processes by name (sim_cell, netft_node, ...)."""
    return {name: child.proc.pid for name, child in cell.procs.items()}


def process_cpu(pids: dict[str, int]) -> dict[str, float]:
    """utime + stime [s] per named process (ones that ended are left out)."""
    from .common import cpu_seconds

    out = {}
    for name, pid in pids.items():
        with contextlib.suppress(FileNotFoundError, ProcessLookupError):
            out[name] = cpu_seconds(pid)
    return out
