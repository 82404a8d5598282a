"""The capture of the D71 link on lo (ff_tools.bench.wire_capture) against the kernel's own
socket stamps on a real loopback TCP connection, and its matching to the wire log."""

import socket
import struct
import time

import numpy as np
import pytest

from ff_tools.bench import latency
from ff_tools.bench.wire_capture import WireCapture, match_motion

TIMESPEC = struct.Struct("@qq")
SO_TIMESTAMPNS = 35


def packet(pid: int, com: int) -> bytes:
    return "".join(f"{v:06d} " for v in (pid, com, 0, 1, 2, 3, 4, 5, 6)).encode()


def socket_stamp_ns(ancillary) -> int:
    """SCM_TIMESTAMPNS of a recvmsg [ns, system clock] (the KA line's source)."""
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            sec, nsec = TIMESPEC.unpack_from(data)
            return sec * 1_000_000_000 + nsec
    raise AssertionError("no socket stamp")


@pytest.fixture
def link():
    """A D71-like server socket with stamps, a capture of its port, a client (NODELAY)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]
    capture = WireCapture.open(port)
    if capture is None:
        server.close()
        pytest.skip("no CAP_NET_RAW: a packet socket on lo is not permitted here")
    capture.start()
    client = socket.create_connection(("127.0.0.1", port))
    client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    conn, _ = server.accept()
    conn.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    yield capture, client, conn, port
    for s in (client, conn, server):
        s.close()


def read(conn) -> tuple[bytes, int]:
    data, ancillary, _flags, _addr = conn.recvmsg(4096, socket.CMSG_SPACE(TIMESPEC.size))
    return data, socket_stamp_ns(ancillary)


def test_a_captured_segment_carries_the_sockets_stamp_and_a_merged_packet_its_own(link):
    capture, client, conn, _port = link
    client.sendall(packet(1, 8))
    time.sleep(0.05)
    data, alone = read(conn)                      # read alone: its own stamp
    assert data == packet(1, 8)
    client.sendall(packet(2, 8))
    time.sleep(0.03)
    client.sendall(packet(0, 0))                  # a heartbeat behind it, before the read
    time.sleep(0.05)
    data, merged = read(conn)
    assert data == packet(2, 8) + packet(0, 0)    # one read: the kernel merged the segments
    time.sleep(0.1)
    capture.stop()
    got = capture.packets()
    assert [(pid, com) for pid, com, _ in got] == [(1, 8), (2, 8), (0, 0)]
    stamps = [stamp for *_, stamp in got]
    # The tap sees the segment on its way to the socket: the same arrival, stamped a few
    # µs before the socket's stamp, never after it.
    assert 0 <= alone - stamps[0] < 1_000_000, alone - stamps[0]
    assert 0 <= merged - stamps[2] < 1_000_000    # the merged read: the heartbeat's stamp
    assert merged - stamps[1] >= 25_000_000       # the move's own arrival: 30 ms earlier


def test_only_tcp_segments_to_the_port_are_captured(link):
    capture, client, conn, port = link
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.sendto(packet(7, 3), ("127.0.0.1", port))          # same port, UDP
    other = socket.socket()
    other.bind(("127.0.0.1", 0))
    other.listen(1)
    side = socket.create_connection(other.getsockname())     # TCP, another port
    side.sendall(packet(8, 3))
    conn.sendall(packet(9, 20))                             # the D71's way back
    client.sendall(packet(3, 3))
    time.sleep(0.1)
    capture.stop()
    for s in (udp, side, other):
        s.close()
    assert [(pid, com) for pid, com, _ in capture.packets()] == [(3, 3)]


def test_captured_arrivals_pair_with_the_wire_logs_motion_packets_in_order():
    captured = [(5, 8, 2_000_000_000), (0, 0, 2_001_000_000), (6, 8, 2_002_000_000),
                (5, 8, 2_003_000_000)]          # an ID again (after a wrap)
    got = match_motion(captured, [(5, 8), (6, 8), (5, 8), (7, 8)], offset_ns=1_000_000_000)
    assert got[:3] == [pytest.approx(1.0), pytest.approx(1.002), pytest.approx(1.003)]
    assert np.isnan(got[3])                      # not captured


def test_the_capture_and_the_socket_stamps_are_compared_per_packet():
    agree = latency.capture_agreement([1.0, 2.0, 3.0, float("nan")],
                                      [1.000005, 2.004, 2.999, 4.0])
    assert agree == {"both": 3, "equal": 1, "socket_later": 1, "socket_earlier": 1}
    rows = latency.capture_rows({"capture_agreement": agree,
                                 "socket_d71_from_arrival_p50_ms": 3.0,
                                 "socket_d71_from_arrival_p99_ms": 6.0})
    assert rows[0].measured == 1 and "socket stamp later" in rows[0].target
    assert rows[1].measured == 3.0 and rows[1].target == "p99 6.00"
    assert latency.capture_rows({}) == []
