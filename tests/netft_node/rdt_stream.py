"""The wrench and calibration the receiver tests stream (tests/netft_node)."""

import numpy as np

from netft_node.calibration import Calibration

#: The emulator's constant wrench [N, N·m], noise off.
WRENCH = np.array([3.0, -1.0, 25.0, 0.5, 0.25, -0.125])
#: Counts per N and per N·m of 1e6, the RDT rate 1000 Hz.
CAL = Calibration(1e6, 1e6, rdt_rate=1000.0)
