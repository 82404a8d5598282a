"""A packet capture of the D71 link on the loopback device: each motion packet's arrival as
the kernel stamped the segment that carried its last byte, before any merge in the socket.

The D71 emulator's ``KA`` line carries the ``SO_TIMESTAMPNS`` stamp of the newest segment
in its read. When a later segment (a heartbeat) arrived before the emulator read the
packet, the kernel has merged the two in the socket (``tcp_try_coalesce``) and kept the
later stamp: late, never early. A capture on ``lo`` (``AF_PACKET``, the frames the loopback
device hands to the stack, ``PACKET_HOST``) gets each segment with its own stamp, taken a
few µs before the socket's (measured: 3 µs; never after it): what a capture of the wire
shows. A kernel filter (classic BPF) keeps only TCP segments to the
D71's port, so the capture costs no Python per DDS datagram.

Needs CAP_NET_RAW; :meth:`WireCapture.open` returns None without it.
"""

from __future__ import annotations

import contextlib
import ctypes
import socket
import struct
import threading

PACKET_SIZE = 63            # DESIGN.md: 9 frames of 7 characters
ETH_P_ALL = 0x0003
PACKET_HOST = 0             # a frame delivered to this host (lo: the receiving side)
SO_ATTACH_FILTER = 26
SO_TIMESTAMPNS = 35         # Linux (= SCM_TIMESTAMPNS), not in Python's socket module
_TIMESPEC = struct.Struct("@qq")
_ANCILLARY = socket.CMSG_SPACE(_TIMESPEC.size)
_ETH = 14                   # lo frames carry a (zero) Ethernet header
_SKF_AD_PKTTYPE = 0xFFFFF000 + 4    # SKF_AD_OFF + SKF_AD_PKTTYPE
_TCP_SYN = 0x02
READ_PERIOD = 0.05          # [s] between two reads of the frames captured meanwhile


def port_filter(port: int) -> bytes:
    """A classic BPF program: accept IPv4 TCP segments (not fragments) to ``port`` that
    are delivered to the host; drop everything else (struct sock_filter array)."""
    drop = -1               # jump target: the last instruction (ret 0)
    ins = [
        (0x20, 0, 0, _SKF_AD_PKTTYPE),      # ld pkttype
        (0x15, 0, drop, PACKET_HOST),       # jeq PACKET_HOST, else drop
        (0x28, 0, 0, 12),                   # ldh [12]: ethertype
        (0x15, 0, drop, 0x0800),            # jeq IPv4, else drop
        (0x30, 0, 0, _ETH + 9),             # ldb [23]: IP protocol
        (0x15, 0, drop, socket.IPPROTO_TCP),    # jeq TCP, else drop
        (0x28, 0, 0, _ETH + 6),             # ldh [20]: flags, fragment offset
        (0x45, drop, 0, 0x1FFF),            # jset fragment offset: drop
        (0xB1, 0, 0, _ETH),                 # ldxb 4*([14]&0xf): IP header length
        (0x48, 0, 0, _ETH + 2),             # ldh [x+16]: TCP destination port
        (0x15, 0, drop, port),              # jeq port, else drop
        (0x06, 0, 0, 0x40000),              # ret: accept (the whole frame)
        (0x06, 0, 0, 0),                    # ret 0: drop
    ]
    last = len(ins) - 1
    # jt/jf count from the next instruction.
    ins = [(code, last - i - 1 if jt == drop else jt, last - i - 1 if jf == drop else jf, k)
           for i, (code, jt, jf, k) in enumerate(ins)]
    return b"".join(struct.pack("HBBI", *i) for i in ins)


