"""State publisher node: /robot_description, /tf_static once, /tf for every /joint_states.

``python -m ff_control.state_publisher --ros-args --params-file config/cell.yaml``
(node ``state_publisher``). What a stock ROS 2 robot_state_publisher does for the FS06N,
computed with ff_control's Pinocchio model (:mod:`ff_control.description`) so that rviz and
Foxglove show the arm, the sensor frame and the tool where the control law has them:

- ``/robot_description`` (std_msgs/String, transient local): the URDF;
- ``/tf_static`` (tf2_msgs/TFMessage, transient local): link_6 → flange → ft_sensor → tool;
- ``/tf``: base_link → link_1 … link_6, stamped with each /joint_states message's stamp.
"""

from __future__ import annotations

if __name__ == "__main__":  # before the imports below: a Ctrl-C meanwhile is only a flag
    from ff_shutdown import catch_stop_early

    catch_stop_early()

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import rclpy
from geometry_msgs.msg import TransformStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from ff_control.description import BASE_FRAME, Transform, TreeTransforms, check_tool_tip, urdf
from ff_control.errors import KinematicsError, ParameterError
from ff_control.kinematics import JOINT_NAMES, SENSOR_YAW, Kinematics, KinematicsCorrection
from ff_shutdown import CLEANUP_LIMIT, StopSignals, enable_stack_dumps

NODE_NAME = "state_publisher"
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)
TF_DEPTH = 100  # tf2's own listener queue depth

#: name -> (default, description). Keep sensor_yaw and kinematics_correction_file equal to
#: ff_control's: bringup passes ff_control's values unless this node's block sets them.
PARAMETERS: dict[str, tuple[Any, str]] = {
    "sensor_yaw": (SENSOR_YAW, "[rad] M23: ft_sensor = flange rotated about z, in [-π, π]"),
    "kinematics_correction_file": ("", "calibration YAML of the model; empty: nominal"),
    "tool_tip": ([0.0, 0.0, 0.15], "[m] origin of the tool frame in ft_sensor"),
}


@dataclass(frozen=True)
class StateConfig:
    """Validated parameters of the state publisher."""

    sensor_yaw: float
    kinematics_correction_file: str
    tool_tip: tuple[float, float, float]

    def kinematics(self) -> Kinematics:
        correction = (KinematicsCorrection.from_yaml(self.kinematics_correction_file)
                      if self.kinematics_correction_file else KinematicsCorrection())
        return Kinematics(sensor_yaw=self.sensor_yaw, correction=correction)


def validate(values: Mapping[str, Any]) -> StateConfig:
    """Return the StateConfig of ``values`` (missing names take defaults) or raise."""
    unknown = sorted(set(values) - set(PARAMETERS))
    if unknown:
        raise ParameterError(f"unknown {NODE_NAME} parameters {unknown}")
    merged = {name: default for name, (default, _) in PARAMETERS.items()}
    merged.update(values)
    yaw = merged["sensor_yaw"]
    if isinstance(yaw, bool) or not isinstance(yaw, (int, float)) or not math.isfinite(yaw) \
            or abs(yaw) > math.pi:
        raise ParameterError(f"parameter sensor_yaw must be a number in [-π, π], got {yaw!r}")
    path = merged["kinematics_correction_file"]
    if not isinstance(path, str):
        raise ParameterError(f"parameter kinematics_correction_file must be a path, got {path!r}")
    try:
        tip = check_tool_tip(merged["tool_tip"])
    except (KinematicsError, TypeError, ValueError) as err:
        raise ParameterError(f"parameter tool_tip: {err}") from err
    return StateConfig(float(yaw), path, tuple(float(v) for v in tip))


def joint_vector(msg: JointState) -> list[float] | None:
    """Return JT1 … JT6 [rad] from a JointState by name, or None if one is missing."""
    try:
        index = [msg.name.index(name) for name in JOINT_NAMES]
    except ValueError:
        return None
    if len(msg.position) < len(msg.name):
        return None
    return [msg.position[i] for i in index]


def to_message(transforms: list[Transform], stamp) -> TFMessage:
    out = TFMessage()
    for t in transforms:
        m = TransformStamped()
        m.header.stamp = stamp
        m.header.frame_id = t.parent
        m.child_frame_id = t.child
        m.transform.translation.x, m.transform.translation.y, m.transform.translation.z = \
            t.translation
        r = m.transform.rotation
        r.x, r.y, r.z, r.w = t.rotation
        out.transforms.append(m)
    return out


class StatePublisher(Node):
    """Publishes the URDF and the tf tree of the FS06N from /joint_states."""

    def __init__(self) -> None:
        super().__init__(NODE_NAME)
        for name, (default, description) in PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=description))
        self.config = validate({name: self.get_parameter(name).value for name in PARAMETERS})
        try:
            kin = self.config.kinematics()
        except KinematicsError as err:
            raise ParameterError(str(err)) from err
        self.tree = TreeTransforms(kin, self.config.tool_tip)
        self.description = urdf(kin, self.config.tool_tip)
        self._pub_description = self.create_publisher(String, "/robot_description", LATCHED)
        self._pub_static = self.create_publisher(TFMessage, "/tf_static", LATCHED)
        self._pub_tf = self.create_publisher(TFMessage, "/tf", TF_DEPTH)
        self._bad_names_warned = False
        self.create_subscription(JointState, "/joint_states", self._on_joints, 10)
        self._pub_description.publish(String(data=self.description))
        self._pub_static.publish(to_message(self.tree.static(), self.get_clock().now().to_msg()))

    def _on_joints(self, msg: JointState) -> None:
        joints = joint_vector(msg)
        if joints is None:
            if not self._bad_names_warned:
                self.get_logger().warning(f"/joint_states without {list(JOINT_NAMES)} "
                                          f"(names {list(msg.name)}): no /tf")
                self._bad_names_warned = True
            return
        try:
            transforms = self.tree.moving(joints)
        except KinematicsError as err:
            self.get_logger().warning(f"no /tf for these joints: {err}",
                                      throttle_duration_sec=5.0)
            return
        self._pub_tf.publish(to_message(transforms, msg.header.stamp))


def main(args=None) -> int:
    """Run the node until SIGINT/SIGTERM; 2 if its parameters are invalid.

    rclpy's own signal handler is not installed: it shut the context down while a message
    was being taken (a RuntimeError out of the spin, exit 1, seen in test_bringup). A signal
    only sets a flag (:class:`ff_shutdown.StopSignals`); the spin loop ends, then the
    executor, the node and last the context go.
    """
    enable_stack_dumps()
    signals = StopSignals()
    if signals.stopped_early(NODE_NAME):
        return 0
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node = executor = None
    try:
        try:
            node = StatePublisher()
        except ParameterError as err:
            print(f"{NODE_NAME}: refusing to start: {err}", flush=True)
            return 2
        node.get_logger().info(f"{NODE_NAME} ready: /robot_description, /tf_static, /tf "
                               f"from {BASE_FRAME}")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        print(f"{NODE_NAME} ready", flush=True)
        signals.spin(executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        signals.start_cleanup(limit=CLEANUP_LIMIT)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
