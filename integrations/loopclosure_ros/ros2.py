"""The ROS 2 node (rclpy): ``loopclosure-ros2 --ros-args -p image:=/camera/image_raw [-p info:=/camera/camera_info]
[-p points:=/velodyne_points -p camera_from_lidar:="x y z qx qy qz qw" [-p odometry:=/odom]] [-p fps:=10.0]
[-p config:=FILE]``.

The same node as ``ros1``, on the same adapter: ``~/loops`` (``std_msgs/String``, JSON per loop),
``~/status`` (``std_msgs/String``, transient local), and with points ``~/path`` (``nav_msgs/Path``) and
``~/loop_markers`` (``visualization_msgs/MarkerArray``). rclpy comes from a sourced ROS 2 installation
(``source /opt/ros/jazzy/setup.bash``) whose Python is the one the project is installed for.
"""

from __future__ import annotations

DEPTH = 10_000  # frames queued while the node is busy, as rosbag2 plays faster than real time


def make_node(parameter_overrides=None):
    """The node object (rclpy must be initialised); ``parameter_overrides``: rclpy ``Parameter``s."""
    from geometry_msgs.msg import Point, Pose, PoseStamped
    from nav_msgs.msg import Odometry, Path
    from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
    from std_msgs.msg import ColorRGBA, String
    from visualization_msgs.msg import Marker, MarkerArray

    from .node import LoopNode, NodeSettings
    from .online import pose_fields

    class LoopClosureNode(Node):
        def __init__(self) -> None:
            super().__init__("loopclosure", parameter_overrides=parameter_overrides or [])
            defaults = NodeSettings()
            for name in NodeSettings.__dataclass_fields__:
                self.declare_parameter(name, getattr(defaults, name))
            settings = NodeSettings(**{name: type(getattr(defaults, name))(self.get_parameter(name).value)
                                       for name in NodeSettings.__dataclass_fields__})
            self.settings = settings
            queue = QoSProfile(depth=DEPTH, reliability=ReliabilityPolicy.RELIABLE)
            latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL)
            loops = self.create_publisher(String, "~/loops", queue)
            status = self.create_publisher(String, "~/status", latched)
            self._path = self.create_publisher(Path, "~/path", latched)
            self._markers = self.create_publisher(MarkerArray, "~/loop_markers", latched)
            self.node = LoopNode(settings, lambda event: loops.publish(String(data=event.to_json())),
                                 lambda text: status.publish(String(data=text)), self._publish_path,
                                 log=lambda text: self.get_logger().warning(text))
            if settings.info:  # its own group: an image waiting for the first CameraInfo does not block it
                self.create_subscription(CameraInfo, settings.info, self.node.on_info, queue,
                                         callback_group=MutuallyExclusiveCallbackGroup())
            self.create_subscription(CompressedImage if settings.compressed() else Image, settings.image,
                                     self.node.on_image, queue, callback_group=MutuallyExclusiveCallbackGroup())
            if settings.odometry:
                self.create_subscription(Odometry, settings.odometry, self.node.on_odometry, queue,
                                         callback_group=MutuallyExclusiveCallbackGroup())
            if settings.points:
                self.create_subscription(PointCloud2, settings.points, self.node.on_points, queue,
                                         callback_group=MutuallyExclusiveCallbackGroup())

        def _stamp(self, t: float):
            from builtin_interfaces.msg import Time

            ns = int(round(t * 1e9))
            return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

        def _pose(self, T) -> Pose:
            (x, y, z), (qx, qy, qz, qw) = pose_fields(T)
            p = Pose()
            p.position.x, p.position.y, p.position.z = x, y, z
            p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = qx, qy, qz, qw
            return p

        def _publish_path(self, stamps, poses, segments) -> None:
            frame = self.settings.frame_id
            msg = Path()
            msg.header.stamp, msg.header.frame_id = self._stamp(stamps[-1]), frame
            for t, T in zip(stamps, poses):
                stamped = PoseStamped()
                stamped.header.stamp, stamped.header.frame_id = self._stamp(t), frame
                stamped.pose = self._pose(T)
                msg.poses.append(stamped)
            self._path.publish(msg)
            marker = Marker(type=Marker.LINE_LIST, action=Marker.ADD, ns="loops", id=0)
            marker.header = msg.header
            marker.pose.orientation.w = 1.0
            marker.scale.x = 0.3
            marker.color = ColorRGBA(r=0.1, g=0.8, b=0.2, a=1.0)
            marker.points = [Point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for pair in segments for p in pair]
            self._markers.publish(MarkerArray(markers=[marker]))

    return LoopClosureNode()


def main(args=None) -> None:
    try:
        import rclpy
        from rclpy.executors import MultiThreadedExecutor
    except ImportError as exc:
        raise SystemExit(f"loopclosure-ros2: rclpy not found ({exc}); source a ROS 2 installation first, "
                         "e.g. source /opt/ros/jazzy/setup.bash") from None
    rclpy.init(args=args)
    try:
        node = make_node()
    except ValueError as exc:
        rclpy.shutdown()
        raise SystemExit(f"loopclosure-ros2: {exc}") from None
    executor = MultiThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    main()
