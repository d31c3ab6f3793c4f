"""The ROS 1 node (rospy): ``loopclosure-ros1 _image:=/camera/image_raw [_info:=/camera/camera_info]
[_points:=/velodyne_points _camera_from_lidar:="x y z qx qy qz qw" [_odometry:=/odom]] [_fps:=10]
[_config:=FILE]``.

Subscribes to ``~image`` (``sensor_msgs/Image``, or ``CompressedImage`` for a topic ending in
``/compressed``), ``~info``, ``~points`` and ``~odometry`` (the LiDAR's poses, instead of KISS-ICP's); publishes

* ``~loops`` (``std_msgs/String``): one JSON object per verified loop: the two frames and their
  stamps, inliers, score, the relative pose (4x4, query in the match's frame) and its 6x6 covariance;
* ``~status`` (``std_msgs/String``, latched): frames processed and loops so far;
* with points: ``~path`` (``nav_msgs/Path``, the optimised keyframes) and ``~loop_markers``
  (``visualization_msgs/MarkerArray``).

rospy is Debian's (``python3-rospy``, in ``/usr/lib/python3/dist-packages``); the node runs from the
project's virtual environment with that folder appended to ``sys.path``, after the venv's own packages.
"""

from __future__ import annotations

import os
import sys

ROS1_PYTHON_PATHS = ("/usr/lib/python3/dist-packages",)
QUEUE = 10_000  # a bag played faster than the node runs is queued, not dropped
BUFFER = 1 << 26


def import_rospy():
    """rospy, from the venv if it has it, else from the system's ROS 1 packages (appended to the path)."""
    try:
        import rospy
    except ImportError:
        extra = [p for p in os.environ.get("LOOPCLOSURE_ROS1_PATH", "").split(os.pathsep) if p] + list(ROS1_PYTHON_PATHS)
        sys.path.extend(p for p in extra if os.path.isdir(p) and p not in sys.path)
        import rospy
    return rospy


def main() -> None:
    try:
        rospy = import_rospy()
    except ImportError as exc:
        raise SystemExit(f"loopclosure-ros1: rospy not found ({exc}); install ROS 1 (apt-get install ros-core "
                         "python3-rospy python3-sensor-msgs python3-nav-msgs python3-visualization-msgs)") from None
    from geometry_msgs.msg import Point, Pose, PoseStamped
    from nav_msgs.msg import Odometry, Path
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image, PointCloud2
    from std_msgs.msg import ColorRGBA, String
    from visualization_msgs.msg import Marker, MarkerArray

    from .node import LoopNode, NodeSettings
    from .online import pose_fields

    rospy.init_node("loopclosure")
    defaults = NodeSettings()
    settings = NodeSettings(**{name: type(getattr(defaults, name))(rospy.get_param(f"~{name}", getattr(defaults, name)))
                               for name in NodeSettings.__dataclass_fields__})
    loops_pub = rospy.Publisher("~loops", String, queue_size=QUEUE)
    status_pub = rospy.Publisher("~status", String, queue_size=1, latch=True)
    path_pub = rospy.Publisher("~path", Path, queue_size=10, latch=True)
    markers_pub = rospy.Publisher("~loop_markers", MarkerArray, queue_size=10, latch=True)

    def pose(T):
        (x, y, z), (qx, qy, qz, qw) = pose_fields(T)
        p = Pose()
        p.position.x, p.position.y, p.position.z = x, y, z
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = qx, qy, qz, qw
        return p

    def publish_path(stamps, poses, segments):
        now = rospy.Time.from_sec(stamps[-1])
        msg = Path()
        msg.header.stamp, msg.header.frame_id = now, settings.frame_id
        for t, T in zip(stamps, poses):
            stamped = PoseStamped()
            stamped.header.stamp, stamped.header.frame_id = rospy.Time.from_sec(t), settings.frame_id
            stamped.pose = pose(T)
            msg.poses.append(stamped)
        path_pub.publish(msg)
        marker = Marker(type=Marker.LINE_LIST, action=Marker.ADD, ns="loops", id=0)
        marker.header = msg.header
        marker.pose.orientation.w = 1.0
        marker.scale.x = 0.3
        marker.color = ColorRGBA(0.1, 0.8, 0.2, 1.0)
        marker.points = [Point(*map(float, p)) for pair in segments for p in pair]
        markers_pub.publish(MarkerArray(markers=[marker]))

    try:
        node = LoopNode(settings, lambda event: loops_pub.publish(String(data=event.to_json())),
                        lambda text: status_pub.publish(String(data=text)), publish_path, log=rospy.logwarn)
    except ValueError as exc:
        rospy.logfatal(f"loopclosure: {exc}")
        raise SystemExit(1) from None
    if settings.info:
        rospy.Subscriber(settings.info, CameraInfo, node.on_info, queue_size=QUEUE)
    rospy.Subscriber(settings.image, CompressedImage if settings.compressed() else Image, node.on_image,
                     queue_size=QUEUE, buff_size=BUFFER)
    if settings.odometry:
        rospy.Subscriber(settings.odometry, Odometry, node.on_odometry, queue_size=QUEUE)
    if settings.points:
        rospy.Subscriber(settings.points, PointCloud2, node.on_points, queue_size=QUEUE, buff_size=BUFFER)
    rospy.loginfo(f"loopclosure: {'SLAM on ' + settings.points + ' and ' if settings.points else 'loops on '}"
                  f"{settings.image}")
    rospy.spin()


if __name__ == "__main__":
    main()
