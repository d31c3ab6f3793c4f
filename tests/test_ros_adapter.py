"""The nodes' adapter without ROS: fed a bag's messages in order, it reports ``run``'s loops, and in
SLAM mode the pipeline's trajectory."""

from __future__ import annotations

import json

import numpy as np
import pytest

from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_WORLD
from loopclosure.sim.lidar import Lidar
from loopclosure.sim.sequence import SimConfig, SimSequence
from loopclosure_ros.node import LoopNode, NodeSettings
from loopclosure_ros.online import OnlineLoops, covariance_from_information, pose_fields


def test_online_loops_are_the_runners(tmp_path):
    from loopclosure.datasets import open_source
    from loopclosure.runner import run
    from loopclosure.sim.bag import write_bag

    seq = SimSequence(SimConfig(frames=240, seed=1, width=160, height=120, world=DEMO_WORLD, drive=DEMO_DRIVE))
    bag = write_bag(seq, tmp_path / "drive.mcap", color=False, lidar=False)
    frames = open_source(f"bag:{bag}?image=/camera/image_raw&info=/camera/camera_info")
    expected = run(frames).loops()
    online = OnlineLoops(fps=frames.fps)
    events = {}
    for k in range(len(frames)):
        frame = frames[k]
        event = online.add_image(frame.timestamp, frame.image, frame.camera)
        if event is not None:
            events[k] = event
    assert [[events[k].match] if k in events else [] for k in range(len(frames))] == expected
    assert len(events) > 10
    posed = [e for e in events.values() if e.pose is not None]
    assert posed, "with the camera's K, loops come with a relative pose"
    for event in posed:
        R = event.pose[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert abs(np.linalg.norm(event.pose[:3, 3]) - 1.0) < 1e-9 and not event.metric  # a direction only
        assert event.covariance.shape == (6, 6) and event.covariance[0, 0] > 1e5 > event.covariance[3, 3]
        assert json.loads(event.to_json())["match_stamp"] == frames[event.match].timestamp


def test_covariance_orders_translation_first():
    info = np.diag([1.0, 2.0, 4.0, 10.0, 20.0, 40.0])  # GTSAM: rotation, then translation
    np.testing.assert_allclose(np.diag(covariance_from_information(info)), [0.1, 0.05, 0.025, 1.0, 0.5, 0.25])


def test_slam_mode_needs_the_camera_and_the_extrinsics():
    with pytest.raises(ValueError, match="camera_from_lidar"):
        LoopNode(NodeSettings(points="/velodyne_points", info="/camera/camera_info"), print, print)


def test_node_fed_a_bag_in_slam_mode_follows_the_pipeline(tmp_path):
    """Messages in bag order, as rosbag play sends them: the path is the pipeline's iSAM2 estimate."""
    from rosbags.highlevel import AnyReader

    from loopclosure_slam.bag import BagSensors
    from loopclosure_slam.pipeline import SlamParams, run_sequence
    from loopclosure.sim.bag import write_bag

    seq = SimSequence(SimConfig(frames=30, seed=1, width=160, height=120, world=DEMO_WORLD, drive=DEMO_DRIVE,
                                lidar=Lidar(model="uniform", beams=32, azimuths=512)))
    bag = write_bag(seq, tmp_path / "drive.bag", color=False)
    (x, y, z), q = pose_fields(seq.camera_from_lidar)
    settings = NodeSettings(image="/camera/image_raw", info="/camera/camera_info", points="/velodyne_points",
                            camera_from_lidar=" ".join(map(str, [x, y, z, *q])))
    published = []
    node = LoopNode(settings, lambda e: None, lambda s: None, lambda stamps, poses, seg: published.append(poses))
    handlers = {settings.image: node.on_image, settings.info: node.on_info, settings.points: node.on_points}
    with AnyReader([bag]) as reader:
        connections = [c for c in reader.connections if c.topic in handlers]
        for c, _, raw in reader.messages(connections=connections):
            handlers[c.topic](reader.deserialize(raw, c.msgtype))
    assert node.frames == 30 and published
    sensors = BagSensors(bag, image="/camera/image_raw", points="/velodyne_points", info="/camera/camera_info")
    result = run_sequence(sensors, tmp_path / "slam", SlamParams(batch="none"))
    np.testing.assert_allclose(published[-1], result.optimized, atol=1e-6)


def test_slam_mode_takes_the_hosts_odometry(tmp_path):
    """With an odometry topic, the keyframes are placed where it says (here the drive's true LiDAR poses)."""
    from rosbags.typesys import Stores, get_typestore

    from loopclosure.bags.encode import Messages
    from loopclosure.sim.bag import stamp_ns

    seq = SimSequence(SimConfig(frames=25, seed=1, width=96, height=72, world=DEMO_WORLD, drive=DEMO_DRIVE,
                                lidar=Lidar(model="uniform", beams=16, azimuths=256)))
    m = Messages(get_typestore(Stores.ROS2_JAZZY), ros1=False)
    (x, y, z), q = pose_fields(seq.camera_from_lidar)
    settings = NodeSettings(image="/cam", info="/info", points="/points", odometry="/odom",
                            camera_from_lidar=" ".join(map(str, [x, y, z, *q])))
    published = []
    node = LoopNode(settings, lambda e: None, lambda s: None, lambda stamps, poses, seg: published.append((stamps, poses)))
    first = np.linalg.inv(seq.lidar_pose(0))
    for i in range(len(seq)):
        ns = stamp_ns(seq, i)
        node.on_image(m.image(ns, "camera", seq.image(i).gray))
        node.on_info(m.camera_info(ns, "camera", seq.camera.K, 96, 72))
        node.on_odometry(m.odometry(ns, "odom", "velodyne", first @ seq.lidar_pose(i)))
        node.on_points(m.point_cloud(ns, "velodyne", seq.scan(i).points))
    stamps, poses = published[-1]
    assert node.frames == 25 and len(poses) > 3
    camera_first = np.linalg.inv(seq.camera_pose(0))
    frames = [int(np.argmin(np.abs(seq.trajectory.t + 1_600_000_000 - t))) for t in stamps]
    truth = np.stack([camera_first @ seq.camera_pose(f) for f in frames])
    np.testing.assert_allclose(poses, truth, atol=1e-6)
    with pytest.raises(ValueError, match="odometry is used with points"):
        LoopNode(NodeSettings(odometry="/odom"), print, print)
