"""ff_cdr: the cell's header-stamped high-rate messages as CDR bytes (pure, no rclpy)."""

from ff_cdr.stamped import (
    CdrError,
    JointMomentsPacker,
    StampedPacker,
    StampedReader,
    WrenchStampedPacker,
    WrenchStampedReader,
)

__all__ = ["CdrError", "JointMomentsPacker", "StampedPacker", "StampedReader",
           "WrenchStampedPacker", "WrenchStampedReader"]
