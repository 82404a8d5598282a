"""The recorder node: the cell's topics into a rosbag2 MCAP bag (:mod:`ff_tools.bag`).

    python -m ff_tools.recorder BAG_DIR [TOPIC ...] [--include-hidden-topics]
                                [--exclude REGEX] [--compression zstd]
    python -m ff_tools.recorder --recover BAG_DIR     # repair a killed recorder's (or an
                                                      # older format's) bag


It discovers topics as they appear, subscribes with raw (serialized) callbacks and a QoS
adapted to the publishers' offers the way rosbag2 does (reliable only if every publisher is;
transient-local only if every publisher is), and stamps each message with the time the
middleware received it. Topic selection: all topics by default, or a list, minus an exclude
pattern. As ``ros2 bag record``, hidden topics (a name part starting with ``_``, such as an
action's ``/force_feedback/_action/feedback`` and ``/_action/status``) are recorded only with
``--include-hidden-topics``; the cell's own recordings (bringup ``--record``, the demo) pass
it, since the plots mark goals and their error from those two topics.
"""

from __future__ import annotations

if __name__ == "__main__":  # before the imports below: a Ctrl-C meanwhile is only a flag
    from ff_shutdown import catch_stop_early

    catch_stop_early()

import argparse
import importlib
import re
import sys
import time
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    LivelinessPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from .bag import BagError, BagWriter, recover

# Parameter events and node logs are not experiment data; name them to record them.
DEFAULT_EXCLUDE = r"^/(parameter_events|rosout)$"
DRAIN_LIMIT = 1000  # messages taken per callback before the executor serves others
#: [s] the stop's limit: the bag's last chunk and summary written; below the 20 s a
#: supervisor gives the recorder (ff_tools.cell), so a stuck finalise names itself first.
CLEANUP_LIMIT = 15.0


def is_hidden(topic: str) -> bool:
    """True for a hidden topic: a part of its name starts with ``_`` (rosbag2's rule)."""
    return any(part.startswith("_") for part in topic.split("/") if part)


def message_class(type_name: str) -> type:
    """Return the Python class of ``pkg/msg/Name`` (also ``pkg/action/Name_FeedbackMessage``).

    Raises:
        LookupError: the package or the type is not importable.
    """
    try:
        package, kind, name = type_name.split("/")
        module = importlib.import_module(f"{package}.{kind}")
        if kind == "action" and "_" in name:
            base, part = name.rsplit("_", 1)
            action = getattr(module, base)
            # Goal, Result, Feedback on the action; FeedbackMessage, services on its Impl.
            return getattr(action, part) if hasattr(action, part) else \
                getattr(action.Impl, part)
        return getattr(module, name)
    except (ValueError, ImportError, AttributeError) as err:
        raise LookupError(f"no Python class for {type_name!r}: {err}") from err


def _policy_name(value: object) -> str:
    return getattr(value, "name", str(value)).lower()


