"""Run the ff_control node: ``python -m ff_control [--ros-args ...]``."""

import sys

from ff_shutdown import catch_stop_early

catch_stop_early()  # before the node's imports: a Ctrl-C meanwhile is a flag, not a traceback

from ff_control.node import main  # noqa: E402

sys.exit(main())
