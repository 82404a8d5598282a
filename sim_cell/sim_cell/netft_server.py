"""The simulated Net F/T box on sockets: RDT over UDP and ``netftapi2.xml`` over HTTP (no rclpy).

:class:`NetFTEmulator` is a :class:`sim_cell.netft_box.NetFTBox` (the semantics, no sockets)
served on loopback as DESIGN.md's "Net F/T (UDP RDT)" says: one thread reads requests and
sends the records due; the web server answers ``/netftapi2.xml`` (or the XML fault of
:mod:`sim_cell.netft_faults`). The sim_cell node's parameters of this side are in
:mod:`sim_cell.netft_params`.
"""

from __future__ import annotations

import logging
import os
import select
import socket
import threading
import time
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from ff_shutdown.stacks import join_or_dump
from netft_node import rdt
from sim_cell.errors import SimCellError
from sim_cell.netft_box import NetFTBox
from sim_cell.scheduling import run_at_fifo

_log = logging.getLogger(__name__)

IP_RECVERR = getattr(socket, "IP_RECVERR", 11)  # Linux
#: With this environment variable set to a file path the emulator appends one line per burst
#: of records it sent (benchmarks: where a gap in the stream comes from), clock times [ns]:
#: ``<generated> <first record due> <last record due> <first RDT sequence> <records> <sent>``.
TRACE_ENV = "SIM_NETFT_TRACE"
FD_SETSIZE = 1024  # select()'s descriptor limit (glibc)
RECEIVE_ERROR_PAUSE = 0.0005  # [s] after a failed receive: never a spin on a socket error


