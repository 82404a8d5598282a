"""Live view: the cell over the Foxglove WebSocket protocol (foxglove-sdk), on 127.0.0.1.

    python -m ff_tools.live [--port 8765]      # bringup --live [PORT] starts it as a child

Every cell topic is served as its CDR bytes with the same ``ros2msg`` schema the bags carry
(:func:`ff_tools.msgdef.message_definition`), hidden action topics included, so Foxglove
decodes them as it decodes our bags; /robot_description (the URDF) and /tf, /tf_static drive
its 3D panel, and ``/live/force_arrow`` (foxglove.SceneUpdate) draws the compensated force
(/ff_control/wrench_compensated, in ft_sensor axes) as an arrow at the ``tool`` frame.
``config/foxglove_layout.json`` is a layout for it (the seed's plots, the 3D arm, the
controller status, the goal feedback).

The control path pays for nothing it does not show: a topic is subscribed on DDS only while
a Foxglove client subscribes to its channel (latched topics always, their last message
replayed to each new subscriber); channels are advertised as topics appear on the graph.
:class:`LiveServer` is the rclpy-free part (``scripts/replay.py --live`` feeds it from a bag).
"""

from __future__ import annotations

if __name__ == "__main__":  # before the imports: a Ctrl-C meanwhile is only a flag
    from ff_shutdown import catch_stop_early

    catch_stop_early()

import argparse
import math
import re
import sys
import threading
import time

from .msgdef import message_definition

DEFAULT_PORT = 8765
HOST = "127.0.0.1"
ARROW_TOPIC = "/live/force_arrow"
FORCE_TOPIC = "/ff_control/wrench_compensated"
ARROW_FRAME = "tool"
ARROW_M_PER_N = 0.01  # [m/N] arrow length per newton: 20 N draws 0.2 m
NOT_SERVED = re.compile(r"^/(parameter_events|rosout)$")


class LiveError(RuntimeError):
    """The live view cannot start (port taken, foxglove-sdk missing, bad argument)."""


def arrow_pose(force_in_tool) -> tuple[tuple[float, float, float, float], float]:
    """Return (quaternion x, y, z, w turning +x onto the force, |force| [N])."""
    fx, fy, fz = (float(v) for v in force_in_tool)
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    if norm < 1e-9:
        return (0.0, 0.0, 0.0, 1.0), 0.0
    ux, uy, uz = fx / norm, fy / norm, fz / norm
    # Half-way vector between +x and u: q = (x × h, x · h) normalised.
    hx, hy, hz = 1.0 + ux, uy, uz
    h = math.sqrt(hx * hx + hy * hy + hz * hz)
    if h < 1e-9:  # u = -x: half a turn about z
        return (0.0, 0.0, 1.0, 0.0), norm
    hx, hy, hz = hx / h, hy / h, hz / h
    return (0.0, -hz, hy, hx), norm


