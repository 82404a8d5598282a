"""AS TCP instructions on real sockets: TCP_LISTEN, TCP_ACCEPT, TCP_RECV, TCP_SEND,
TCP_CLOSE, TCP_END_LISTEN (and TCP_CONNECT).

Return codes (the first variable of each instruction): 0 or, for TCP_ACCEPT / TCP_CONNECT,
a socket id >= 1 on success; a negative AS error number otherwise.

* ``-34024`` (E4024) communication time-out: TCP_ACCEPT, TCP_RECV or TCP_SEND found nothing
  within the time-out. This number is the one public AS programs test for a receive
  time-out (they retry on it and reconnect on any other error).
* ``-34025`` the connection is closed or was reset by the peer, or the socket id is not an
  open connection, and ``-34000`` a port that cannot be listened on (in use, not
  listening). These two numbers are this simulator's choice: the public material
  consulted names only E4024; a program should treat every negative value other than
  -34024 as "connection lost".

Everything binds ``host`` (127.0.0.1 by default). ``port_map`` maps the port a program
names to the one actually used, so tests run the shipped program on free ports.
"""

from __future__ import annotations

import contextlib
import logging
import select
import socket
import threading
import time
from collections.abc import Callable

from sim_cell import arrival as arrival_stamp
from sim_cell.as_lang import ast as A
from sim_cell.as_lang.access import element_after
from sim_cell.as_lang.builtins import as_int, check_string
from sim_cell.as_lang.errors import ASHalt, ASRuntimeError

log = logging.getLogger(__name__)

OK = 0
E_TIMEOUT = -34024
E_CLOSED = -34025
E_PORT = -34000
SLICE = 0.05  # [s] blocking waits are cut into slices to notice an aborted task
MAX_LENGTH = 255


class TcpStack:
    """The controller's TCP sockets.

    Args:
        host: address every listening socket binds.
        port_map: program port -> real port.
        recv_max_elements: string elements one TCP_RECV fills at most.
        tap: the "network" between program and peer (wire log, link faults): an object
            with ``rx(sid, data) -> data`` and ``tx(sid, data) -> data``; what it returns
            is what passes (b"" drops it).
    """

    def __init__(self, host: str = "127.0.0.1", port_map: dict[int, int] | None = None,
                 recv_max_elements: int = 4, tap=None) -> None:
        self.host = host
        # optional: tap.rx(sid, bytes, arrival [monotonic s] | None, bytes still queued) -> bytes,
        # tap.tx(sid, bytes) -> bytes
        self.tap = tap
        self.port_map = dict(port_map or {})
        self.recv_max_elements = recv_max_elements
        self._listeners: dict[int, socket.socket] = {}
        self._conns: dict[int, socket.socket] = {}
        self._next_id = 1
        self._lock = threading.Lock()
        self._send_locks: dict[int, threading.Lock] = {}
        self.listening = threading.Event()  # set once any port is listened on

    def real_port(self, port: int) -> int:
        return self.port_map.get(port, port)

    def listen(self, port: int) -> int:
        """TCP_LISTEN: start listening on ``port``; return 0 or E_PORT."""
        with self._lock:
            if port in self._listeners:
                return E_PORT
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((self.host, self.real_port(port)))
                s.listen(1)
            except OSError as err:
                s.close()
                log.warning("TCP_LISTEN %d (real %d): %s", port, self.real_port(port), err)
                return E_PORT
            s.setblocking(False)
            self._listeners[port] = s
        self.listening.set()
        log.info("AS TCP listening on %s:%d (program port %d)", self.host,
                 self.real_port(port), port)
        return OK

    def accept(self, port: int, timeout: float, stop: Callable[[], bool]):
        """TCP_ACCEPT: wait up to ``timeout`` [s]; return (socket id or error, client ip)."""
        with self._lock:
            ls = self._listeners.get(port)
        if ls is None:
            return E_PORT, None
        ready = _wait(ls, timeout, stop, write=False)
        if not ready:
            return E_TIMEOUT, None
        try:
            conn, addr = ls.accept()
        except OSError:
            return E_TIMEOUT, None
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        arrival_stamp.enable(conn)  # the tap's KA lines
        with self._lock:
            sid = self._next_id
            self._next_id += 1
            self._conns[sid] = conn
        log.info("AS TCP accepted %s on port %d as socket %d", addr, port, sid)
        return sid, addr[0]

    def connect(self, port: int, ip: str, timeout: float) -> int:
        """TCP_CONNECT: connect to ``ip``:``port``; return a socket id or an error."""
        try:
            conn = socket.create_connection((ip, self.real_port(port)), timeout=timeout)
        except TimeoutError:
            return E_TIMEOUT
        except OSError:
            return E_CLOSED
        conn.setblocking(False)
        with self._lock:
            sid = self._next_id
            self._next_id += 1
            self._conns[sid] = conn
        return sid

    def recv(self, sid: int, timeout: float, max_length: int, stop: Callable[[], bool]):
        """TCP_RECV: return (code, list of received strings of at most ``max_length``)."""
        conn = self._conns.get(sid)
        if conn is None:
            return E_CLOSED, []
        if not _wait(conn, timeout, stop, write=False):
            return E_TIMEOUT, []
        try:
            data, ancillary, _flags, _addr = conn.recvmsg(max_length * self.recv_max_elements,
                                                          arrival_stamp.ANCILLARY)
        except BlockingIOError:
            return E_TIMEOUT, []
        except OSError:
            return E_CLOSED, []
        if not data:
            return E_CLOSED, []
        if self.tap is not None:
            arrival = arrival_stamp.kernel_arrival(ancillary)
            behind = arrival_stamp.queued(conn) if arrival is not None else 0
            data = self.tap.rx(sid, data, arrival, behind)
            if not data:
                return E_TIMEOUT, []
        text = data.decode("latin-1")
        return OK, [text[i:i + max_length] for i in range(0, len(text), max_length)]

    def send(self, sid: int, data: str, timeout: float, stop: Callable[[], bool]) -> int:
        """TCP_SEND: send ``data``; return 0, E_TIMEOUT or E_CLOSED."""
        conn = self._conns.get(sid)
        if conn is None:
            return E_CLOSED
        buf = data.encode("latin-1")
        # Two tasks may send on one socket (ffcell.as: replies and state); each TCP_SEND
        # goes out whole, never interleaved with another's.
        with self._send_locks.setdefault(sid, threading.Lock()):
            if self.tap is not None:
                buf = self.tap.tx(sid, buf)
            return self._send_all(conn, buf, timeout, stop)

    def send_raw(self, sid: int, data: bytes, timeout: float = 1.0) -> int:
        """Send bytes on a connection from outside the program (a link fault), whole."""
        conn = self._conns.get(sid)
        if conn is None:
            return E_CLOSED
        with self._send_locks.setdefault(sid, threading.Lock()):
            return self._send_all(conn, data, timeout, lambda: False)

    @staticmethod
    def _send_all(conn: socket.socket, buf: bytes, timeout: float,
                  stop: Callable[[], bool]) -> int:
        deadline = time.monotonic() + timeout
        while buf:
            try:
                n = conn.send(buf)
                buf = buf[n:]
                continue
            except BlockingIOError:
                pass
            except OSError:
                return E_CLOSED
            left = deadline - time.monotonic()
            if left <= 0 or not _wait(conn, left, stop, write=True):
                return E_TIMEOUT
        return OK

    def close(self, sid: int) -> int:
        """TCP_CLOSE: close a connection; return 0 or E_CLOSED (no such socket)."""
        with self._lock:
            conn = self._conns.pop(sid, None)
        if conn is None:
            return E_CLOSED
        with contextlib.suppress(OSError):
            conn.shutdown(socket.SHUT_RDWR)
        conn.close()
        return OK

    def end_listen(self, port: int) -> int:
        """TCP_END_LISTEN: stop listening on ``port``; return 0 or E_PORT."""
        with self._lock:
            ls = self._listeners.pop(port, None)
        if ls is None:
            return E_PORT
        ls.close()
        return OK

    def close_all(self) -> None:
        with self._lock:
            conns, self._conns = list(self._conns.values()), {}
            listeners, self._listeners = list(self._listeners.values()), {}
        for s in conns + listeners:
            with contextlib.suppress(OSError):
                s.close()

    def open_connections(self) -> int:
        return len(self._conns)


