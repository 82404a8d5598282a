"""ff_cdr: the cell's header-stamped high-rate messages as CDR bytes (pure, no rclpy)."""

from ff_cdr.joint_state import JointStateReader
from ff_cdr.stamped import (
    CdrError,
    JointMomentsPacker,
    StampedPacker,
    StampedReader,
    WrenchStampedPacker,
    WrenchStampedReader,
)
from ff_cdr.status import ControllerStatusFields, ControllerStatusReader

__all__ = ["CdrError", "ControllerStatusFields", "ControllerStatusReader", "JointMomentsPacker",
           "JointStateReader", "StampedPacker", "StampedReader", "WrenchStampedPacker",
           "WrenchStampedReader"]
