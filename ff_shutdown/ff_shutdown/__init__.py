"""Orderly stop of the cell's node processes on SIGINT/SIGTERM (:mod:`.signals`), and every
thread's stack on demand (:mod:`.stacks`). No rclpy."""

from .signals import CLEANUP_LIMIT, SIGNAL_POLL, STOP_SIGNALS, StopSignals, catch_stop_early
from .stacks import DUMP_SIGNAL, enable_stack_dumps

__all__ = ["CLEANUP_LIMIT", "DUMP_SIGNAL", "SIGNAL_POLL", "STOP_SIGNALS", "StopSignals",
           "catch_stop_early", "enable_stack_dumps"]
