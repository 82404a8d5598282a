"""The simulated Net F/T box on sockets: RDT over UDP and ``netftapi2.xml`` over HTTP (no rclpy).

:class:`NetFTEmulator` is a :class:`sim_cell.netft_box.NetFTBox` (the semantics, no sockets)
served on loopback as DESIGN.md's "Net F/T (UDP RDT)" says: one thread reads requests and
sends the records due; the web server answers ``/netftapi2.xml`` (or the XML fault of
:mod:`sim_cell.netft_faults`). The sim_cell node's parameters of this side are in
:mod:`sim_cell.netft_params`.
"""

from __future__ import annotations

import logging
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

_log = logging.getLogger(__name__)

IP_RECVERR = getattr(socket, "IP_RECVERR", 11)  # Linux


class NetFTEmulator(NetFTBox):
    """Simulated Net F/T: RDT server on ``host:port``, web server on ``host:http_port``.

    Args:
        wrench: returns the true reading (F [N], M [N·m]) in ft_sensor, shape (6,).
        host: address to bind (loopback).
        port: RDT UDP port; 0 picks a free one (see :attr:`port`).
        http_port: web server TCP port; 0 picks a free one, None: no web server.
        **box: the :class:`~sim_cell.netft_box.NetFTBox` arguments (rate, counts, noise, ...).
    """

    def __init__(self, wrench: Callable[[], np.ndarray], host: str = "127.0.0.1",
                 port: int = rdt.RDT_PORT, http_port: int | None = 8049, rate: float = 1000.0,
                 counts_per_force: float = 1e6, counts_per_torque: float = 1e6,
                 noise: bool = True, seed: int = 1, buffer_size: int = 10,
                 force_unit: str = "N", torque_unit: str = "Nm",
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(wrench, rate=rate, counts_per_force=counts_per_force,
                         counts_per_torque=counts_per_torque, noise=noise, seed=seed,
                         buffer_size=buffer_size, force_unit=force_unit,
                         torque_unit=torque_unit, clock=clock)
        self.host = host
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

    # --- thread ---------------------------------------------------------------------------
    def _run(self) -> None:
        poller = select.poll()
        poller.register(self.sock, select.POLLIN)
        while not self._stop.is_set():
            # Wake at most every 0.5 ms: bursts of a few records at high rates.
            wait = self.next_due(self._clock())
            events = poller.poll(wait * 1000.0)
            if events:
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
                _log.warning("Net F/T emulator receive failed: %s", err)
                return
            self.handle(data, addr)

    def _client_gone(self) -> None:
        self.client_gone()
        try:  # clear the error queue
            while True:
                self.sock.recvmsg(512, 512, socket.MSG_ERRQUEUE | socket.MSG_DONTWAIT)
        except OSError:
            pass

    def _send_due(self) -> None:
        datagrams, client = self.due(self._clock())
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


