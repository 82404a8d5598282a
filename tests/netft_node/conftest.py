import pytest
from rdt_stream import WRENCH

from sim_cell.netft_server import NetFTEmulator


@pytest.fixture
def emulator():
    """A Net F/T emulator on a free loopback port streaming WRENCH at 1 kHz (no HTTP)."""
    em = NetFTEmulator(lambda: WRENCH, port=0, http_port=None, rate=1000, noise=False)
    em.start()
    yield em
    em.stop()
