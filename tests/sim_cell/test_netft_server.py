"""The Net F/T emulator as a plain object: RDT server behaviour, faults, XML, parameters."""

import errno
import math
import os
import socket
import threading
import time

import numpy as np
import pytest

from netft_node import rdt
from netft_node.calibration import fetch_calibration
from sim_cell import netft_server
from sim_cell.errors import ParameterError
from sim_cell.netft_box import STATUS_SATURATED
from sim_cell.netft_params import validate_sensor_parameter
from sim_cell.netft_server import NetFTEmulator
from support import assert_at_fifo_or_refused, wait_until

WRENCH = np.array([1.5, -2.25, 10.0, 0.125, -0.5, 0.75])


class Client:
    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.5)
        self.addr = ("127.0.0.1", port)

    def send(self, command: rdt.Command, count: int = 0) -> None:
        self.sock.sendto(rdt.RdtRequest(command, count).pack(), self.addr)

    def recv(self, records: int, timeout: float = 3.0) -> list[bytes]:
        out, total = [], 0
        deadline = time.monotonic() + timeout
        while total < records and time.monotonic() < deadline:
            try:
                data = self.sock.recv(4096)
            except TimeoutError:
                continue
            out.append(data)
            total += len(data) // rdt.RECORD_SIZE
        return out

    def quiet(self, wait: float = 0.3) -> bool:
        self.sock.settimeout(wait)
        try:
            self.sock.recv(4096)
        except TimeoutError:
            return True
        finally:
            self.sock.settimeout(0.5)
        return False

    def close(self) -> None:
        self.sock.close()


@pytest.fixture
def emulator():
    made = []

    def make(wrench=WRENCH, **kw):
        kw.setdefault("noise", False)
        em = NetFTEmulator(lambda: wrench, port=0, http_port=kw.pop("http_port", None), **kw)
        em.start()
        made.append(em)
        return em

    yield make
    for em in made:
        em.stop()


def records_of(datagrams):
    return rdt.decode_records(b"".join(datagrams))


def test_realtime_stream_is_the_model_in_counts(emulator):
    em = emulator(rate=2000)
    c = Client(em.port)
    c.send(rdt.Command.START_REALTIME)
    datagrams = c.recv(200)
    assert all(len(d) == rdt.RECORD_SIZE for d in datagrams)
    recs = records_of(datagrams)
    assert recs["rdt_sequence"].tolist() == list(range(1, len(recs) + 1))
    assert np.all(np.diff(recs["ft_sequence"].astype(np.int64)) > 0)
    assert np.all(recs["status"] == 0)
    np.testing.assert_array_equal(recs["counts"], np.tile(np.rint(WRENCH * 1e6), (len(recs), 1)))
    c.send(rdt.Command.STOP)
    time.sleep(0.05)
    c.recv(1000, timeout=0.2)  # drain what was in flight
    assert c.quiet()
    c.close()


def test_finite_count_and_buffered_mode(emulator):
    em = emulator(rate=1000, buffer_size=8)
    c = Client(em.port)
    c.send(rdt.Command.START_REALTIME, 5)
    assert len(records_of(c.recv(5))) == 5
    assert c.quiet()
    assert em.stats()["client"] is None
    c.send(rdt.Command.START_BUFFERED)
    datagrams = c.recv(80)
    assert {len(d) for d in datagrams} == {8 * rdt.RECORD_SIZE}
    recs = records_of(datagrams)
    assert recs["rdt_sequence"].tolist() == list(range(1, len(recs) + 1))
    c.send(rdt.Command.STOP)
    c.close()


def test_one_client_owns_the_stream(emulator):
    em = emulator(rate=500)
    a, b = Client(em.port), Client(em.port)
    a.send(rdt.Command.START_REALTIME)
    assert a.recv(5)
    b.send(rdt.Command.START_REALTIME)
    b.send(rdt.Command.STOP)  # not the owner's: ignored too
    assert b.quiet(0.3)
    assert a.recv(5)
    assert em.stats()["ignored_requests"] == 2
    a.send(rdt.Command.STOP)
    assert wait_until(lambda: em.stats()["client"] is None, 1.0)
    b.send(rdt.Command.START_REALTIME)
    assert b.recv(5)
    # The owner vanishes (its port closes): the stream is released for the next client.
    b.close()
    assert wait_until(lambda: em.stats()["client"] is None, 2.0)
    assert em.stats()["stop_requests"] == 1 and em.stats()["releases"] == 1
    a.send(rdt.Command.START_REALTIME)
    assert a.recv(5)
    a.close()


def test_bias_command_zeroes_the_output(emulator):
    em = emulator(rate=1000)
    c = Client(em.port)
    c.send(rdt.Command.START_REALTIME)
    assert c.recv(3)
    c.send(rdt.Command.SET_SOFTWARE_BIAS)
    time.sleep(0.1)
    c.recv(1000, timeout=0.1)
    recs = records_of(c.recv(20))
    assert np.all(recs["counts"][-10:] == 0)
    np.testing.assert_array_equal(em.bias_counts, np.rint(WRENCH * 1e6))
    c.close()


