"""ROS 2 node ``ff_control_sensing``: compensation of every wrench sample (the 1 kHz path).

Subscribes the Net F/T wrench (``wrench_topic``), /joint_states, /flange_pose,
/kawasaki/status and /netft/bias_offset; publishes /ff_control/wrench_compensated
(ft_sensor), /ff_control/wrench_base (base_link) and /ff_control/reduced_moments on every
sample, feeds the goal runner's :class:`~ff_control.averager.SampleAverager` and its
per-sample wrench check, and while the controller runs the loop streams the base-frame
error on /kawasaki/controller_wrench.

The per-sample messages never become Python messages: the wrench (and /flange_pose) is taken
as CDR bytes (``raw=True``) and read with one ``struct`` call, the three outputs are packed
the same way (:mod:`ff_cdr`), and no pub/sub of this node keeps rclpy's default QoS-event handlers
(:mod:`ff_control.events`); the wrench subscription has its own "incompatible QoS" warning.

It is composed with the ``ff_control`` node in ``ff_control.node.main`` on one executor;
both run their callbacks on that executor's thread, so a parameter change
(:meth:`SensingNode.apply`) never races a sample.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from ff_cdr import (
    CdrError,
    ControllerStatusReader,
    JointMomentsPacker,
    JointStateReader,
    StampedReader,
    WrenchStampedPacker,
    WrenchStampedReader,
)
from ff_control import events, trace
from ff_control.averager import SampleAverager
from ff_control.compensation import Compensator, ToolCalibration
from ff_control.errors import ControlError
from ff_control.euler import rotation_angle
from ff_control.frames import quaternion_to_rotation, rot_z
from ff_control.goal_runner import GoalRunner, Status
from ff_control.kinematics import JOINT_NAMES, Kinematics, KinematicsCorrection
from ff_interfaces.msg import ControllerStatus, JointMoments

# A short queue: when the node falls behind it drops old samples instead of acting on a
# backlog (the loop must see the wrench of the pose it is at).
SENSOR_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)

#: The three per-sample monitoring topics: compensated (ft_sensor), base_link, reduced moments.
#: Reliable, depth 10 (a default-QoS subscriber matches; recorders and ``ros2 topic echo``
#: adapt to reliable); config/fastdds_loopback.xml has a writer profile named after each.
MONITORING_TOPICS = ("/ff_control/wrench_compensated", "/ff_control/wrench_base",
                     "/ff_control/reduced_moments")


@dataclass
class Pipeline:
    """The models built from the structural parameters (rebuilt when one changes)."""

    compensator: Compensator
    check_kinematics: Kinematics    # the pose check's own pin.Data (sensing thread)
    loop_kinematics: Kinematics     # the goal thread's own pin.Data
    projection: int                 # JointMoments.PROJECTION_*

    @classmethod
    def build(cls, config) -> Pipeline:
        """Build the kinematics and the compensator of a params.Config."""
        correction = (KinematicsCorrection.from_yaml(config.kinematics_correction_file)
                      if config.kinematics_correction_file else KinematicsCorrection())
        kin = Kinematics(sensor_yaw=config.sensor_yaw, correction=correction,
                         limit_margin=config.joint_limit_margin, reach=config.reach)
        calibration = ToolCalibration(config.tool_weight, config.tool_com,
                                      config.force_offset, config.moment_offset)
        projection = (JointMoments.PROJECTION_SEED if config.moment_projection == "seed"
                      else JointMoments.PROJECTION_JACOBIAN)
        return cls(Compensator(kin, calibration, config.moment_projection), kin.copy(),
                   kin.copy(), projection)


class SensingNode(Node):
    """The per-sample path (see the module docstring).

    Args:
        config: the ff_control parameters (``params.Config``).
        pipeline: compensator and kinematics built from them.
        averager: the goal runner's input.
        runner: told of every sample (wrench limits) and every status.
    """

    def __init__(self, config, pipeline: Pipeline, averager: SampleAverager,
                 runner: GoalRunner, **kwargs) -> None:
        # No services at all (parameters, type descriptions): an internal node whose every
        # entity would be rebuilt into the executor's wait set on each wake-up.
        overrides = [Parameter("start_type_description_service", value=False)]
        super().__init__("ff_control_sensing", start_parameter_services=False,
                         enable_rosout=False, parameter_overrides=overrides, **kwargs)
        self.config = config
        self.pipeline = pipeline
        self.averager = averager
        self.runner = runner
        self.joints: np.ndarray | None = None
        self.flange_rotation: np.ndarray | None = None
        self.connected = False
        self.moving = False
        self.sample_time = -math.inf        # [s] monotonic arrival of the last sample
        self.max_delay = 0.0                # [s] largest sample age at arrival
        self.pose_error = (math.nan, math.nan)      # [m], [rad]
        self.pose_error_max = (0.0, 0.0)
        self.last_base = np.zeros(6)
        self._joints_key: list | None = None    # the joints of the last compensator update
        self._pose_check_key: tuple | None = None   # joints and pose of the last pose check
        self._checked_with = None                   # ... and the kinematics it used
        self._sensor_bias = (0.0,) * 6
        self._warned_no_joints = False
        self._trace = trace.samples_from_env()      # None unless benchmarking
        state_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
        pub = self.create_publisher
        comp_topic, base_topic, moments_topic = MONITORING_TOPICS
        self._pub_comp = pub(WrenchStamped, comp_topic, 10)
        self._pub_base = pub(WrenchStamped, base_topic, 10)
        self._pub_moments = pub(JointMoments, moments_topic, 10)
        self._pub_ctrl_wrench = pub(WrenchStamped, "/kawasaki/controller_wrench", 10)
        self._reader = WrenchStampedReader()
        # geometry_msgs/PoseStamped: position x, y, z and orientation x, y, z, w after the
        # header (100 Hz from the bridge; raw like the wrench: no Python message built).
        self._pose_reader = StampedReader("7d", 8)
        self._pack_comp = WrenchStampedPacker("ft_sensor")
        self._pack_base = WrenchStampedPacker("base_link")
        self._pack_moments = JointMomentsPacker("base_link")
        self._wrench_sub = self._wrench_subscription(config.wrench_topic)
        # Raw too: the typed take built a JointState (names, three arrays) per message,
        # ~120 µs each at 100 Hz; the reader parses the names once (ff_cdr.JointStateReader).
        self._joints_reader = JointStateReader()
        self.create_subscription(JointState, "/joint_states", self._on_joints, SENSOR_QOS,
                                 raw=True)
        self.create_subscription(PoseStamped, "/flange_pose", self._on_flange_pose, state_qos,
                                 raw=True)
        self._status_reader = ControllerStatusReader()     # raw as well: 50 Hz
        self.create_subscription(ControllerStatus, "/kawasaki/status", self._on_status,
                                 state_qos, raw=True)
        # The sensor node's tare: the tool and mounting model describes raw readings, so the
        # tare is added back (a bias then leaves the compensation unchanged).
        self.create_subscription(
            WrenchStamped, "/netft/bias_offset", self._on_sensor_bias,
            QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        events.drop_default_handlers(self, keep=(self._wrench_sub,))

    def _wrench_subscription(self, topic: str):
        # Raw CDR in (read by self._reader); the one QoS warning kept is the input's.
        warn = SubscriptionEventCallbacks(incompatible_qos=self._on_incompatible_qos,
                                          use_default_callbacks=False)
        return self.create_subscription(WrenchStamped, topic, self._on_wrench, SENSOR_QOS,
                                        event_callbacks=warn, raw=True)

    def _on_incompatible_qos(self, event) -> None:
        self.get_logger().warning(
            f"a publisher of {self.config.wrench_topic} offers an incompatible QoS (policy "
            f"{event.last_policy_kind}): its samples do not arrive", throttle_duration_sec=5.0)

    # -- configuration (executor thread) ----------------------------------------------------

    def apply(self, config, pipeline: Pipeline | None = None) -> None:
        """Take changed parameters (and a rebuilt pipeline for structural ones)."""
        old = self.config
        self.config = config
        if pipeline is not None:
            if self.joints is not None:
                pipeline.compensator.set_joints(self.joints, self._controller_rotation())
            self.pipeline = pipeline
        if config.wrench_topic != old.wrench_topic:
            self.destroy_subscription(self._wrench_sub)
            self._wrench_sub = self._wrench_subscription(config.wrench_topic)

    @property
    def compensating(self) -> bool:
        return self.pipeline.compensator.ready

    def take_max_delay(self) -> float:
        """Return the largest sample delay since the last call [s] and restart it."""
        delay, self.max_delay = self.max_delay, 0.0
        return delay

    def take_pose_error_max(self) -> tuple[float, float]:
        error, self.pose_error_max = self.pose_error_max, (0.0, 0.0)
        return error

    def _controller_rotation(self) -> np.ndarray | None:
        if self.config.pose_source != "controller" or self.flange_rotation is None:
            return None
        return self.flange_rotation @ rot_z(self.config.sensor_yaw)

    # -- inputs -----------------------------------------------------------------------------

    def _on_joints(self, data: bytes) -> None:
        try:
            _, names, positions = self._joints_reader.read(data)
            if names[:6] == JOINT_NAMES:
                joints = np.array(positions[:6], dtype=float)
            else:
                index = {name: i for i, name in enumerate(names)}
                joints = np.array([positions[index[n]] for n in JOINT_NAMES], dtype=float)
            key = joints.tolist()
            rotation = self._controller_rotation()
            # At rest the bridge repeats the same joints at 100 Hz: the pose-dependent terms
            # are those of the last update (a pure function of the joints), so they stay.
            if key != self._joints_key or rotation is not None \
                    or not self.pipeline.compensator.ready:
                self.pipeline.compensator.set_joints(joints, rotation)
        except (KeyError, IndexError, ControlError, CdrError) as err:
            self._joints_key = None
            self.get_logger().warning(f"bad /joint_states ignored: {err}",
                                      throttle_duration_sec=2.0)
            return
        self._joints_key = key
        self.joints = joints

    def _on_flange_pose(self, data: bytes) -> None:
        try:
            _, (px, py, pz, qx, qy, qz, qw) = self._pose_reader.read(data)
            rotation = quaternion_to_rotation(qx, qy, qz, qw)
        except (CdrError, ControlError) as err:
            self.get_logger().warning(f"/flange_pose ignored: {err}", throttle_duration_sec=2.0)
            return
        self.flange_rotation = rotation
        joints = self.joints
        if joints is None or self.moving:
            return      # the two poses come from different packets: compare at rest only
        # At rest both repeat at 100 Hz: the same joints and pose give the same difference.
        key = (self._joints_key, px, py, pz, qx, qy, qz, qw)
        if key == self._pose_check_key and self.pipeline.check_kinematics is self._checked_with:
            error = self.pose_error
        else:
            model = self.pipeline.check_kinematics.forward(joints)
            error = (float(np.linalg.norm(model.translation - np.array([px, py, pz]))),
                     rotation_angle(model.rotation, rotation))
            self._pose_check_key, self._checked_with = key, self.pipeline.check_kinematics
        self.pose_error = error
        self.pose_error_max = (max(self.pose_error_max[0], error[0]),
                               max(self.pose_error_max[1], error[1]))

    def _on_status(self, data: bytes) -> None:
        try:
            msg = self._status_reader.read(data)
        except CdrError as err:
            self.get_logger().warning(f"/kawasaki/status ignored: {err}",
                                      throttle_duration_sec=2.0)
            return
        self.connected = msg.connected
        self.moving = msg.moving
        self.runner.on_status(Status(msg.connected, msg.stamp_ns, msg.message))

    def _on_sensor_bias(self, msg: WrenchStamped) -> None:
        f, t = msg.wrench.force, msg.wrench.torque
        self._sensor_bias = (f.x, f.y, f.z, t.x, t.y, t.z)
        self.get_logger().info(f"sensor tare {np.round(self._sensor_bias, 4).tolist()} "
                               "added back to the wrench before compensation")

    def _on_wrench(self, data: bytes) -> None:
        start_ns = time.monotonic_ns() if self._trace is not None else 0
        try:
            stamp_ns, wrench = self._reader.read(data)
        except CdrError as err:
            self.get_logger().warning(f"{self.config.wrench_topic}: sample dropped: {err}",
                                      throttle_duration_sec=2.0)
            return
        self._take_wrench(stamp_ns, wrench)
        if self._trace is not None:
            self._trace.sample(start_ns, stamp_ns)

    def destroy_node(self) -> None:
        if self._trace is not None:
            self._trace.close()
            self._trace = None
        super().destroy_node()

    def _take_wrench(self, stamp_ns: int, wrench: tuple[float, ...]) -> None:
        """One sample: Fx, Fy, Fz [N], Tx, Ty, Tz [N·m] in ft_sensor, stamped [ns]."""
        compensator = self.pipeline.compensator
        if not compensator.ready:
            if not self._warned_no_joints:
                self.get_logger().warning("wrench samples arrive but no /joint_states yet: "
                                          "not compensating")
                self._warned_no_joints = True
            return
        b = self._sensor_bias
        sample = compensator.process((wrench[0] + b[0], wrench[1] + b[1], wrench[2] + b[2],
                                      wrench[3] + b[3], wrench[4] + b[4], wrench[5] + b[5]))
        base = sample.wrench_in_base
        self.sample_time = time.monotonic()
        delay = (time.time_ns() - stamp_ns) * 1e-9    # ROS time is the system clock here
        if delay > self.max_delay:
            self.max_delay = delay
        self.averager.add_row(stamp_ns, sample.base_and_reduced)     # copied there
        self.last_base = base
        # The limits and the let-go first: a hold this sample asks for leaves before the
        # three monitoring publishes (~50 µs each to a subscriber over UDP loopback).
        self.runner.on_sample(base)
        self._publish(stamp_ns, sample)
        setpoint = self.runner.streamed_setpoint()
        if setpoint is not None:
            self._pub_ctrl_wrench.publish(
                self._pack_base.pack(stamp_ns, (base + setpoint).tolist()))

    def _publish(self, stamp_ns: int, sample) -> None:
        values = sample.values.tolist()     # compensated, base, reduced: one conversion
        self._pub_comp.publish(self._pack_comp.pack(stamp_ns, values[0:6]))
        self._pub_base.publish(self._pack_base.pack(stamp_ns, values[6:12]))
        self._pub_moments.publish(self._pack_moments.pack(stamp_ns, values[12:18],
                                                          self.pipeline.projection))
