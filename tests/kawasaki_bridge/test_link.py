"""The D71 link's socket rules (kawasaki_bridge.link): the watchdog's stall check and the
abortive close, on real loopback sockets."""

from __future__ import annotations

import socket
import time

import pytest

from kawasaki_bridge.link import abort, stall


def test_no_stall_within_the_watchdog():
    assert stall(time.monotonic(), 0.5) == ""
    assert stall(time.monotonic() - 0.4, 0.5, held_up=0.4, unsent=63) == ""


def test_a_stall_names_the_process_when_its_loop_was_held_up():
    why = stall(time.monotonic() - 0.8, 0.5, held_up=0.7)
    assert "this process stalled" in why and "0.500 s watchdog" in why


def test_a_stall_names_the_link_when_the_loop_ran_but_could_not_send():
    why = stall(time.monotonic() - 0.8, 0.5, held_up=0.1, unsent=126)
    assert "the link blocked: 126 bytes could not be sent" in why


def peer_after(close) -> bytes:
    """What the peer of a loopback connection reads after ``close`` of the other end."""
    with socket.create_server(("127.0.0.1", 0)) as server:
        client = socket.create_connection(server.getsockname())
        peer, _ = server.accept()
        with peer:
            close(client)
            close(client)                   # closing twice is harmless
            return peer.recv(4096)


def test_abort_resets_the_connection_where_a_close_would_end_it_in_order():
    assert peer_after(socket.socket.close) == b""       # an orderly end (FIN)
    with pytest.raises(ConnectionResetError):           # a reset (RST)
        peer_after(abort)
