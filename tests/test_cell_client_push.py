"""CellClient.push against a real recorder process: after the first push (acknowledged, so
both ends know each other) a push never waits for the subscribers' acknowledgement (Fast DDS
sends it on its 3 s heartbeat: an Operator.apply of 3 pushes took 9 s), and close() still
delivers every push made before it."""

from __future__ import annotations

import signal
import sys

import pytest

from ff_tools.bag import BagReader
from ff_tools.client import CellClient
from support import wait_until

pytestmark = pytest.mark.integration


def test_pushes_to_a_frozen_subscriber_return_and_close_delivers_them(processes, tmp_path):
    bag = tmp_path / "pushes"
    recorder = processes([sys.executable, "-m", "ff_tools.recorder", str(bag),
                          "/sim_cell/apply_wrench"], name="recorder")
    assert recorder.wait_for_output("recorder ready", 30), recorder.output()
    client = CellClient("push_client")
    closed = False
    try:
        assert wait_until(lambda: client.push_pub.get_subscription_count() >= 1, 20.0), \
            recorder.output()
        client.prime_push()       # the first push waits until both ends know each other
        recorder.proc.send_signal(signal.SIGSTOP)     # it acknowledges nothing now
        try:
            for i in range(1, 4):
                # Waiting for the acknowledgement here raised after 10 s ("not acknowledged
                # by every subscriber"): a push must go out whatever the subscribers do.
                client.push(force=(float(i), 0.0, 0.0))
        finally:
            recorder.proc.send_signal(signal.SIGCONT)
        client.close()        # waits for the acknowledgements of what was pushed
        closed = True
    finally:
        if not closed:
            client.close()
    recorder.signal(signal.SIGINT)
    assert recorder.proc.wait(20) == 0, recorder.output()
    forces = [msg.wrench.force.x for _, msg, _ in BagReader(bag).decoded(
        ["/sim_cell/apply_wrench"])]
    assert forces == [0.0, 1.0, 2.0, 3.0], recorder.output()
