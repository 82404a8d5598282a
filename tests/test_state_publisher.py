"""ff_control.state_publisher as a real process against the simulated cell and the bridge.

/robot_description and /tf_static arrive late-joining (transient local), /tf follows
/joint_states (same stamps, after a real move), and the tf chain base_link → … → flange
composes to the bridge's /flange_pose (the controller's own XYZOAT, not our kinematics).
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.action import ActionClient
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from tf2_msgs.msg import TFMessage

from ff_interfaces.action import Move
from support import CellPorts, ProbeNode, bridge_argv, python_module, sim_cell_argv

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     reliability=ReliabilityPolicy.RELIABLE)


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def se3(t) -> pin.SE3:
    tr, r = t.transform.translation, t.transform.rotation
    return pin.XYZQUATToSE3(np.array([tr.x, tr.y, tr.z, r.x, r.y, r.z, r.w]))


class Listener(ProbeNode):
    """Records /tf by stamp, /tf_static, /robot_description, /joint_states, /flange_pose."""

    def __init__(self, context) -> None:
        super().__init__("tf_listener_probe", context)
        self.move = ActionClient(self.node, Move, "/kawasaki/move")
        self.tf: dict[int, TFMessage] = {}
        self.static: TFMessage | None = None
        self.description: str | None = None
        self.joints: dict[int, list[float]] = {}
        self.poses: dict[int, PoseStamped] = {}
        n = self.node
        n.create_subscription(TFMessage, "/tf", self._on_tf, 100)
        n.create_subscription(TFMessage, "/tf_static", self._on_static, LATCHED)
        n.create_subscription(String, "/robot_description",
                              lambda m: setattr(self, "description", m.data), LATCHED)
        n.create_subscription(JointState, "/joint_states", self._on_joints, 100)
        n.create_subscription(PoseStamped, "/flange_pose",
                              lambda m: self.poses.__setitem__(stamp_ns(m.header.stamp), m), 100)

    def _on_tf(self, msg: TFMessage) -> None:
        self.tf[stamp_ns(msg.transforms[0].header.stamp)] = msg

    def _on_static(self, msg: TFMessage) -> None:
        self.static = msg

    def _on_joints(self, msg: JointState) -> None:
        self.joints[stamp_ns(msg.header.stamp)] = list(msg.position)

    def run_move(self, delta_rad) -> None:
        goal = Move.Goal(kind=Move.Goal.KIND_JOINTS_RELATIVE, target=[float(v) for v in delta_rad])
        handle = self.wait_future(self.move.send_goal_async(goal), 10.0)
        assert handle.accepted
        result = self.wait_future(handle.get_result_async(), 20.0).result
        assert result.success, result.message


def flange_from_tf(tf: TFMessage, static: TFMessage) -> pin.SE3:
    by_child = {t.child_frame_id: t for t in [*tf.transforms, *static.transforms]}
    pose, child = pin.SE3.Identity(), "flange"
    while child in by_child:
        t = by_child[child]
        pose = se3(t) * pose
        child = t.header.frame_id
    assert child == "base_link", f"tf chain from flange ends at {child}"
    return pose


def pose_se3(msg: PoseStamped) -> pin.SE3:
    p, o = msg.pose.position, msg.pose.orientation
    return pin.XYZQUATToSE3(np.array([p.x, p.y, p.z, o.x, o.y, o.z, o.w]))


@pytest.mark.integration
def test_tf_follows_joint_states_and_agrees_with_flange_pose(processes, rclpy_context):
    ports = CellPorts()
    sim = processes(sim_cell_argv(ports), name="sim")
    assert sim.wait_for_output("sim_cell ready", 90), sim.output()
    bridge = processes(bridge_argv(ports), name="bridge")
    assert bridge.wait_for_output("kawasaki_bridge ready", 90), bridge.output()
    state = processes(python_module("ff_control.state_publisher"), name="state_publisher")
    assert state.wait_for_output("state_publisher ready", 60), state.output()
    probe = Listener(rclpy_context)  # joins after both latched topics were published
    try:
        assert probe.spin_until(lambda: probe.description and probe.static, 30), state.output()
        model = pin.buildModelFromXML(probe.description)
        for frame in ("base_link", "link_6", "flange", "ft_sensor", "tool"):
            assert model.existFrame(frame), f"URDF lacks {frame}"
        assert [(t.header.frame_id, t.child_frame_id) for t in probe.static.transforms] == [
            ("link_6", "flange"), ("flange", "ft_sensor"), ("ft_sensor", "tool")]
        assert probe.spin_until(lambda: len(probe.tf) > 20 and len(probe.joints) > 20
                                and len(probe.poses) > 20, 30), state.output()
        assert probe.move.wait_for_server(timeout_sec=30)

        before = dict(probe.joints)
        probe.run_move(np.radians([5.0, -3.0, 4.0, 10.0, 6.0, -20.0]))
        moved_at = time.monotonic()
        assert probe.spin_until(lambda: time.monotonic() > moved_at + 1.0, 5)
        new = {s: q for s, q in probe.joints.items() if s not in before}
        assert new, "no /joint_states after the move"
        last = max(new)
        assert not np.allclose(new[last], before[max(before)], atol=1e-3), "the arm did not move"

        # Every /joint_states message has a /tf with its stamp (lost ones aside: most).
        matched = [s for s in new if s in probe.tf]
        assert len(matched) >= 0.9 * len(new), (len(matched), len(new))
        # ... and the tf chain of those stamps is the controller's flange pose.
        compared = 0
        for s in matched:
            if s not in probe.poses:
                continue
            flange = flange_from_tf(probe.tf[s], probe.static)
            ref = pose_se3(probe.poses[s])
            # The D71 reports X, Y, Z in 0.1 mm and the joints rounded too.
            np.testing.assert_allclose(flange.translation, ref.translation, atol=3e-4)
            angle = np.linalg.norm(pin.log3(flange.rotation.T @ ref.rotation))
            assert angle < 1e-3, f"tf flange is {angle:.2e} rad off /flange_pose"
            compared += 1
        assert compared >= 10, f"only {compared} stamps with both /tf and /flange_pose"
        final = flange_from_tf(probe.tf[max(matched)], probe.static)
        first = flange_from_tf(probe.tf[max(s for s in before if s in probe.tf)], probe.static)
        assert np.linalg.norm(final.translation - first.translation) > 0.01
    finally:
        probe.close()
