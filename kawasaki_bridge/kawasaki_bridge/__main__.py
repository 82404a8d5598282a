"""Run the kawasaki_bridge node: ``python -m kawasaki_bridge [--ros-args ...]``."""

import sys

from ff_shutdown import catch_stop_early

catch_stop_early()  # before the node's imports: a Ctrl-C meanwhile is a flag, not a traceback

from kawasaki_bridge.node import main  # noqa: E402

sys.exit(main())
