"""Write a generated sequence as a ROS bag (``loopclosure sim --bag out.mcap``), for ROS tools and Foxglove.

Topics (frames as ROS names them: ``map`` is the world, z up; ``base_link`` the vehicle, x forward;
``camera`` x right, y down, z forward; ``velodyne`` x forward, z up)::

    /camera/image_raw          sensor_msgs/Image mono8 (CompressedImage PNG on /camera/image_raw/compressed)
    /camera/color/image_raw    sensor_msgs/Image bgr8, with color
    /camera/camera_info        sensor_msgs/CameraInfo
    /velodyne_points           sensor_msgs/PointCloud2 x, y, z, intensity (float32), with lidar
    /ground_truth/odometry     nav_msgs/Odometry of base_link in map
    /tf                        map -> base_link;  /tf_static: base_link -> camera, base_link -> velodyne

Every message of frame i is stamped ``SIM_EPOCH_S + t_i`` (header and bag time alike).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from ..bags.writer import BagWriter
from .sequence import SimSequence

SIM_EPOCH_S = 1_600_000_000  # a plausible wall-clock start: ROS tools treat a zero stamp as unset
IMAGE_TOPIC = "/camera/image_raw"
COMPRESSED_TOPIC = "/camera/image_raw/compressed"
COLOR_TOPIC = "/camera/color/image_raw"
INFO_TOPIC = "/camera/camera_info"
POINTS_TOPIC = "/velodyne_points"
ODOMETRY_TOPIC = "/ground_truth/odometry"


def stamp_ns(seq: SimSequence, i: int) -> int:
    return SIM_EPOCH_S * 1_000_000_000 + int(round(float(seq.trajectory.t[i]) * 1e9))


def write_bag(seq: SimSequence, path: str | Path, color: bool = True, lidar: bool = True, compressed: bool = False,
              on_progress: Callable[[int, int], None] | None = None) -> Path:
    """Write every frame of ``seq`` into the bag ``path`` (format from its name: see ``bags.writer``)."""
    with BagWriter(path) as bag:
        m = bag.messages
        first = stamp_ns(seq, 0)
        bag.write("/tf_static", m.tf([m.transform(first, "base_link", "camera", seq.body_from_camera),
                                      m.transform(first, "base_link", "velodyne", seq.body_from_lidar)]), first)
        K, (w, h) = seq.camera.K, (seq.config.width, seq.config.height)
        for i in range(len(seq)):
            ns = stamp_ns(seq, i)
            im = seq.image(i, color=color)
            if compressed:
                bag.write(COMPRESSED_TOPIC, m.compressed_image(ns, "camera", im.gray, "png"), ns)
            else:
                bag.write(IMAGE_TOPIC, m.image(ns, "camera", im.gray), ns)
            if color:
                bag.write(COLOR_TOPIC, m.image(ns, "camera", im.color), ns)
            bag.write(INFO_TOPIC, m.camera_info(ns, "camera", K, w, h), ns)
            if lidar:
                bag.write(POINTS_TOPIC, m.point_cloud(ns, "velodyne", _stamped(seq.scan(i), seq.fps)), ns)
            body = seq.body_pose(i)
            bag.write(ODOMETRY_TOPIC, m.odometry(ns, "map", "base_link", body), ns)
            bag.write("/tf", m.tf([m.transform(ns, "map", "base_link", body)]), ns)
            if on_progress:
                on_progress(i + 1, len(seq))
    return Path(path)


def _stamped(scan, fps: float) -> np.ndarray:
    """A scan's points with each one's time since its revolution began (seconds), where it was
    taken over one (a revolution per frame)."""
    if scan.times is None:
        return scan.points
    return np.column_stack([scan.points, (scan.times / fps).astype(np.float32)])
