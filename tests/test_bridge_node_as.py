"""The bridge integration scenarios (tests/test_bridge_node.py) against the D71 that is the
shipped ffcell.as under the AS interpreter (``python -m sim_cell --d71 as``).

The scenario functions are test_bridge_node's, imported unchanged; only the ``cell`` fixture
differs: it starts the sim node with ``d71_backend: as``.
"""

from __future__ import annotations

from pathlib import Path

import pytest
import test_bridge_node as scenarios
from bridge_probe import bridge_cell

pytestmark = pytest.mark.integration

AS_BACKEND = {"d71_backend": "as"}


@pytest.fixture
def cell(processes, rclpy_context, tmp_path: Path):
    with bridge_cell(processes, rclpy_context, tmp_path, AS_BACKEND) as c:
        sim = c["sim"]
        assert "ffcell.as under the AS interpreter" in sim.output(), sim.output()
        try:
            yield c
        finally:
            assert "task stopped" not in sim.output(), sim.output()  # no AS task died


test_each_move_kind_reaches_its_target = scenarios.test_each_move_kind_reaches_its_target
test_refused_targets_never_reach_the_wire = scenarios.test_refused_targets_never_reach_the_wire
test_hold_service_and_cancel_stop_a_move = scenarios.test_hold_service_and_cancel_stop_a_move
test_controller_loop_service_and_wrench_stream = \
    scenarios.test_controller_loop_service_and_wrench_stream
