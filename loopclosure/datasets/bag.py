"""ROS 1 and ROS 2 bags: ``bag:PATH?image=/camera/image_raw[&info=/camera/camera_info][&every=K]
[&start=S][&duration=D][&gt=/ground_truth/odometry]``.

PATH is a ROS 1 ``.bag``, a ROS 2 bag folder, or one ``.db3`` or ``.mcap`` file. Frames are the
``sensor_msgs/Image`` or ``CompressedImage`` messages of ``image``, streamed one at a time; their
timestamps are the header stamps, and ``info`` (a ``sensor_msgs/CameraInfo`` topic) gives the
intrinsics. ``start`` and ``duration`` (seconds from the bag's first message) and ``every`` pick a part.
``gt`` names a ``nav_msgs/Odometry`` topic of the vehicle (x forward): ``ground_truth()`` derives the
loops from its poses, each frame taking the pose nearest to it in bag time.
"""

from __future__ import annotations

from pathlib import Path

from ..bags import decode
from ..bags.frames import frame_rate, nearest, select
from ..bags.reader import BagReader
from ..errors import InputError
from ..types import Frame

ODOMETRY_TYPES = ("nav_msgs/msg/Odometry",)


class BagSource:
    def __init__(self, path: str | Path, image: str | None = None, info: str | None = None, every: int = 1,
                 start: float | None = None, duration: float | None = None, fps: float | None = None,
                 gt: str | None = None) -> None:
        self.bag = BagReader(path)
        self.path = self.bag.path
        if not image:
            raise InputError(f"bag:{self.path}: name the camera topic, bag:{self.path}?image=/TOPIC; the bag "
                             f"has: {self.bag.describe_topics()}")
        self.topic = image
        self.frames = select(self.bag, image, decode.IMAGE_TYPES, "image", every, start, duration, times=True)
        self.bag.warn_if_cut_short(f"{self.frames.count} frames of {image}")
        self.camera = None
        if info:
            message = self.bag.first(self.bag.connections(info, decode.INFO_TYPES, "info"))
            self.camera = None if message is None else decode.camera_matrix(message)
            if self.camera is None:
                raise InputError(f"{self.path}: {info} has no calibrated camera (K is empty)")
        self.gt_topic = gt
        if gt:
            self.bag.connections(gt, ODOMETRY_TYPES, "gt")  # a missing or mistyped topic is said now
        self.name = self.path.stem
        self.fps = fps if fps is not None else frame_rate(self.frames.times_ns)

    def __len__(self) -> int:
        return self.frames.count

    def __getitem__(self, i: int) -> Frame:
        k = i * self.frames.every
        log_ns, msg = self.frames.message(i)
        stamp_ns = decode.stamp_nanoseconds(msg) or log_ns  # a zero stamp is unset: the bag time stands in
        stamp = stamp_ns // 1_000_000_000 + (stamp_ns % 1_000_000_000) * 1e-9
        where = f"{self.path}: {self.topic} message {k} (bag time {(log_ns - self.bag.start_ns) * 1e-9:.3f} s)"
        return Frame(index=i, image=decode.image(msg, where), name=f"{stamp_ns // 1_000_000_000}.{stamp_ns % 1_000_000_000:09d}", timestamp=stamp,
                     camera=self.camera)

    def position(self, i: int) -> str:
        """Where in the bag frame ``i`` is, for a progress line."""
        return f"bag time {(int(self.frames.times_ns[i]) - self.bag.start_ns) * 1e-9:.1f} s"

    def ground_truth(self, distance: float = 5.0, angle: float | None = None, exclude: int = 100):
        """Loops from the ``gt`` odometry: frames closer than ``distance`` m, headings (the odometry
        frame's x axis) within ``angle`` degrees, more than ``exclude`` frames apart."""
        import numpy as np
        from scipy.spatial.transform import Rotation

        from ..bags.reader import TopicStream
        from ..groundtruth.poses import ground_truth_from_poses

        if not self.gt_topic:
            raise InputError(f"bag:{self.path}: no ground truth: give &gt=/TOPIC (nav_msgs/Odometry)")
        stream = TopicStream(self.bag, self.bag.connections(self.gt_topic, ODOMETRY_TYPES, "gt"), self.gt_topic)
        times, positions, quaternions = [], [], []
        for k in range(self.bag.count(stream.connections)):
            t, msg = stream.get(k)
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            times.append(t)
            positions.append((p.x, p.y, p.z))
            quaternions.append((q.x, q.y, q.z, q.w))
        if not times:
            raise InputError(f"{self.path}: no messages on {self.gt_topic} (gt=)")
        rows = nearest(np.asarray(times, dtype=np.int64), self.frames.times_ns)
        forward = Rotation.from_quat(np.asarray(quaternions)[rows]).apply([1.0, 0.0, 0.0])
        return ground_truth_from_poses(np.asarray(positions)[rows], forward, distance, angle, exclude,
                                       source=f"{self.path} {self.gt_topic}")