def _duration(value: object) -> dict[str, int]:
    ns = int(getattr(value, "nanoseconds", 0))
    if ns <= 0 or ns >= 2**63 - 1:
        return {"sec": 9223372036, "nsec": 854775807}
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def qos_to_dict(qos: QoSProfile) -> dict[str, object]:
    """Return an rclpy QoS profile in the rosbag2 metadata-v9 form."""
    return {
        "history": _policy_name(qos.history), "depth": int(qos.depth),
        "reliability": _policy_name(qos.reliability),
        "durability": _policy_name(qos.durability),
        "deadline": _duration(qos.deadline), "lifespan": _duration(qos.lifespan),
        "liveliness": _policy_name(qos.liveliness),
        "liveliness_lease_duration": _duration(qos.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def adapted_qos(offers: list[QoSProfile], depth: int = 1000) -> QoSProfile:
    """Return a subscription QoS compatible with every offer (rosbag2's adaptation)."""
    reliable = bool(offers) and all(o.reliability == ReliabilityPolicy.RELIABLE for o in offers)
    latched = bool(offers) and all(
        o.durability == DurabilityPolicy.TRANSIENT_LOCAL for o in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
        liveliness=LivelinessPolicy.AUTOMATIC)


class Recorder(Node):
    """Node that records topics into a :class:`~ff_tools.bag.BagWriter`.

    Args:
        writer: the open bag.
        topics: exact topic names to record; None records every topic discovered.
        exclude: regular expression of topic names not recorded unless named in ``topics``.
        discovery_period: how often the graph is scanned for new topics [s].
        include_hidden: also record hidden topics (``--include-hidden-topics``).
        node_name: the recorder's ROS node name.
        context: rclpy context (None: the default one).
    """

    def __init__(self, writer: BagWriter, topics: list[str] | None = None,
                 exclude: str = DEFAULT_EXCLUDE, discovery_period: float = 0.25,
                 node_name: str = "cell_recorder", context=None,
                 include_hidden: bool = False) -> None:
        super().__init__(node_name, context=context)
        self.include_hidden = include_hidden
        self.writer = writer
        self.wanted = set(topics) if topics else None
        self.exclude = re.compile(exclude) if exclude else None
        self._recording: dict[str, object] = {}
        self._skipped: set[str] = set()
        self.started = time.monotonic()
        self._timer = self.create_timer(discovery_period, self.discover)
        self.discover()

    def discover(self) -> None:
        """Subscribe to topics that appeared since the last scan."""
        for name, types in self.get_topic_names_and_types():
            if name in self._recording or name in self._skipped:
                continue
            if self.wanted is not None and name not in self.wanted:
                continue
            if self.exclude is not None and self.wanted is None and self.exclude.search(name):
                continue
            if not self.include_hidden and is_hidden(name):
                if self.wanted is not None:
                    self.get_logger().warning(f"not recording {name}: hidden topics are "
                                              "recorded only with --include-hidden-topics")
                self._skipped.add(name)
                continue
            self._subscribe(name, types[0])

    def _subscribe(self, name: str, type_name: str) -> None:
        offers = [info.qos_profile for info in self.get_publishers_info_by_topic(name)]
        if not offers:
            return  # a subscriber-only topic so far; look again at the next scan
        try:
            cls = message_class(type_name)
            self.writer.add_topic(name, type_name, [qos_to_dict(o) for o in offers])
        except (LookupError, BagError) as err:
            self.get_logger().warning(f"not recording {name} ({type_name}): {err}")
            self._skipped.add(name)
            return

        def record(data: bytes, info: dict) -> None:
            received = int(info.get("received_timestamp") or 0) or time.time_ns()
            source = int(info.get("source_timestamp") or 0) or received
            self.writer.write(name, data, received, source)

        def on_message(data: bytes, info: dict) -> None:
            if self.writer.closed:
                return
            record(data, info)
            # Drain what else is queued now: one executor wake-up (a wait set rebuilt over
            # every entity) per message is what makes a Python recorder fall behind.
            sub = self._recording[name]
            for _ in range(DRAIN_LIMIT):
                with sub.handle:
                    taken = sub.handle.take_message(cls, True)
                if taken is None:
                    break
                record(*taken)

        self._recording[name] = self.create_subscription(
            cls, name, on_message, adapted_qos(offers), raw=True)
        self.get_logger().info(f"recording {name} [{type_name}]")

    @property
    def recorded_topics(self) -> list[str]:
        return sorted(self._recording)

    def summary(self) -> str:
        """Return one line per topic: messages and mean rate since the recorder started."""
        elapsed = max(time.monotonic() - self.started, 1e-9)
        lines = []
        for name in self.recorded_topics:
            count = self.writer.topics[name].message_count
            lines.append(f"{name}: {count} messages, {count / elapsed:.1f} Hz")
        return "\n".join(lines)


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description="Record the cell's topics into a rosbag2-compatible MCAP bag.")
    parser.add_argument("bag", type=Path, help="bag folder to create")
    parser.add_argument("topics", nargs="*", help="topics to record (default: all)")
    parser.add_argument("--include-hidden-topics", action="store_true",
                        help="also record hidden topics (action feedback and status, ...)")
    parser.add_argument("--exclude", default=DEFAULT_EXCLUDE,
                        help="regex of topics not recorded (default: %(default)s)")
    parser.add_argument("--compression", choices=("none", "zstd"), default="none")
    parser.add_argument("--flush-period", type=float, default=1.0,
                        help="close and flush a chunk at least this often [s]")
    parser.add_argument("--recover", action="store_true",
                        help="repair BAG (a killed recorder's, or one of an older format) "
                             "instead of recording")
    # Intermixed: topics may follow an option (``BAG --include-hidden-topics /a /b``, as
    # bringup's recorder child is called), which plain parse_args refuses.
    return parser.parse_intermixed_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Record until SIGINT/SIGTERM (the bag is finalised, exit 0), or ``--recover`` a bag.

    A signal only sets a flag (:class:`ff_shutdown.StopSignals`, not rclpy's handler, whose
    KeyboardInterrupt could fire inside a write with the bag's lock taken); the spin loop
    ends and the bag is finalised within :data:`CLEANUP_LIMIT` (past it: every thread's
    stack to the log, exit 1).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from ff_shutdown import StopSignals, enable_stack_dumps

    enable_stack_dumps()
    signals = StopSignals()
    if signals.stopped_early("recorder"):
        return 0
    args = parse_args(sys.argv[1:] if argv is None else argv)
    if args.recover:
        try:
            info = recover(args.bag)
        except BagError as err:
            print(f"record: {err}", file=sys.stderr)
            return 1
        print(f"recovered {info['message_count']} messages into {args.bag}")
        return 0
    try:
        writer = BagWriter(args.bag, compression=args.compression,
                           flush_period=args.flush_period)
    except BagError as err:
        print(f"record: {err}", file=sys.stderr)
        return 2
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = Recorder(writer, topics=args.topics or None, exclude=args.exclude,
                    include_hidden=args.include_hidden_topics)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print(f"recorder ready: {args.bag}", flush=True)
    try:
        signals.spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signals.start_cleanup(limit=CLEANUP_LIMIT)
        info = writer.close()
        print(node.summary(), flush=True)
        print(f"recorder: {info['message_count']} messages in {writer.path}", flush=True)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