@pytest.mark.parametrize("data", [b"\x12\x34\x00\x02", bytes.fromhex("4321000200000000"),
                                  bytes.fromhex("1234000900000000"), b"x" * 100])
def test_bad_requests_are_counted_and_ignored(emulator, data):
    em = emulator()
    c = Client(em.port)
    c.sock.sendto(data, c.addr)
    assert c.quiet(0.3)
    assert em.stats()["bad_requests"] == 1 and em.stats()["client"] is None
    c.close()


def test_saturation_and_status_fault(emulator):
    em = emulator(wrench=np.array([700.0, 0, -2000.0, 0, 61.0, 0]))
    c = Client(em.port)
    c.send(rdt.Command.START_REALTIME)
    recs = records_of(c.recv(5))
    assert np.all(recs["status"] == STATUS_SATURATED)
    assert rdt.decode_status(int(recs["status"][0])) == ("error_summary", "saturation")
    assert recs["counts"][0].tolist() == [660_000_000, 0, -1_980_000_000, 0, 60_000_000, 0]
    em.faults.status_bits = 0x00010000
    time.sleep(0.05)
    c.recv(1000, timeout=0.05)
    recs = records_of(c.recv(5))
    assert np.all(recs["status"] == STATUS_SATURATED | 0x00010000)
    c.close()


def test_drop_reorder_and_stop_faults(emulator):
    em = emulator(rate=2000)
    em.faults.drop_every = 5
    em.faults.reorder_every = 7
    c = Client(em.port)
    c.send(rdt.Command.START_REALTIME)
    seq = records_of(c.recv(300))["rdt_sequence"].tolist()
    assert not any(s % 5 == 0 for s in seq)
    for s in (7, 14, 21):  # held back and sent after the next record
        if s % 5 and s + 1 in seq:
            assert seq.index(s) == seq.index(s + 1) + 1
    tracker = rdt.SequenceTracker()
    tracker.update(np.array(seq, dtype=np.uint32))
    assert tracker.duplicated == 0 and tracker.reordered > 0
    em.faults.drop_every = em.faults.reorder_every = 0
    em.faults.stop_sending = True
    time.sleep(0.05)
    c.recv(1000, timeout=0.05)
    assert c.quiet(0.3)
    em.faults.stop_sending = False
    assert c.recv(5)
    c.close()


def test_noise_is_seeded_gaussian_at_the_resolution(emulator):
    def sample(seed):
        em = emulator(rate=5000, noise=True, seed=seed)
        c = Client(em.port)
        c.send(rdt.Command.START_REALTIME, 2000)
        counts = records_of(c.recv(2000, timeout=5.0))["counts"].astype(float)
        c.close()
        return counts

    a, b = sample(7), sample(7)
    n = min(len(a), len(b))
    assert n > 1500
    np.testing.assert_array_equal(a[:n], b[:n])
    std = a.std(axis=0) / 1e6
    np.testing.assert_allclose(std, [1 / 8, 1 / 8, 1 / 4] + [10 / 1333] * 3, rtol=0.1)
    np.testing.assert_allclose(a.mean(axis=0) / 1e6, WRENCH, atol=0.02)


def test_rate_and_runtime_change(emulator):
    em = emulator(rate=1000)
    c = Client(em.port)
    c.send(rdt.Command.START_REALTIME)
    t0 = time.monotonic()
    n = len(records_of(c.recv(500)))
    elapsed = time.monotonic() - t0
    assert n == 500 and 0.3 < elapsed < 1.5, elapsed  # ~0.5 s: a functional check
    em.set_rate(100)
    c.recv(1000, timeout=0.05)
    t0 = time.monotonic()
    assert len(records_of(c.recv(20))) >= 20
    assert time.monotonic() - t0 > 0.1
    with pytest.raises(ParameterError, match="7000"):
        em.set_rate(8000)
    c.close()


def test_xml_document(emulator):
    from support import free_port

    em = emulator(http_port=free_port(), rate=250, force_unit="kN", torque_unit="N-mm")
    cal = fetch_calibration("127.0.0.1", em.http_port)
    assert cal.rdt_rate == 250 and cal.force_unit == "kN"
    assert math.isclose(cal.counts_per_force, 1e9) and math.isclose(cal.counts_per_torque, 1e3)
    text = em.xml()
    assert "<cfgmr>0.66;0.66;1.98;60000;60000;60000</cfgmr>" in text
    assert "<comrdtbsiz>10</comrdtbsiz>" in text


@pytest.mark.parametrize("name, value, why", [
    ("sensor_rate", 0.5, r"0.5 outside \[1.0, 7000.0\]"),
    ("sensor_rate", 7001.0, r"7001.0 outside \[1.0, 7000.0\]"),
    ("tool_com", [0.0, 0.0], "want 3"), ("noise", 1, "not true or false"),
    ("fault.netft_xml", "gone", "not one of"), ("netft_force_unit", "stone", "unknown force"),
    ("table_height", math.inf, "finite"), ("fault.netft_status", -1, r"-1 outside \[0, "),
    ("no_such", 1, "unknown"),
])
def test_sensor_parameters_validated(name, value, why):
    with pytest.raises(ParameterError, match=why):
        validate_sensor_parameter(name, value)
    assert math.isnan(validate_sensor_parameter("table_height", math.nan))


