"""netft_node: parameter table (pure), and the node against ``python -m sim_cell`` as processes.

The integration tests start the simulated cell (free ports) and the real node, watch
``/netft/wrench`` and ``/diagnostics`` from an in-process rclpy node, and drive the
emulator's fault knobs through sim_cell's parameters.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import yaml

from netft_node import params as P
from netft_node.errors import ParameterError
from support import CELL_YAML, free_port, node_argv, wait_until

COUNT = 1e-6  # [N] and [N·m]: one count at the simulated box's 1e6 counts per unit
OK, WARN, ERROR = 0, 1, 2


# --- parameter table (pure) ----------------------------------------------------------------


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def test_cell_yaml_block_is_the_table():
    block = _flatten(yaml.safe_load(CELL_YAML.read_text())["netft_node"]["ros__parameters"])
    assert set(block) == set(P.BY_NAME)
    for name, value in block.items():
        assert value == P.BY_NAME[name].default, name
    p = P.validate(block)
    assert p.publish_rate == 500.0 and p.receive_timeout == 0.1 and not p.kalman.enabled


@pytest.mark.parametrize("values, why", [
    ({"rdt_port": 70000}, r"rdt_port = 70000 outside \[1, 65535\]"),
    ({"receive_timeout": 0.0}, r"receive_timeout = 0.0 outside \[0.005, 10.0\]"),
    ({"publish_rate": 8000.0}, "publish_rate = 8000.0 outside"),
    ({"bias_samples": 2.5}, "not an integer"),
    ({"hardware_bias": 1}, "not true or false"),
    ({"kalman.model": "random_walk"}, "not one of"),
    ({"frame_id": ""}, "frame_id is empty"),
    ({"restart_min": 1.0, "restart_max": 0.5}, "restart_max = 0.5 below restart_min"),
    ({"use_http_calibration": False, "publish_rate": 100.0}, "sensor_rate = 0 needs"),
    ({"sensor_rate": 100.0, "publish_rate": 500.0}, "above sensor_rate"),
    ({"no_such": 1}, "unknown netft_node parameter"),
    ({"counts_per_force": float("nan")}, "finite"),
    ({"wake_margin_max": 0.02}, r"wake_margin_max = 0.02 outside \[0.0, 0.01\]"),
    ({"wake_lead": -0.001}, r"wake_lead = -0.001 outside \[0.0, 0.01\]"),
])
def test_parameters_refused(values, why):
    with pytest.raises(ParameterError, match=why):
        P.validate(values)


# --- integration ----------------------------------------------------------------------------


def _stamp(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


class Probe:
    """An in-process node that records what the netft node publishes and drives sim_cell."""

    def __init__(self, context) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter_client import AsyncParameterClient
        from std_srvs.srv import Trigger

        self.node = rclpy.create_node("netft_test_probe", context=context)
        self.lock = threading.Lock()
        self.wrench: list[tuple[float, np.ndarray, str]] = []
        self.filtered: list[tuple[float, np.ndarray]] = []
        self.diag: list[tuple[float, object]] = []
        self.stamps: list[float] = []  # header stamps [s] of self.wrench (node's clock)
        self.diag_stamps: dict[int, float] = {}  # id(status) -> its array's header stamp
        self.sim_diag: list[tuple[float, object]] = []
        self.netft_port: int | None = None  # only this emulator's diagnostics count
        self.node.create_subscription(WrenchStamped, "/netft/wrench", self._on_wrench, 100)
        self.node.create_subscription(WrenchStamped, "/netft/wrench_filtered",
                                      self._on_filtered, 100)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 50)
        self.apply_pub = self.node.create_publisher(WrenchStamped, "/sim_cell/apply_wrench", 10)
        self.sim_params = AsyncParameterClient(self.node, "sim_cell")
        self.bias_client = self.node.create_client(Trigger, "/netft/bias")
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    @staticmethod
    def _vec(msg) -> np.ndarray:
        f, t = msg.wrench.force, msg.wrench.torque
        return np.array([f.x, f.y, f.z, t.x, t.y, t.z])

    def _on_wrench(self, msg) -> None:
        with self.lock:
            self.wrench.append((time.monotonic(), self._vec(msg), msg.header.frame_id))
            self.stamps.append(_stamp(msg.header.stamp))

    def _on_filtered(self, msg) -> None:
        with self.lock:
            self.filtered.append((time.monotonic(), self._vec(msg)))

    def _on_diag(self, msg) -> None:
        now = time.monotonic()
        with self.lock:
            for s in msg.status:
                if s.name.startswith("netft_node"):
                    self.diag.append((now, s))
                    self.diag_stamps[id(s)] = _stamp(msg.header.stamp)
                elif (s.name == "sim_cell: Net F/T emulator"
                      and self.values(s).get("port") == str(self.netft_port)):
                    self.sim_diag.append((now, s))

    # --- helpers ---
    @staticmethod
    def values(status) -> dict[str, str]:
        return {kv.key: kv.value for kv in status.values}

    @staticmethod
    def level(status) -> int:
        lv = status.level
        return lv[0] if isinstance(lv, bytes) else int(lv)

    def last_diag(self):
        with self.lock:
            return self.diag[-1][1] if self.diag else None

    def wait_diag(self, predicate, timeout: float, since: float | None = None):
        """Return (time, status) of the first netft diagnostics after ``since`` (default now)
        that satisfy ``predicate``; (None, last status) on timeout."""
        start = time.monotonic() if since is None else since
        deadline = time.monotonic() + timeout
        seen = 0
        while time.monotonic() < deadline:
            with self.lock:
                new = self.diag[seen:]
                seen = len(self.diag)
            for t, s in new:
                if t >= start - 0.001 and predicate(s):
                    return t, s
            time.sleep(0.005)
        return None, self.last_diag()

    def stamped_after(self, stamp: float) -> int:
        """Number of wrench messages the node stamped after ``stamp`` [s, node clock]."""
        with self.lock:
            return sum(1 for t in self.stamps if t > stamp)

    def wrench_since(self, t0: float) -> list[np.ndarray]:
        with self.lock:
            return [w for t, w, _ in self.wrench if t >= t0]

    def wait_wrench(self, count: int, timeout: float = 10.0, since: float | None = None):
        t0 = time.monotonic() if since is None else since
        wait_until(lambda: len(self.wrench_since(t0)) >= count, timeout)
        return self.wrench_since(t0)

    def model_wrench(self, timeout: float = 5.0) -> np.ndarray:
        t0 = time.monotonic()
        assert wait_until(lambda: any(t > t0 for t, _ in self.sim_diag), timeout)
        with self.lock:
            status = self.sim_diag[-1][1]
        return np.array(eval(self.values(status)["model_wrench"]))  # noqa: S307 - list repr

    def set_sim(self, **params) -> None:
        from rclpy.parameter import Parameter

        assert self.sim_params.wait_for_services(10.0)
        future = self.sim_params.set_parameters(
            [Parameter(k.replace("__", "."), value=v) for k, v in params.items()])
        assert wait_until(future.done, 5.0)
        for result in future.result().results:
            assert result.successful, result.reason

    def apply(self, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0)) -> None:
        from geometry_msgs.msg import WrenchStamped

        msg = WrenchStamped()
        msg.header.frame_id = "base_link"
        (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z) = force
        (msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z) = torque
        self.apply_pub.publish(msg)

    def bias(self, timeout: float = 5.0):
        from std_srvs.srv import Trigger

        assert self.bias_client.wait_for_service(5.0)
        future = self.bias_client.call_async(Trigger.Request())
        assert wait_until(future.done, timeout)
        return future.result()

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()


@pytest.fixture
def cell(processes, rclpy_context):
    """Start sim_cell and netft_node on free ports: ``start(sim={...}, node={...})``."""
    probe = Probe(rclpy_context)
    started = {}

    def start(sim: dict | None = None, node: dict | None = None, with_sim: bool = True,
              wait_ready: bool = True):
        ports = {"d71": free_port(), "netft": free_port(), "http": free_port()}
        probe.netft_port = ports["netft"]
        sim_params = {"noise": False, "sensor_rate": 1000.0}
        sim_params.update(sim or {})
        if with_sim:
            argv = node_argv("sim_cell", params=sim_params, extra=[
                "--d71-port", str(ports["d71"]), "--netft-port", str(ports["netft"]),
                "--http-port", str(ports["http"])])
            started["sim"] = processes(argv, name="sim_cell")
            assert started["sim"].wait_for_output("sim_cell ready", 30), \
                started["sim"].output()
        node_params = {"rdt_port": ports["netft"], "http_port": ports["http"]}
        node_params.update(node or {})
        started["node"] = processes(node_argv("netft_node", params=node_params),
                                    name="netft_node")
        if wait_ready:
            assert started["node"].wait_for_output("netft_node ready", 30), \
                started["node"].output()
        started["ports"] = ports
        return started

    yield probe, start
    probe.close()


def _streaming(probe: Probe, timeout: float = 15.0):
    t, status = probe.wait_diag(lambda s: Probe.level(s) == OK, timeout)
    assert t is not None, f"never OK: {status}"
    return status


@pytest.mark.integration
def test_published_wrench_is_the_emulators_model_within_one_count(cell):
    probe, start = cell
    start()
    _streaming(probe)
    model = probe.model_wrench()
    rows = probe.wait_wrench(50)
    assert len(rows) >= 50
    with probe.lock:
        assert {frame for _, _, frame in probe.wrench} == {"ft_sensor"}
    err = np.abs(np.array(rows[-20:]) - model).max()
    assert err <= COUNT * 1.01, (err, model, rows[-1])
    # The tool hangs below the flange (flange down): weight +30 N along sensor z, F_v -20 N.
    assert math.isclose(model[2], 10.0, abs_tol=0.01)
    # An operator's hand: the reading follows the model again.
    probe.apply(force=(10.0, 0.0, 0.0))
    assert wait_until(lambda: abs(probe.model_wrench()[:3] - model[:3]).max() > 5, 5.0)
    moved = probe.model_wrench()
    t0 = time.monotonic() + 0.1
    rows = probe.wait_wrench(20, since=t0)
    assert np.abs(np.array(rows[-10:]) - moved).max() <= COUNT * 1.01
    probe.apply()
    # A table 10 mm above the tool tip (flange down at z 0.363 m, tip 0.15 m below it)
    # pushes up with 5000 N/m x 0.01 m: -50 N along the sensor's z (pointing down).
    probe.set_sim(table_height=0.363 - 0.15 + 0.01)
    assert wait_until(lambda: probe.model_wrench()[2] < model[2] - 40, 5.0)
    pressed = probe.model_wrench()
    assert math.isclose(pressed[2], model[2] - 50.0, abs_tol=1.0), pressed
    rows = probe.wait_wrench(20, since=time.monotonic() + 0.1)
    assert np.abs(np.array(rows[-10:]) - pressed).max() <= COUNT * 1.01


@pytest.mark.integration
def test_dropped_records_counted_as_lost(cell):
    probe, start = cell
    start()
    _streaming(probe)
    probe.set_sim(fault__netft_drop_every=10)
    time.sleep(1.5)
    probe.set_sim(fault__netft_drop_every=0)
    t0 = time.monotonic()
    assert wait_until(lambda: any(t > t0 for t, _ in probe.sim_diag), 5.0)
    with probe.lock:
        dropped = int(Probe.values(probe.sim_diag[-1][1])["records_dropped"])
    assert dropped >= 50
    # Every record the emulator left out is counted lost at the node, and nothing else.
    _, status = probe.wait_diag(lambda s: int(Probe.values(s)["lost"]) >= 0.5 * dropped, 5.0)
    values = Probe.values(status)
    if int(values["stream_requests"]) == 1:
        assert int(values["lost"]) == dropped, (values, dropped)
    else:  # a load stall made the node re-request: records around it are not judged
        assert 0.5 * dropped <= int(values["lost"]) <= dropped, (values, dropped)
    assert int(values["duplicated"]) == 0 and int(values["reordered"]) == 0
    probe.set_sim(fault__netft_reorder_every=7)
    _, status = probe.wait_diag(lambda s: int(Probe.values(s)["reordered"]) >= 20, 5.0)
    assert int(Probe.values(status)["reordered"]) >= 20, Probe.values(status)


@pytest.mark.integration
def test_timeout_then_error_no_messages_and_recovery(cell):
    probe, start = cell
    start()
    status = _streaming(probe)
    requests_before = int(Probe.values(status)["stream_requests"])
    t_set = time.monotonic()
    probe.set_sim(fault__netft_stop=True)
    t_err, status = probe.wait_diag(
        lambda s: Probe.level(s) == ERROR and "stale" in s.message, 3.0, since=t_set)
    assert t_err is not None, status
    with probe.lock:
        last_msg = max(probe.stamps)
    err_stamp = probe.diag_stamps[id(status)]
    # receive_timeout 0.1 s: ERROR within 0.2 s of the last record (margin: loaded machine),
    # both times read on the node's clock (header stamps).
    assert err_stamp - last_msg <= 0.2 + 0.1, err_stamp - last_msg
    time.sleep(0.8)
    assert probe.stamped_after(err_stamp) == 0  # nothing stale published as fresh
    _, status = probe.wait_diag(lambda s: True, 2.0)
    assert int(Probe.values(status)["stream_requests"]) > requests_before + 1  # re-requests
    probe.set_sim(fault__netft_stop=False)
    status = _streaming(probe, 10.0)
    assert probe.wait_wrench(20, timeout=5.0)


@pytest.mark.integration
def test_software_bias_zeroes_the_reading(cell):
    probe, start = cell
    start(node={"bias_samples": 50})
    _streaming(probe)
    assert np.abs(probe.wait_wrench(5)[-1]).max() > 1.0  # offsets and weight before
    result = probe.bias()
    assert result.success, result.message
    # Zero from the tare on (allow for messages published before it and still on the way).
    assert wait_until(lambda: any(np.abs(w).max() <= COUNT * 1.01
                                  for w in probe.wrench_since(time.monotonic() - 0.5)), 5.0)
    rows = probe.wait_wrench(20, since=time.monotonic())
    assert np.abs(np.array(rows[-10:])).max() <= COUNT * 1.01
    assert "tare" in Probe.values(probe.wait_diag(lambda s: True, 2.0)[1])


@pytest.mark.integration
def test_hardware_bias_command(cell):
    probe, start = cell
    start(node={"hardware_bias": True})
    _streaming(probe)
    result = probe.bias()
    assert result.success and "0x0042" in result.message
    # The box zeroes its output (allow for records already on their way).
    assert wait_until(lambda: any(np.abs(w).max() <= COUNT * 1.01
                                  for w in probe.wrench_since(time.monotonic() - 0.5)), 5.0)
    rows = probe.wait_wrench(20, since=time.monotonic())
    assert np.abs(np.array(rows[-10:])).max() <= COUNT * 1.01


@pytest.mark.integration
def test_status_words_warning_and_error(cell):
    probe, start = cell
    start()
    _streaming(probe)
    t_set = time.monotonic()
    probe.set_sim(fault__netft_status=0x80010000)
    _, status = probe.wait_diag(lambda s: Probe.level(s) == WARN, 3.0, since=t_set)
    assert status is not None and "monitor_latched" in status.message, status
    assert probe.wait_wrench(10, timeout=3.0)  # a warning still publishes
    t_set = time.monotonic()
    probe.set_sim(fault__netft_status=0x80020000)
    t_err, status = probe.wait_diag(
        lambda s: Probe.level(s) == ERROR and "sensor fault" in s.message, 3.0, since=t_set)
    assert t_err is not None and "SATURATED" in status.message, status
    assert Probe.values(status)["saturated"] == "True"
    time.sleep(0.3)
    # Faulty records are not published (records already averaged may be 1 ms older).
    assert probe.stamped_after(probe.diag_stamps[id(status)] + 0.01) == 0
    probe.set_sim(fault__netft_status=0)
    _streaming(probe)


@pytest.mark.integration
def test_sensor_that_never_answers(cell):
    probe, start = cell
    started = start(with_sim=False, node={"use_http_calibration": False,
                                          "sensor_rate": 1000.0})
    _, status = probe.wait_diag(lambda s: "stale" in s.message, 5.0)
    assert Probe.level(status) == ERROR, status
    time.sleep(2.0)
    _, status = probe.wait_diag(lambda s: True, 2.0)
    values = Probe.values(status)
    assert 3 <= int(values["stream_requests"]) <= 8, values  # back-off 0.1 .. 2 s
    assert probe.wrench == []
    assert started["node"].alive()


@pytest.mark.integration
@pytest.mark.parametrize("fault", ["missing", "malformed"])
def test_missing_or_malformed_xml_then_recovery(cell, fault):
    probe, start = cell
    start(sim={"fault.netft_xml": fault})
    _, status = probe.wait_diag(lambda s: "calibration unavailable" in s.message, 10.0)
    assert status is not None and Probe.level(status) == ERROR, status
    assert ("404" if fault == "missing" else "malformed") in status.message
    assert probe.wrench == []
    probe.set_sim(fault__netft_xml="")
    _streaming(probe, 15.0)
    assert probe.wait_wrench(10)


@pytest.mark.integration
def test_kalman_topic_smooths_and_raw_stays(cell):
    probe, start = cell
    start(sim={"noise": True, "sensor_rate": 1000.0},
          # q = 300 N²/s³: ratio 3.9 in theory, margin for stalls of a loaded machine
          # (each one restarts the filter); the default's 3.4 is tests/test_kalman.py's.
          node={"kalman.enabled": True, "publish_rate": 1000.0,
                "kalman.process_noise_force": 300.0})
    _streaming(probe)
    t0 = time.monotonic() + 0.3
    wait_until(lambda: len([t for t, _ in probe.filtered if t > t0]) > 1500, 15.0)
    raw = np.array(probe.wrench_since(t0))
    with probe.lock:
        filt = np.array([w for t, w in probe.filtered if t > t0])
    assert len(raw) > 1000 and len(filt) > 1000
    # Pooled over the force axes (the per-axis figure is tests/test_kalman.py's).
    ratio = np.sqrt((raw[:, :3].var(axis=0)).sum() / (filt[:, :3].var(axis=0)).sum())
    assert ratio >= 3.0, ratio
    assert np.abs(raw.mean(axis=0) - filt.mean(axis=0)).max() < 0.05


@pytest.mark.integration
def test_bad_parameters_refuse_to_start(processes):
    proc = processes(node_argv("netft_node", params={"receive_timeout": -1.0}),
                     name="netft_bad")
    assert wait_until(lambda: not proc.alive(), 20.0)
    assert proc.proc.returncode == 2
    assert "receive_timeout = -1.0 outside [0.005, 10.0]" in proc.output()


@pytest.mark.integration
def test_bias_on_start_and_stop_streaming_on_shutdown(cell):
    probe, start = cell
    started = start(node={"bias_on_start": True, "bias_samples": 20, "buffered": True})
    _streaming(probe)
    # Tared once, by itself.
    assert wait_until(lambda: any(np.abs(w).max() <= COUNT * 1.01
                                  for w in probe.wrench_since(time.monotonic() - 0.5)), 5.0)
    rows = probe.wait_wrench(20, since=time.monotonic())
    assert np.abs(np.array(rows[-10:])).max() <= COUNT * 1.01

    def sim_client():
        t0 = time.monotonic()
        assert wait_until(lambda: any(t > t0 for t, _ in probe.sim_diag), 5.0)
        with probe.lock:
            return probe.sim_diag[-1][1]

    status = sim_client()
    assert status.message.startswith("streaming to"), status.message
    assert Probe.values(status)["buffered"] == "True"
    started["node"].stop()  # SIGINT: the node sends RDT stop (0x0000) on its way out
    assert wait_until(lambda: sim_client().message == "waiting for a client", 10.0)
    values = Probe.values(sim_client())
    # The emulator may also have seen the closed port first (ICMP): the request counts.
    assert int(values["stop_requests"]) >= 1, str(values)