class NetFTEmulator(NetFTBox):
    """Simulated Net F/T: RDT server on ``host:port``, web server on ``host:http_port``.

    Args:
        wrench: returns the true reading (F [N], M [N·m]) in ft_sensor, shape (6,).
        host: address to bind (loopback).
        port: RDT UDP port; 0 picks a free one (see :attr:`port`).
        http_port: web server TCP port; 0 picks a free one, None: no web server.
        sender_priority: SCHED_FIFO priority of the RDT sender thread (:func:`run_at_fifo`);
            0 leaves it at normal priority.
        **box: the :class:`~sim_cell.netft_box.NetFTBox` arguments (rate, counts, noise, ...).
    """

    def __init__(self, wrench: Callable[[], np.ndarray], host: str = "127.0.0.1",
                 port: int = rdt.RDT_PORT, http_port: int | None = 8049, rate: float = 1000.0,
                 counts_per_force: float = 1e6, counts_per_torque: float = 1e6,
                 noise: bool = True, seed: int = 1, buffer_size: int = 10,
                 force_unit: str = "N", torque_unit: str = "Nm",
                 clock: Callable[[], float] = time.monotonic, sender_priority: int = 0) -> None:
        super().__init__(wrench, rate=rate, counts_per_force=counts_per_force,
                         counts_per_torque=counts_per_torque, noise=noise, seed=seed,
                         buffer_size=buffer_size, force_unit=force_unit,
                         torque_unit=torque_unit, clock=clock)
        self.host = host
        self.sender_priority = sender_priority
        self.sender_scheduling = "not started"   # what the sender thread runs at
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._http_thread: threading.Thread | None = None
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_IP, IP_RECVERR, 1)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
            self.sock.bind((host, port))
        except OSError as err:
            self.sock.close()
            raise SimCellError(f"Net F/T emulator cannot bind UDP {host}:{port}: {err}") from err
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        trace = os.environ.get(TRACE_ENV, "")
        self._trace = None
        if trace:
            try:
                self._trace = open(trace, "a", buffering=1 << 16, encoding="ascii")  # noqa: SIM115
            except OSError as err:
                self.sock.close()
                raise SimCellError(f"Net F/T emulator cannot open {TRACE_ENV} {trace}: "
                                   f"{err}") from err
        self._http: ThreadingHTTPServer | None = None
        self.http_port: int | None = None
        if http_port is not None:
            try:
                self._http = _XmlServer((host, http_port), self)
            except OSError as err:
                self.sock.close()
                raise SimCellError(
                    f"Net F/T emulator cannot bind HTTP {host}:{http_port}: {err}") from err
            self.http_port = self._http.server_address[1]

    # --- lifecycle ------------------------------------------------------------------------
    def start(self) -> None:
        """Start the RDT thread and the web server."""
        if self._thread is not None:
            raise SimCellError("Net F/T emulator already started")
        self._thread = threading.Thread(target=self._run, name="netft-emulator", daemon=True)
        self._thread.start()
        if self._http is not None:
            self._http_thread = threading.Thread(
                target=self._http.serve_forever, kwargs={"poll_interval": 0.1},
                name="netft-http", daemon=True)
            self._http_thread.start()
        _log.info("Net F/T emulator: RDT udp://%s:%d, %g Hz; XML %s", self.host, self.port,
                  self.rate, f"http://{self.host}:{self.http_port}/netftapi2.xml"
                  if self._http else "off")

    def stop(self) -> None:
        """Stop both servers and close their sockets (also if never started)."""
        self._stop.set()
        if self._http is not None and self._http_thread is not None:
            # shutdown() waits for serve_forever's loop to end: never, if it never ran
            self._http.shutdown()
        join_or_dump([t for t in (self._thread, self._http_thread) if t is not None], 2.0)
        if self._http is not None:
            self._http.server_close()
        self.sock.close()
        if self._trace is not None:
            self._trace.close()
            self._trace = None

    def stats(self) -> dict:
        """The box's counters (:meth:`NetFTBox.stats`) and what the sender thread runs at."""
        out = super().stats()
        out["sender_scheduling"] = self.sender_scheduling
        return out

    # --- thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        self.sender_scheduling = run_at_fifo(self.sender_priority)
        if self.sender_priority and not self.sender_scheduling.startswith("SCHED_FIFO"):
            _log.warning("Net F/T emulator: its sender runs at %s: the stream waits for the "
                         "PC's processes", self.sender_scheduling)
        wait_for_request = request_waiter(self.sock)
        while not self._stop.is_set():
            # Wake at most every 0.5 ms: bursts of a few records at high rates.
            if wait_for_request(self.next_due(self._clock())):
                self._read_requests()
            self._send_due()

    def _read_requests(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(2048)
            except BlockingIOError:
                return
            except ConnectionRefusedError:
                self._client_gone()
                continue
            except OSError as err:
                # Another ICMP error (IP_RECVERR queues it): left queued, the socket would
                # stay readable and the sender spin, at SCHED_FIFO above the PC's nodes.
                _log.warning("Net F/T emulator receive failed: %s", err)
                self._drain_error_queue()
                self._stop.wait(RECEIVE_ERROR_PAUSE)
                return
            self.handle(data, addr)

    def _client_gone(self) -> None:
        self.client_gone()
        self._drain_error_queue()

    def _drain_error_queue(self) -> None:
        try:
            while True:
                self.sock.recvmsg(512, 512, socket.MSG_ERRQUEUE | socket.MSG_DONTWAIT)
        except OSError:
            pass

    def _send_due(self) -> None:
        datagrams, client = self.due(self._clock())
        if datagrams and self._trace is not None:
            self._send(datagrams, client)
            burst = self.last_burst
            self._trace.write(" ".join(str(round(v * 1e9)) for v in burst[:3])
                              + f" {burst[3]} {burst[4]} {round(self._clock() * 1e9)}\n")
            return
        self._send(datagrams, client)

    def _send(self, datagrams: list[bytes], client: tuple[str, int] | None) -> None:
        for datagram in datagrams:
            try:
                self.sock.sendto(datagram, client)
            except ConnectionRefusedError:
                self._client_gone()
                return
            except BlockingIOError:
                self.not_sent(datagram)
                continue
            except OSError as err:
                _log.warning("Net F/T emulator send failed: %s", err)
                return
            self.sent(datagram, self._clock())


def request_waiter(sock: socket.socket) -> Callable[[float], bool]:
    """A wait of up to ``timeout`` [s] for a request on ``sock``; True when one is there.

    ``select`` times its wait in microseconds; ``poll`` and ``epoll`` in whole milliseconds
    rounded up, which sent a 1 kHz stream's records up to 1 ms late and two at a time (a
    real box streams evenly). ``poll`` only for a descriptor beyond ``select``'s range.
    """
    if sock.fileno() < FD_SETSIZE:
        readable = [sock]

        def wait_select(timeout: float) -> bool:
            return bool(select.select(readable, [], [], timeout)[0])

        return wait_select
    poller = select.poll()
    poller.register(sock, select.POLLIN)

    def wait_poll(timeout: float) -> bool:
        return bool(poller.poll(timeout * 1000.0))

    return wait_poll


class _XmlHandler(BaseHTTPRequestHandler):
    server: _XmlServer

    def do_GET(self) -> None:  # noqa: N802 - http.server's name
        emulator = self.server.emulator
        fault = emulator.faults.xml
        if self.path.split("?")[0] != "/netftapi2.xml" or fault == "missing":
            self.send_error(404, "Not Found")
            return
        body = emulator.xml()
        if fault == "malformed":
            body = body[: len(body) // 2]  # cut mid-document: not well-formed
        data = body.encode("utf-8")
        self.send_response(200)
        self.send_header("Content-Type", "text/xml")
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        self.wfile.write(data)

    def log_message(self, fmt: str, *args) -> None:
        _log.debug("netft http: " + fmt, *args)


class _XmlServer(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], emulator: NetFTEmulator) -> None:
        self.emulator = emulator
        super().__init__(address, _XmlHandler)


