"""Run the netft_node node: ``python -m netft_node [--ros-args ...]``."""

import sys

from ff_shutdown import catch_stop_early

catch_stop_early()  # before the node's imports: a Ctrl-C meanwhile is a flag, not a traceback

from netft_node.node import main  # noqa: E402

sys.exit(main())