def test_constructor_limits():
    with pytest.raises(ParameterError, match="buffer_size"):
        NetFTEmulator(lambda: WRENCH, port=0, http_port=None, buffer_size=41)
    with pytest.raises(ParameterError, match="sensor_rate"):
        NetFTEmulator(lambda: WRENCH, port=0, http_port=None, rate=0)


def test_an_emulator_that_never_started_stops_and_frees_its_ports():
    # http.server's shutdown() waits for serve_forever's loop: for ever if it never ran.
    em = NetFTEmulator(lambda: WRENCH, port=0, http_port=0, noise=False)
    ports = (em.port, em.http_port)
    stopper = threading.Thread(target=em.stop, daemon=True)
    stopper.start()
    stopper.join(10.0)
    assert not stopper.is_alive(), "stop() of a never-started emulator did not return"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
        udp.bind(("127.0.0.1", ports[0]))
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as tcp:
        tcp.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        tcp.bind(("127.0.0.1", ports[1]))


def test_a_started_emulator_stops_with_both_its_threads_ended(emulator):
    em = emulator(http_port=0)
    assert fetch_calibration("127.0.0.1", em.http_port, timeout=5.0) is not None
    em.stop()
    assert not em._thread.is_alive() and not em._http_thread.is_alive()


def test_the_sender_thread_runs_at_its_fifo_priority_or_says_why_not(emulator):
    em = emulator(sender_priority=3)
    wait_until(lambda: em.stats()["sender_scheduling"] != "not started", 2.0)
    tid = em._thread.native_id
    got = em.stats()["sender_scheduling"]
    assert_at_fifo_or_refused(tid, got, 3)
    # the caller's threads keep their own scheduling
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    plain = emulator()
    wait_until(lambda: plain.stats()["sender_scheduling"] == "normal", 2.0)
    assert os.sched_getscheduler(plain._thread.native_id) == os.SCHED_OTHER


@pytest.mark.parametrize("fd_limit", [netft_server.FD_SETSIZE, 0], ids=["select", "poll"])
def test_the_request_wait_wakes_on_a_request_and_times_out_without(monkeypatch, fd_limit):
    monkeypatch.setattr(netft_server, "FD_SETSIZE", fd_limit)
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        server.bind(("127.0.0.1", 0))
        server.setblocking(False)
        wait = netft_server.request_waiter(server)
        assert wait(0.002) is False
        client.sendto(b"x" * 8, server.getsockname())
        assert wait(5.0) is True            # returns at the datagram, not after 5 s
        server.recv(64)
        assert wait(0.0) is False
    finally:
        server.close()
        client.close()


def test_the_send_trace_accounts_for_every_record_on_its_schedule(emulator, tmp_path,
                                                                   monkeypatch):
    path = tmp_path / "emu.trace"
    monkeypatch.setenv(netft_server.TRACE_ENV, str(path))
    em = emulator(rate=1000)
    c = Client(em.port)
    try:
        c.send(rdt.Command.START_REALTIME, 300)
        got = records_of(c.recv(300))
        wait_until(lambda: em.stats()["client"] is None, 3.0)
    finally:
        c.close()
    em.stop()                       # flushes the trace
    rows = [tuple(map(int, line.split())) for line in path.read_text().splitlines()]
    assert len(got) == 300 and all(len(r) == 6 for r in rows)
    assert sum(r[4] for r in rows) == em.stats()["records_sent"] == 300
    seq = 1
    for generated, first_due, last_due, first_seq, n, sent in rows:
        assert first_seq == seq                          # no record left out or counted twice
        seq += n
        assert last_due - first_due == pytest.approx((n - 1) * 1e6, abs=2)  # 1 ms apart
        assert first_due <= generated <= sent            # never sent before it was due
    dues = [r[1] for r in rows]
    assert dues == sorted(dues)


class _ErrorSocket:
    """A socket whose receive fails with an ICMP error other than "port unreachable"."""

    def __init__(self, errors_queued: int) -> None:
        self.queued = errors_queued
        self.receives = 0

    def recvfrom(self, size):
        self.receives += 1
        raise OSError(errno.EHOSTUNREACH, "No route to host")

    def recvmsg(self, size, ancsize, flags):
        assert flags & socket.MSG_ERRQUEUE
        if not self.queued:
            raise BlockingIOError
        self.queued -= 1
        return b"", [], 0, None


def test_a_receive_error_empties_the_error_queue_so_the_sender_never_spins():
    em = NetFTEmulator(lambda: WRENCH, port=0, http_port=None)
    real, em.sock = em.sock, _ErrorSocket(errors_queued=3)
    try:
        em._read_requests()
        assert em.sock.receives == 1          # one failed read, then back to the schedule
        assert em.sock.queued == 0            # the queued errors read: no longer readable
    finally:
        em.sock = real
        em.stop()
