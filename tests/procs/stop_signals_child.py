"""A node process stopped the way the bridge and ff_control stop: ff_shutdown.StopSignals.

``python stop_signals_child.py LIMIT [hang]``: spins a real rclpy executor (a 20 ms timer
counts its callbacks) until SIGINT/SIGTERM, prints what stopped it and whether the context
is still up, then starts the clean-up with a time limit of LIMIT s; with ``hang`` the
clean-up never ends (the limit must end the process).
"""

import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from ff_shutdown import StopSignals


def main() -> int:
    limit, hang = float(sys.argv[1]), "hang" in sys.argv[2:]
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    signals = StopSignals()
    node = rclpy.create_node("stop_signals_child")
    ticks = []
    node.create_timer(0.02, lambda: ticks.append(1))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    print("child ready", flush=True)
    try:
        received = signals.spin(executor, poll=0.05)
        print(f"stopped by {received}; context ok: {executor.context.ok()}; "
              f"timer ran: {len(ticks) > 0}", flush=True)
    finally:
        signals.start_cleanup(limit=limit)
        print("cleaning up", flush=True)
        if hang:
            stuck_cleanup()
        time.sleep(0.5)         # a second signal arrives in here (ignored)
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
    print("clean exit", flush=True)
    return 0


def stuck_cleanup() -> None:
    while True:
        time.sleep(0.1)


if __name__ == "__main__":
    sys.exit(main())