def _wait(sock: socket.socket, timeout: float, stop: Callable[[], bool], write: bool) -> bool:
    """Wait until ``sock`` is readable (writable); False on time-out. Raises ASHalt on stop."""
    deadline = time.monotonic() + max(0.0, timeout)
    while True:
        left = deadline - time.monotonic()
        try:
            if write:
                _, ready, _ = select.select([], [sock], [], max(0.0, min(SLICE, left)))
            else:
                ready, _, _ = select.select([sock], [], [], max(0.0, min(SLICE, left)))
        except (OSError, ValueError):
            return True  # closed meanwhile: let the caller's recv/send report it
        if ready:
            return True
        if stop():
            raise ASHalt()
        if left <= 0:
            return False


# --- statements -----------------------------------------------------------------------
def _timeout(v: object, name: str, whole: bool = False) -> float:
    if isinstance(v, str) or v < 0:
        raise ASRuntimeError(f"{name}: time-out must be a number >= 0 s, got {v!r}")
    if whole and float(v) != int(v):
        raise ASRuntimeError(f"{name}: time-out {v} s; the d71 profile takes whole seconds")
    return float(v)


def _c_listen(c, st: A.Cmd):
    set_ret, port = c.setter(st.args[0]), c.expr(st.args[1])
    tcp = c.interp.tcp

    def tcp_listen(fr):
        set_ret(fr, float(tcp.listen(as_int("TCP_LISTEN port", port(fr)))))
    return tcp_listen


