"""Bags written by the project: ``sim --bag`` (read back with rosbags), ``slam bag:...`` against the KITTI
layout of the same drive, and ``slam --bag``."""

from __future__ import annotations

import numpy as np
import pytest

from bag_helpers import cli
from loopclosure.sim.lidar import Lidar
from loopclosure.sim.sequence import SimConfig, SimSequence
from loopclosure.sim.world import WorldParams

SMALL = WorldParams(blocks_x=2, blocks_y=2, block_min=30.0, block_max=40.0)
SPARSE = Lidar(model="uniform", beams=16, azimuths=256)


def messages(path, topic):
    from rosbags.highlevel import AnyReader

    with AnyReader([path]) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        return [(t, reader.deserialize(raw, c.msgtype)) for c, t, raw in reader.messages(connections=connections)]


@pytest.mark.parametrize("name", ["sim.bag", "sim.mcap", "sim.db3"])
def test_sim_bag_holds_the_drive(tmp_path, name):
    from loopclosure.bags import decode
    from loopclosure.sim.bag import write_bag

    seq = SimSequence(SimConfig(frames=6, seed=4, width=48, height=32, world=SMALL, lidar=SPARSE))
    path = write_bag(seq, tmp_path / name, color=True, compressed=name == "sim.db3")
    assert path.exists() and not list(tmp_path.glob(".*partial*"))
    image_topic = "/camera/image_raw/compressed" if name == "sim.db3" else "/camera/image_raw"
    images = messages(path, image_topic)
    assert len(images) == 6
    t, image = images[3]
    np.testing.assert_array_equal(decode.image(image, "image"), seq.image(3).gray)
    assert decode.stamp_nanoseconds(image) == t and image.header.frame_id == "camera"
    np.testing.assert_array_equal(decode.image(messages(path, "/camera/color/image_raw")[3][1], "colour"),
                                  seq.image(3, color=True).color)
    cloud = messages(path, "/velodyne_points")[3][1]
    np.testing.assert_array_equal(decode.point_cloud(cloud, "cloud"), seq.scan(3).points.astype(np.float64))
    np.testing.assert_allclose(decode.camera_matrix(messages(path, "/camera/camera_info")[0][1]), seq.camera.K)
    odometry = messages(path, "/ground_truth/odometry")[3][1]
    p = odometry.pose.pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], seq.body_pose(3)[:3, 3])
    static = messages(path, "/tf_static")[0][1]
    assert {(t.header.frame_id, t.child_frame_id) for t in static.transforms} == {
        ("base_link", "camera"), ("base_link", "velodyne")}
    assert len(messages(path, "/tf")) == 6


def test_sim_command_writes_a_bag(tmp_path):
    out = tmp_path / "drive.mcap"
    cli("sim", "--bag", str(out), "--frames", "3", "--size", "32x24", "--no-color", "--no-lidar")
    from loopclosure.bags.reader import BagReader

    with BagReader(out) as bag:
        topics = bag.topics()
    assert topics["/camera/image_raw"] == "sensor_msgs/msg/Image" and "/velodyne_points" not in topics


@pytest.fixture(scope="module")
def drive_kitti_and_bag(tmp_path_factory):
    """A short drive written twice by ``loopclosure sim``: the KITTI layout and a ROS 1 bag."""
    from loopclosure.sim.bag import write_bag
    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_WORLD
    from loopclosure.sim.writer import write_sequence

    seq = SimSequence(SimConfig(frames=40, seed=1, width=160, height=120, world=DEMO_WORLD, drive=DEMO_DRIVE))
    root = tmp_path_factory.mktemp("slam_drive")
    write_sequence(seq, root / "kitti", color=False)
    write_bag(seq, root / "drive.bag", color=False)
    return root


def test_slam_on_a_bag_gives_the_trajectory_of_the_kitti_layout(drive_kitti_and_bag, tmp_path):
    root = drive_kitti_and_bag
    cli("slam", str(root / "kitti"), "--out", str(tmp_path / "kitti"))
    spec = (f"bag:{root / 'drive.bag'}?image=/camera/image_raw&points=/velodyne_points&info=/camera/camera_info"
            "&gt=/ground_truth/odometry")
    cli("slam", spec, "--out", str(tmp_path / "bag"), "--bag", str(tmp_path / "result.mcap"))
    kitti = np.loadtxt(tmp_path / "kitti" / "optimized.kitti.txt")
    bag = np.loadtxt(tmp_path / "bag" / "optimized.kitti.txt")
    assert kitti.shape == bag.shape and len(kitti) > 5
    np.testing.assert_allclose(bag, kitti, atol=1e-6)
    np.testing.assert_allclose(np.loadtxt(tmp_path / "bag" / "ground_truth.kitti.txt"),
                               np.loadtxt(tmp_path / "kitti" / "ground_truth.kitti.txt"), atol=1e-9)
    path = messages(tmp_path / "result.mcap", "/slam/path")[0][1]
    assert len(path.poses) == len(bag)
    p = path.poses[-1].pose.position
    np.testing.assert_allclose([p.x, p.y, p.z], bag[-1][[3, 7, 11]], atol=1e-9)
    markers = messages(tmp_path / "result.mcap", "/slam/loops")[0][1].markers
    import json

    accepted = [d for d in map(json.loads, (tmp_path / "bag" / "loops.jsonl").read_text().splitlines())
                if d["status"] == "accepted"]
    assert len(markers[0].points) == 2 * len(accepted)


def test_slam_bag_errors_name_what_is_missing(drive_kitti_and_bag, tmp_path):
    from loopclosure.errors import InputError
    from loopclosure_slam.sources import open_sensors

    bag = drive_kitti_and_bag / "drive.bag"
    with pytest.raises(InputError, match="give the camera and LiDAR topics"):
        open_sensors(f"bag:{bag}?image=/camera/image_raw")
    with pytest.raises(InputError, match="intrinsics are needed"):
        open_sensors(f"bag:{bag}?image=/camera/image_raw&points=/velodyne_points")
    with pytest.raises(InputError, match="carries sensor_msgs/msg/Image, not sensor_msgs/msg/PointCloud2"):
        open_sensors(f"bag:{bag}?image=/camera/image_raw&points=/camera/image_raw")
    with pytest.raises(InputError, match="unexpected keyword argument 'lidar'"):
        open_sensors(f"bag:{bag}?image=/camera/image_raw&lidar=/velodyne_points")
