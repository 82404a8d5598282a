"""Net F/T path figures: 7000 Hz ingestion into the real node process, Kalman cost.

The library of ``scripts/bench_netft.py`` (its docstring has the figures) and of the
``rdt`` benchmark of ``scripts/bench.py``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ..cell import cell_env, free_port, node_argv
from ..domain import claim_domain_id
from ..paths import ROOT


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process [s]."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def thread_cpu(pid: int) -> dict[int, tuple[str, float, int]]:
    """Per thread of a process: tid -> (kernel name, utime + stime [s], voluntary switches).

    A thread that ends between the listing and the read is left out.
    """
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            stat = (task / "stat").read_text()
            status = (task / "status").read_text()
        except (FileNotFoundError, ProcessLookupError):
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        fields = stat.rsplit(")", 1)[1].split()
        switches = int(status.split("voluntary_ctxt_switches:", 1)[1].split()[0])
        out[int(task.name)] = (name, (int(fields[11]) + int(fields[12]))
                               / os.sysconf("SC_CLK_TCK"), switches)
    return out


def busiest_threads(before: dict, after: dict, elapsed: float, top: int = 4) -> list[dict]:
    """The ``top`` threads by CPU between two :func:`thread_cpu` snapshots, with their share
    of one core [%] and voluntary context switches per second."""
    rows = []
    for tid, (name, cpu, switches) in after.items():
        if tid in before:
            _, cpu0, switches0 = before[tid]
            rows.append({"thread": name, "cpu_percent": round(100 * (cpu - cpu0) / elapsed, 1),
                         "switches_per_s": round((switches - switches0) / elapsed)})
    rows.sort(key=lambda r: (-r["cpu_percent"], -r["switches_per_s"]))
    return rows[:top]


def kalman_cost(rate: float) -> dict[str, float]:
    from netft_node.kalman import WrenchKalman

    rng = np.random.default_rng(1)
    k = WrenchKalman(rate)
    out = {}
    for batch in (1, 7, 70):
        z = rng.normal(size=(batch, 6))
        reps = max(200, 20000 // batch)
        t0 = time.perf_counter()
        for _ in range(reps):
            k.filter(z)
        out[f"kalman_us_per_sample_batch{batch}"] = (time.perf_counter() - t0) / (
            reps * batch) * 1e6
    refs = k.reference_filters(np.zeros(6))
    t0 = time.perf_counter()
    reps = 500
    for _ in range(reps):
        for axis, kf in enumerate(refs):
            kf.predict()
            kf.update(float(axis))
    out["filterpy_us_per_sample_6_axes"] = (time.perf_counter() - t0) / reps * 1e6
    return out


class Watcher:
    """Counts /netft/wrench messages and keeps the node's last diagnostics."""

    def __init__(self, qos: str = "reliable") -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import qos_profile_sensor_data

        rclpy.init()
        self.node = rclpy.create_node("bench_netft_watcher")
        self.lock = threading.Lock()
        self.messages = 0
        self.diag: dict[str, str] = {}
        # reliable (depth 100): a recorder's or `ros2 topic echo`'s default; sensor: the
        # best-effort profile ff_control's sensing subscribes with.
        profile = {"reliable": 100, "sensor": qos_profile_sensor_data}[qos]
        self.node.create_subscription(WrenchStamped, "/netft/wrench", self._on_wrench,
                                      profile)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        threading.Thread(target=self.executor.spin, daemon=True).start()

    def _on_wrench(self, msg) -> None:
        with self.lock:
            self.messages += 1

    def _on_diag(self, msg) -> None:
        for s in msg.status:
            if s.name.startswith("netft_node"):
                with self.lock:
                    self.diag = {kv.key: kv.value for kv in s.values}
                    self.diag["_message"] = s.message

    def snapshot(self) -> tuple[int, dict[str, str]]:
        with self.lock:
            return self.messages, dict(self.diag)

    def close(self) -> None:
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown()


def run(args: argparse.Namespace) -> dict:
    """Run :func:`measure` with the command-line options."""
    extra = {name: getattr(args, name) for name in ("wake_margin_max", "wake_lead")
             if getattr(args, name, None) is not None}
    return measure(args.rate, args.duration, args.publish_rate, args.kalman, args.warmup,
                   args.subscriber, extra, getattr(args, "trace", False))