def _c_accept(c, st: A.Cmd):
    set_ret, port, tmo = c.setter(st.args[0]), c.expr(st.args[1]), c.expr(st.args[2])
    ip_ref = c.ref(st.args[3]) if len(st.args) > 3 else None
    tcp = c.interp.tcp
    whole = c.interp.profile.whole_second_timeouts

    def tcp_accept(fr):
        task = fr.task
        sid, ip = tcp.accept(as_int("TCP_ACCEPT port", port(fr)),
                             _timeout(tmo(fr), "TCP_ACCEPT", whole), task.stop_now)
        set_ret(fr, float(sid))
        if ip is not None and ip_ref is not None:
            _store_ip(ip_ref(fr), ip)
    return tcp_accept


def _store_ip(ref, ip: str) -> None:
    d, key = ref
    if not isinstance(key, tuple):
        raise ASRuntimeError("the client address variable must be an array element (ip[1])")
    for k, part in enumerate(ip.split(".")):
        d[element_after(key, k)] = float(part)


def _c_connect(c, st: A.Cmd):
    set_ret, port, ip_ref = c.setter(st.args[0]), c.expr(st.args[1]), c.ref(st.args[2])
    tmo = c.expr(st.args[3]) if len(st.args) > 3 else (lambda fr: 10.0)
    tcp = c.interp.tcp

    def tcp_connect(fr):
        d, key = ip_ref(fr)
        if not isinstance(key, tuple):
            raise ASRuntimeError("TCP_CONNECT address must be an array element (ip[1])")
        try:
            ip = ".".join(str(int(d[element_after(key, k)])) for k in range(4))
        except KeyError:
            raise ASRuntimeError(f"TCP_CONNECT: address {key[0]}[] is not defined") from None
        set_ret(fr, float(tcp.connect(as_int("TCP_CONNECT port", port(fr)), ip,
                                      _timeout(tmo(fr), "TCP_CONNECT"))))
    return tcp_connect


def _string_element_ref(c, arg, what: str):
    """The ref of ``arg``, which must be a string array element: the buffer of TCP_RECV
    and TCP_SEND (``what`` starts the error message)."""
    if not arg.is_string or not arg.index:
        raise ASRuntimeError(f"{what} a string array element ($buf[1])")
    return c.ref(arg)


def _c_recv(c, st: A.Cmd):
    set_ret, sock = c.setter(st.args[0]), c.expr(st.args[1])
    buf_ref = _string_element_ref(c, st.args[2], "TCP_RECV stores into")
    set_count = c.setter(st.args[3])
    tmo = c.expr(st.args[4])
    max_len = c.expr(st.args[5]) if len(st.args) > 5 else (lambda fr: float(MAX_LENGTH))
    tcp = c.interp.tcp
    whole = c.interp.profile.whole_second_timeouts

    def tcp_recv(fr):
        n = as_int("TCP_RECV max length", max_len(fr))
        if not 1 <= n <= MAX_LENGTH:
            raise ASRuntimeError(f"TCP_RECV max length {n} outside 1..{MAX_LENGTH}")
        task = fr.task
        code, parts = tcp.recv(as_int("TCP_RECV socket", sock(fr)),
                               _timeout(tmo(fr), "TCP_RECV", whole), n, task.stop_now)
        d, key = buf_ref(fr)
        for k, part in enumerate(parts):
            d[element_after(key, k)] = part
        set_count(fr, float(len(parts)))
        set_ret(fr, float(code))
    return tcp_recv


def _c_send(c, st: A.Cmd):
    set_ret, sock = c.setter(st.args[0]), c.expr(st.args[1])
    buf_ref = _string_element_ref(c, st.args[2], "TCP_SEND sends")
    count = c.expr(st.args[3])
    tmo = c.expr(st.args[4]) if len(st.args) > 4 else (lambda fr: 1.0)
    tcp = c.interp.tcp
    whole = c.interp.profile.whole_second_timeouts

    def tcp_send(fr):
        d, first = buf_ref(fr)
        n = as_int("TCP_SEND count", count(fr))
        parts = []
        for k in range(n):
            key = element_after(first, k)
            if key not in d:
                raise ASRuntimeError(f"TCP_SEND: {key[0]}[{key[1][0]}] is not defined")
            parts.append(check_string(d[key]))
        task = fr.task
        set_ret(fr, float(tcp.send(as_int("TCP_SEND socket", sock(fr)), "".join(parts),
                                   _timeout(tmo(fr), "TCP_SEND", whole), task.stop_now)))
    return tcp_send


def _c_close(c, st: A.Cmd):
    set_ret, sock = c.setter(st.args[0]), c.expr(st.args[1])
    tcp = c.interp.tcp
    return lambda fr: set_ret(fr, float(tcp.close(as_int("TCP_CLOSE socket", sock(fr)))))


def _c_end_listen(c, st: A.Cmd):
    set_ret, port = c.setter(st.args[0]), c.expr(st.args[1])
    tcp = c.interp.tcp
    return lambda fr: set_ret(fr, float(tcp.end_listen(as_int("TCP_END_LISTEN port",
                                                               port(fr)))))


COMMANDS = {
    "TCP_LISTEN": _c_listen, "TCP_ACCEPT": _c_accept, "TCP_CONNECT": _c_connect,
    "TCP_RECV": _c_recv, "TCP_SEND": _c_send, "TCP_CLOSE": _c_close,
    "TCP_END_LISTEN": _c_end_listen,
}
