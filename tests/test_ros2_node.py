"""The ROS 2 node, in this process with rclpy: frames published one by one, its loops collected and
compared with ``loopclosure run`` on the same bag. rclpy is not installable on these machines (no ROS 2
packages for Debian 12), so this runs only where a ROS 2 installation is sourced."""

from __future__ import annotations

import json
import time

import pytest

from bag_helpers import cli
from loopclosure.io import parse_loops

rclpy = pytest.importorskip("rclpy", reason="rclpy (ROS 2) is not installed here: source a ROS 2 installation "
                            "(e.g. /opt/ros/jazzy/setup.bash) to run the ROS 2 node's test")
GUARD_S = 120


def test_ros2_node_publishes_the_loops_of_run(tmp_path):
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image
    from std_msgs.msg import String

    from loopclosure.datasets import open_source
    from loopclosure.sim.bag import write_bag
    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_WORLD
    from loopclosure.sim.sequence import SimConfig, SimSequence
    from loopclosure_ros.ros2 import make_node

    seq = SimSequence(SimConfig(frames=240, seed=1, width=160, height=120, world=DEMO_WORLD, drive=DEMO_DRIVE))
    bag = write_bag(seq, tmp_path / "drive.mcap", color=False, lidar=False)
    source = f"bag:{bag}?image=/camera/image_raw"
    frames = open_source(source)
    cli("run", source, "--out", str(tmp_path / "run"))
    expected = parse_loops((tmp_path / "run" / "loops.txt").read_text())

    rclpy.init()
    try:
        node = make_node([Parameter("image", value="/test/image"), Parameter("fps", value=float(frames.fps))])
        client = rclpy.create_node("loopclosure_test")
        loops, status = [], {}
        queue = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        client.create_subscription(String, "/loopclosure/loops", lambda m: loops.append(json.loads(m.data)), queue)
        client.create_subscription(String, "/loopclosure/status", lambda m: status.update(json.loads(m.data)), latched)
        images = client.create_publisher(Image, "/test/image", queue)
        executor = MultiThreadedExecutor()
        executor.add_node(node)
        executor.add_node(client)
        for k in range(len(frames)):
            frame = frames[k]
            msg = Image(height=frame.image.shape[0], width=frame.image.shape[1], encoding="mono8", step=frame.image.shape[1],
                        data=frame.image.tobytes())
            ns = int(frame.name.replace(".", ""))
            msg.header.stamp.sec, msg.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
            images.publish(msg)
            end = time.monotonic() + GUARD_S
            while status.get("frames", 0) < k + 1 and time.monotonic() < end:
                executor.spin_once(timeout_sec=0.05)
        assert status["frames"] == len(frames)
        end = time.monotonic() + GUARD_S
        while len(loops) < status["loops"] and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        rclpy.shutdown()
    rows = [[] for _ in range(len(frames))]
    for loop in loops:
        rows[loop["query"]] = [loop["match"]]
    assert rows == expected
