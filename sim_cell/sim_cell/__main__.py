"""Run the sim_cell node: ``python -m sim_cell [--ros-args ...]``."""

import sys

from ff_shutdown import catch_stop_early

catch_stop_early()  # before the node's imports: a Ctrl-C meanwhile is a flag, not a traceback

from sim_cell.node import main  # noqa: E402

sys.exit(main())
