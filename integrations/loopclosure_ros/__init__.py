"""ROS nodes over the library: ``online`` is the adapter (ROS-free), ``ros1`` (rospy) and ``ros2`` (rclpy)
are the front-ends that subscribe, call it, and publish what it returns."""
