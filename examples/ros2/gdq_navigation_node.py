"""A ROS 2 node that drives one robot with an exported torchrl-gdq policy.

One node per robot namespace (``/tb3_0``, ``/tb3_1``, ...): it subscribes to ``scan``
(``sensor_msgs/LaserScan``, sensor-data QoS), ``odom`` (``nav_msgs/Odometry``) and ``goal``
(``geometry_msgs/PoseStamped``, in the odometry frame), and publishes ``cmd_vel``
(``geometry_msgs/Twist``) every 50 ms (the training step) from the latest scan; a scan older than
``scan_timeout`` seconds stops the robot. Everything between the messages is
:class:`torchrl_gdq.deploy.ros.RobotController` (tested without ROS); any malformed message
gives a zero ``Twist`` and a log line.

Run (see README.md in this folder)::

    torchrl-gdq export RUN_DIR --format onnx --robot 0 --out tb3_0.onnx
    python3 gdq_navigation_node.py --ros-args -r __ns:=/tb3_0 -p policy:=tb3_0.onnx
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    import rclpy
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data
    from sensor_msgs.msg import LaserScan

    from torchrl_gdq.deploy import ExportedPolicy
    from torchrl_gdq.deploy.ros import RobotController, fill_twist

    class GDQNavigationNode(Node):
        """scan + odom + goal -> cmd_vel, one decision per control period."""

        def __init__(self) -> None:
            super().__init__("gdq_navigation")
            policy_file = self.declare_parameter("policy", "policy.onnx").value
            resampling = self.declare_parameter("resampling", "linear").value
            yaw_offset = self.declare_parameter("scanner_yaw", 0.0).value
            max_linear = self.declare_parameter("max_linear", 0.22).value
            max_angular = self.declare_parameter("max_angular", 2.84).value
            self.scan_timeout = self.declare_parameter("scan_timeout", 0.5).value
            self.controller = RobotController(
                ExportedPolicy(policy_file),
                resampling=resampling,
                yaw_offset=yaw_offset,
                max_linear=max_linear,
                max_angular=max_angular,
                logger=self.get_logger(),
            )
            self.cmd = self.create_publisher(Twist, "cmd_vel", 10)
            self.create_subscription(Odometry, "odom", self.controller.update_odometry, 10)
            self.create_subscription(PoseStamped, "goal", self.on_goal, 10)
            self.create_subscription(LaserScan, "scan", self.on_scan, qos_profile_sensor_data)
            self.scan: LaserScan | None = None
            self.scan_received = None
            period = self.controller.contract.control_period_s
            self.create_timer(period, self.on_timer)
            self.get_logger().info(f"policy {policy_file}: {self.controller.contract.input_shape}")

        def on_goal(self, msg: PoseStamped) -> None:
            self.controller.set_goal(msg.pose.position.x, msg.pose.position.y)

        def on_scan(self, msg: LaserScan) -> None:
            self.scan, self.scan_received = msg, self.get_clock().now()

        def on_timer(self) -> None:
            age = None
            if self.scan_received is not None:
                age = (self.get_clock().now() - self.scan_received).nanoseconds * 1e-9
            if age is None or age > self.scan_timeout:
                self.get_logger().warning(
                    f"safe stop: no scan for {self.scan_timeout} s", throttle_duration_sec=5.0
                )
                self.cmd.publish(Twist())
                return
            linear, angular = self.controller.decide(self.scan)
            self.cmd.publish(fill_twist(Twist(), linear, angular))

        def stop(self) -> None:
            self.cmd.publish(Twist())  # all zero

    rclpy.init(args=argv)
    node = GDQNavigationNode()
    try:
        rclpy.spin(node)
    except KeyboardInterrupt:
        pass
    finally:
        node.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