class LiveServer:
    """A Foxglove WebSocket server on 127.0.0.1 with the cell's channels.

    Args:
        port: TCP port (0: any free one; :attr:`port` tells).
        on_subscribe: called with (topic, subscribed: bool) when the first client
            subscribes to a channel or the last one leaves (from the server's thread).

    Raises:
        LiveError: foxglove-sdk is not installed or the port cannot be bound.
    """

    def __init__(self, port: int = DEFAULT_PORT, on_subscribe=None, name: str = "ffcell") -> None:
        try:
            import foxglove
            from foxglove.channels import SceneUpdateChannel
        except ImportError as err:
            raise LiveError("the live view needs foxglove-sdk (pip install foxglove-sdk; "
                            "it is in requirements.txt)") from err
        if not 0 <= int(port) <= 65535:
            raise LiveError(f"port {port} outside 0 … 65535")
        self._foxglove = foxglove
        self._lock = threading.Lock()
        self._channels: dict[str, object] = {}
        self._by_id: dict[int, str] = {}
        self._subscribers: dict[str, set[int]] = {}
        self._on_subscribe = on_subscribe
        self._latched: dict[str, bytes] = {}
        self._arrow = SceneUpdateChannel(ARROW_TOPIC)
        self._by_id[self._arrow.id()] = ARROW_TOPIC
        try:
            self.server = foxglove.start_server(name=name, host=HOST, port=int(port),
                                                server_listener=_Listener(self))
        except Exception as err:  # noqa: BLE001 - the SDK raises its own RuntimeError types
            raise LiveError(f"cannot serve on {HOST}:{port}: {err}") from err
        self.port = self.server.port

    @property
    def url(self) -> str:
        return f"ws://{HOST}:{self.port}"

    def add_topic(self, topic: str, type_name: str, definition: str | None = None,
                  latched: bool = False) -> None:
        """Advertise a channel for a topic (once) with its ``ros2msg`` schema."""
        with self._lock:
            if topic in self._channels:
                return
            text = definition if definition is not None else message_definition(type_name)
            channel = self._foxglove.Channel(
                topic, message_encoding="cdr",
                schema=self._foxglove.Schema(name=type_name, encoding="ros2msg",
                                             data=text.encode()))
            self._channels[topic] = channel
            self._by_id[channel.id()] = topic
            if latched:
                self._latched.setdefault(topic, b"")

    def topics(self) -> list[str]:
        with self._lock:
            return sorted(self._channels)

    def wanted(self, topic: str) -> bool:
        """True while a client subscribes to the topic (or to the arrow, for the force)."""
        with self._lock:
            if self._subscribers.get(topic):
                return True
            return topic == FORCE_TOPIC and bool(self._subscribers.get(ARROW_TOPIC))

    def log(self, topic: str, data: bytes, time_ns: int | None = None) -> None:
        """Send one CDR message of a topic to the subscribed clients."""
        channel = self._channels.get(topic)
        if channel is None:
            return
        if topic in self._latched:
            self._latched[topic] = bytes(data)
        channel.log(bytes(data), log_time=time_ns if time_ns is not None else time.time_ns())

    def force_at_tool(self, force_in_tool, time_ns: int | None = None) -> None:
        """Draw the force [N] (in ft_sensor = tool axes) as an arrow at the tool frame."""
        from foxglove.messages import (
            ArrowPrimitive,
            Color,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            Timestamp,
            Vector3,
        )

        now = time_ns if time_ns is not None else time.time_ns()
        (qx, qy, qz, qw), norm = arrow_pose(force_in_tool)
        length = norm * ARROW_M_PER_N
        arrow = ArrowPrimitive(
            pose=Pose(position=Vector3(x=0.0, y=0.0, z=0.0),
                      orientation=Quaternion(x=qx, y=qy, z=qz, w=qw)),
            shaft_length=max(length - 0.02, 0.0), shaft_diameter=0.008,
            head_length=min(0.02, length), head_diameter=0.02 if length else 0.0,
            color=Color(r=1.0, g=0.2, b=0.1, a=1.0))
        entity = SceneEntity(timestamp=Timestamp(now // 1_000_000_000, now % 1_000_000_000),
                             frame_id=ARROW_FRAME, id="compensated_force", frame_locked=True,
                             arrows=[arrow])
        self._arrow.log(SceneUpdate(entities=[entity]), log_time=now)

    def _subscribed(self, channel_id: int, client_id: int, on: bool) -> None:
        with self._lock:
            topic = self._by_id.get(channel_id)
            if topic is None:
                return
            clients = self._subscribers.setdefault(topic, set())
            before = bool(clients)
            (clients.add if on else clients.discard)(client_id)
            changed = before != bool(clients)
            latched = self._latched.get(topic) if on else None
        if latched:
            self._channels[topic].log(latched)  # a late subscriber still gets the URDF
        if changed and self._on_subscribe is not None:
            self._on_subscribe(topic, bool(clients))

    def close(self) -> None:
        self.server.stop()


class _Listener:
    def __init__(self, live: LiveServer) -> None:
        self._live = live

    def on_subscribe(self, client, channel) -> None:
        self._live._subscribed(channel.id, client.id, True)

    def on_unsubscribe(self, client, channel) -> None:
        self._live._subscribed(channel.id, client.id, False)


def run_node(port: int) -> int:
    """Serve the cell's DDS graph until SIGINT/SIGTERM; 0 at once on one during start-up."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    from ff_shutdown import CLEANUP_LIMIT, StopSignals, enable_stack_dumps

    from .live_node import LiveNode

    enable_stack_dumps()
    signals = StopSignals()     # a flag, not rclpy's KeyboardInterrupt inside the executor
    if signals.stopped_early("live_view"):
        return 0

    try:
        live = LiveServer(port)
    except LiveError as err:
        print(f"live_view: {err}", file=sys.stderr, flush=True)
        return 2
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    node = LiveNode(live)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print(f"live_view ready: {live.url} (Foxglove: open connection, Foxglove WebSocket)",
          flush=True)
    try:
        signals.spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signals.start_cleanup(limit=CLEANUP_LIMIT)
        executor.shutdown()
        node.destroy_node()
        live.close()
        rclpy.try_shutdown()
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=int, default=DEFAULT_PORT,
                        help="TCP port on 127.0.0.1 (default %(default)s)")
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if not 1 <= args.port <= 65535:
        parser.error(f"--port {args.port} outside 1 … 65535")
    return run_node(args.port)


if __name__ == "__main__":
    sys.exit(main())