def measure(rate: float = 7000.0, duration: float = 30.0, publish_rate: float = 500.0,
            kalman: bool = False, warmup: float = 3.0, subscriber: str = "reliable",
            node_params: dict | None = None, trace: bool = False) -> dict:
    """Feed the real node process at ``rate`` [Hz] for ``duration`` [s]; return the figures.

    ``subscriber``: QoS of the counting subscriber, "reliable" or "sensor" (best effort).
    ``node_params``: more netft_node parameters (e.g. ``wake_margin_max``). ``trace``: run
    the node with ``NETFT_NODE_TRACE`` and report its record arrival -> published latency
    (the trace costs an ioctl per drain and a line per message: CPU figures are then a bit
    higher). Importable by the benchmark suite; uses ROS_DOMAIN_ID of the environment.
    """
    from sim_cell.netft_server import NetFTEmulator

    args = argparse.Namespace(rate=rate, duration=duration, publish_rate=publish_rate,
                              kalman=kalman, warmup=warmup)

    wrench = np.array([-12.5, 0.0, 10.0, -0.34, -0.18, 0.52])
    em = NetFTEmulator(lambda: wrench, port=free_port(), http_port=free_port(),
                       rate=args.rate, noise=True, seed=1)
    em.start()
    params = {"rdt_port": em.port, "http_port": em.http_port,
              "publish_rate": args.publish_rate, "kalman.enabled": args.kalman}
    params.update(node_params or {})
    env = dict(os.environ)
    env.update(cell_env(int(os.environ.get("ROS_DOMAIN_ID") or claim_domain_id())))
    trace_path = Path(tempfile.mkdtemp(prefix="bench_netft_trace_")) / "netft.trace"
    if trace:
        env["NETFT_NODE_TRACE"] = str(trace_path)
    os.environ.update(env)
    log_path = Path(tempfile.mkdtemp(prefix="bench_netft_")) / "netft_node.log"
    log = open(log_path, "wb")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(node_argv("netft_node", params=params), cwd=ROOT, env=env,
                            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    watcher = Watcher(subscriber)
    try:
        deadline = time.monotonic() + 30
        while "netft_node ready" not in log_path.read_text(errors="replace"):
            if time.monotonic() > deadline or proc.poll() is not None:
                raise SystemExit(f"netft_node did not start; see {log_path}")
            time.sleep(0.1)
        time.sleep(args.warmup)
        msg0, _ = watcher.snapshot()
        sent0 = em.stats()["records_sent"]
        _, diag0 = watcher.snapshot()
        threads0 = thread_cpu(proc.pid)
        cpu0, t0 = cpu_seconds(proc.pid), time.monotonic()
        time.sleep(args.duration)
        cpu1, t1 = cpu_seconds(proc.pid), time.monotonic()
        threads1 = thread_cpu(proc.pid)
        sent1 = em.stats()["records_sent"]
        msg1, diag_end = watcher.snapshot()
        em.faults.stop_sending = True  # freeze the totals, then read the node's counters
        time.sleep(2.5)
        sent_total = em.stats()["records_sent"]
        _, diag1 = watcher.snapshot()
    finally:
        watcher.close()
        proc.send_signal(2)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        em.stop()
    elapsed = t1 - t0
    records = sent1 - sent0

    def counted(key: str) -> int:
        return int(diag_end.get(key, 0)) - int(diag0.get(key, 0))

    due, early = counted("due_wakes"), counted("early_wakes")
    lead, late = counted("lead_wakes"), counted("late_sleeps")
    result = {
        "rate_hz": args.rate, "duration_s": round(elapsed, 2),
        "publish_rate_param_hz": args.publish_rate, "kalman": args.kalman,
        "records_sent_in_window": sent1 - sent0,
        "records_sent_total": sent_total,
        "records_received_total": int(diag1.get("records", 0)),
        "records_lost_total": int(diag1.get("lost", 0)),
        "published_total": int(diag1.get("published", 0)),
        "bad_datagrams": int(diag1.get("bad_datagrams", 0)),
        "reordered": int(diag1.get("reordered", 0)),
        "duplicated": int(diag1.get("duplicated", 0)),
        "stream_requests": int(diag1.get("stream_requests", 0)),
        "emulator_send_failures": em.stats()["records_dropped"],
        "load_average_1min": round(os.getloadavg()[0], 2),
        "node_cpu_share_of_one_core": round((cpu1 - cpu0) / elapsed, 3),
        # Load-independent: CPU per record stays put when other processes take the cores.
        "node_cpu_s_per_1000_records": round(1000 * (cpu1 - cpu0) / records, 4)
        if records else float("nan"),
        "subscriber_qos": subscriber,
        "busiest_threads": busiest_threads(threads0, threads1, elapsed),
        # Wake-ups after a sleep for the records of the next average; of them those that
        # came unplanned before the average's last record, and those planned ahead of it
        # (wake_lead); sleeps for a late record after such a wake-up (diagnostics, over
        # about the window).
        "wakes_per_s": round(due / elapsed, 1),
        "early_wake_share": round(early / due, 3) if due else float("nan"),
        "lead_wake_share": round(lead / due, 3) if due else float("nan"),
        "late_sleeps_per_s": round(late / elapsed, 1),
        "wake_lateness_ms": float(diag_end.get("wake_lateness_ms", "nan")),
        "wake_margin_records": float(diag_end.get("wake_margin_records", "nan")),
        "publish_rate_achieved_hz": round((msg1 - msg0) / elapsed, 1),
        "node_diagnostics": diag1.get("_message", ""),
        "node_params": dict(node_params or {}),
    }
    if trace:
        result.update(trace_latency(trace_path))
    result.update({k: round(v, 2) for k, v in kalman_cost(args.rate).items()})
    return result


def trace_latency(path: Path) -> dict[str, float]:
    """p50/p90/p99 [ms] of record arrival -> published from a ``NETFT_NODE_TRACE`` file, and
    of its two parts: arrival -> read (the receiver's wait) and read -> published."""
    from netft_node.trace import read

    rows = np.array([r for r in read(path) if r[0]] if path.exists() else [],
                    dtype=np.int64).reshape(-1, 3)
    out = {"traced_messages": len(rows)}
    if not len(rows):
        return out
    parts = {"arrival_to_published": rows[:, 2] - rows[:, 0],
             "arrival_to_read": rows[:, 1] - rows[:, 0],
             "read_to_published": rows[:, 2] - rows[:, 1]}
    for name, values in parts.items():
        for q in (50, 90, 99):
            out[f"{name}_p{q}_ms"] = round(float(np.percentile(values, q)) / 1e6, 3)
    return out
