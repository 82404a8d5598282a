"""A stand-alone ForceFeedback action server for the cross-process round-trip test.

It runs three cycles, publishing feedback each, and returns REASON_DURATION with the
goal's set point echoed in ``final_error`` so the client can check what crossed the wire.
"""

import time

import rclpy
from rclpy.action import ActionServer
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from ff_interfaces.action import ForceFeedback
from ff_shutdown import StopSignals


class EchoServer(Node):
    def __init__(self) -> None:
        super().__init__("ff_action_echo_server")
        self._server = ActionServer(self, ForceFeedback, "/force_feedback", self._execute)
        self.get_logger().info("echo server ready")

    def _execute(self, goal_handle):
        goal = goal_handle.request
        for cycle in range(1, 4):
            fb = ForceFeedback.Feedback(cycle=cycle)
            fb.error = [goal.setpoint.force.x, goal.setpoint.force.y, goal.setpoint.force.z,
                        0.0, 0.0, float(cycle)]
            goal_handle.publish_feedback(fb)
            time.sleep(0.05)
        goal_handle.succeed()
        result = ForceFeedback.Result(reason=ForceFeedback.Result.REASON_DURATION,
                                      message=f"mode {goal.mode} done", cycles=3)
        result.final_error = [goal.setpoint.force.x, goal.setpoint.force.y,
                              goal.setpoint.force.z, goal.setpoint.torque.x,
                              goal.setpoint.torque.y, goal.setpoint.torque.z]
        return result


def main() -> None:
    # As the cell's node mains: a signal only sets a flag. rclpy's own handler shuts the
    # context down under a spinning executor (RCLError in the wait set: exit 1 at SIGINT).
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    signals = StopSignals()
    node = EchoServer()
    executor = MultiThreadedExecutor()
    executor.add_node(node)
    try:
        signals.spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signals.start_cleanup()
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
