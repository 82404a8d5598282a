"""Orderly stop of the cell's node processes on SIGINT/SIGTERM (:mod:`.signals`). No rclpy."""

from .signals import STOP_SIGNALS, StopSignals

__all__ = ["STOP_SIGNALS", "StopSignals"]