class WireCapture:
    """Segments of every TCP connection to ``port`` on ``lo``, stamped by the kernel.

    :meth:`open`, :meth:`start`, run the link, :meth:`stop`, then :meth:`packets`.
    """

    def __init__(self, sock: socket.socket, port: int) -> None:
        self.sock, self.port = sock, port
        self._frames: list[tuple[int, bytes]] = []     # (realtime ns, frame)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="wire-capture", daemon=True)

    @classmethod
    def open(cls, port: int, interface: str = "lo") -> WireCapture | None:
        """A capture of the segments to ``port`` (None: not permitted, CAP_NET_RAW)."""
        try:
            sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, 0)   # receives nothing
        except (PermissionError, OSError):
            return None
        try:
            program = port_filter(port)
            code = ctypes.create_string_buffer(program)
            fprog = struct.pack("HL", len(program) // 8, ctypes.addressof(code))
            sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
            sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
            sock.bind((interface, ETH_P_ALL))         # filtered from the first frame on
        except OSError:
            sock.close()
            return None
        return cls(sock, port)

    def start(self) -> WireCapture:
        self._thread.start()
        return self

    def stop(self) -> None:
        """Read what is left, stop the thread and close the socket."""
        self._stop.set()
        self._thread.join(5.0)
        self.sock.close()

    def _run(self) -> None:
        # The kernel stamps each frame as it arrives: read them in batches, 20 wake-ups a
        # second (the socket holds seconds of the link), not one per packet.
        while not self._stop.wait(READ_PERIOD):
            self._read_all()
        self._read_all()

    def _read_all(self) -> None:
        while True:
            try:
                frame, ancillary, _flags, _addr = self.sock.recvmsg(
                    65536, _ANCILLARY, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return
            stamp = 0
            for level, kind, data in ancillary:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = _TIMESPEC.unpack_from(data)
                    stamp = sec * 1_000_000_000 + nsec
            self._frames.append((stamp, frame))

    def packets(self) -> list[tuple[int, int, int]]:
        """Each whole packet the connections carried, in stream order: (ID, Com, the
        kernel's arrival of the segment with its last byte [ns, system clock]).

        A connection is followed from its SYN (its stream offsets need the initial
        sequence number); one whose SYN was not captured is left out.
        """
        streams: dict[int, dict] = {}
        out: list[tuple[int, int, int]] = []
        for stamp, frame in self._frames:
            segment = _tcp_segment(frame)
            if segment is None:
                continue
            src, seq, flags, payload = segment
            if flags & _TCP_SYN:
                streams[src] = {"next": (seq + 1) & 0xFFFFFFFF, "data": bytearray(), "done": 0}
                continue
            st = streams.get(src)
            if st is None or not payload:
                continue
            skip = (st["next"] - seq) & 0xFFFFFFFF     # bytes already seen (retransmitted)
            if skip >= len(payload):
                continue
            st["data"] += payload[skip:]
            st["next"] = (seq + len(payload)) & 0xFFFFFFFF
            data = st["data"]
            while len(data) - st["done"] >= PACKET_SIZE:
                packet = bytes(data[st["done"]:st["done"] + PACKET_SIZE])
                st["done"] += PACKET_SIZE
                fields = packet.split()
                with contextlib.suppress(ValueError, IndexError):
                    out.append((int(fields[0]), int(fields[1]), stamp))
        return out


def _tcp_segment(frame: bytes) -> tuple[int, int, int, bytes] | None:
    """(source port, sequence number, flags, payload) of an Ethernet + IPv4 + TCP frame."""
    if len(frame) < _ETH + 20:
        return None
    ihl = (frame[_ETH] & 0x0F) * 4
    total = struct.unpack_from("!H", frame, _ETH + 2)[0]
    tcp = _ETH + ihl
    if len(frame) < tcp + 20:
        return None
    src, _dst, seq = struct.unpack_from("!HHI", frame, tcp)
    offset = (frame[tcp + 12] >> 4) * 4
    flags = frame[tcp + 13]
    end = min(len(frame), _ETH + total)
    return src, seq, flags, frame[tcp + offset:end]


def match_motion(captured: list[tuple[int, int, int]], motion: list[tuple[int, int]],
                 offset_ns: int) -> list[float]:
    """Per motion packet of the wire log (``motion``: its (ID, Com) in order), the capture's
    arrival [monotonic s] (nan where the capture has none); ``offset_ns``: system clock
    minus monotonic clock."""
    queues: dict[tuple[int, int], list[int]] = {}
    for pid, com, stamp in captured:
        queues.setdefault((pid, com), []).append(stamp)
    taken: dict[tuple[int, int], int] = {}
    out = []
    for key in motion:
        i = taken.get(key, 0)
        stamps = queues.get(key, [])
        if i < len(stamps):
            out.append((stamps[i] - offset_ns) * 1e-9)
            taken[key] = i + 1
        else:
            out.append(float("nan"))
    return out
