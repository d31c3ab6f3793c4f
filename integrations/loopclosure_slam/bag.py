"""A ROS bag as the pipeline's sensor sequence: ``bag:PATH?image=/cam&points=/lidar&info=/cam_info``.

The point clouds drive the frames (every scan goes through the odometry); each scan's image is the
``image`` message nearest to it in bag time. ``info`` (``sensor_msgs/CameraInfo``) gives the intrinsics;
the camera-from-LiDAR transform comes from ``/tf_static`` (between the image's and the cloud's header
frames) or, with ``calib=calib.txt``, from a KITTI calibration file (``Tr``). ``gt`` names an optional
``nav_msgs/Odometry`` ground-truth topic of a frame that ``/tf_static`` links to the camera; ``every``,
``start`` and ``duration`` pick scans as ``bag:`` does for images.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from loopclosure.bags import decode
from loopclosure.bags.frames import nearest, select
from loopclosure.bags.reader import BagReader, TopicStream
from loopclosure.errors import InputError

from .geometry import invert, orthonormalize

TF_STATIC = "/tf_static"
TF_TYPES = ("tf2_msgs/msg/TFMessage",)
ODOMETRY_TYPES = ("nav_msgs/msg/Odometry",)


class BagSensors:
    def __init__(self, path: str | Path, image: str | None = None, points: str | None = None,
                 info: str | None = None, gt: str | None = None, calib: str | None = None, every: int = 1,
                 start: float | None = None, duration: float | None = None) -> None:
        self.bag = BagReader(path)
        self.root = self.bag.path
        self.name = self.root.stem
        if not image or not points:
            raise InputError(f"slam bag:{self.root}: give the camera and LiDAR topics, "
                             f"bag:{self.root}?image=/TOPIC&points=/TOPIC&info=/TOPIC; the bag has: "
                             f"{self.bag.describe_topics()}")
        self.scans = select(self.bag, points, decode.CLOUD_TYPES, "points", every, start, duration, times=True)
        self.images = select(self.bag, image, decode.IMAGE_TYPES, "image", times=True)
        self.bag.warn_if_cut_short(f"{self.scans.count} scans of {points}")
        self.image_topic, self.points_topic = image, points
        self._pairs = nearest(self.images.times_ns, self.scans.times_ns)
        self.times = self.scans.times_ns * 1e-9
        # clouds that stamp their points are raw revolutions (drivers that deskew drop the stamps);
        # the pipeline then deskews them with times from each point's azimuth
        self.skewed_scans = decode.has_point_times(self.scans.message(0)[1])
        self.K = self._intrinsics(info)
        image_frame = self.images.message(0)[1].header.frame_id
        cloud_frame = self.scans.message(0)[1].header.frame_id
        self.frames = (image_frame, cloud_frame)
        static = self._static_transforms()
        if calib:
            self.T_cam_velo = kitti_lidar_to_camera(Path(calib))
        else:
            self.T_cam_velo = _chain(static, image_frame, cloud_frame, self.root, "calib=calib.txt")
        self.gt_poses = None if not gt else self._ground_truth(gt, static, image_frame)

    def __len__(self) -> int:
        return self.scans.count

    def image(self, i: int) -> np.ndarray:
        k = int(self._pairs[i])
        t, msg = self.images.message(k)
        return decode.image(msg, f"{self.root}: {self.image_topic} message {k * self.images.every}")

    def scan(self, i: int) -> np.ndarray:
        t, msg = self.scans.message(i)
        return decode.point_cloud(msg, f"{self.root}: {self.points_topic} message {i * self.scans.every}")[:, :3]

    def position(self, i: int) -> str:
        return f"bag time {(int(self.scans.times_ns[i]) - self.bag.start_ns) * 1e-9:.1f} s"

    def _intrinsics(self, info: str | None) -> np.ndarray:
        if not info:
            raise InputError(f"slam bag:{self.root}: the camera intrinsics are needed: give &info=/TOPIC "
                             "(sensor_msgs/CameraInfo)")
        message = self.bag.first(self.bag.connections(info, decode.INFO_TYPES, "info"))
        K = None if message is None else decode.camera_matrix(message)
        if K is None:
            raise InputError(f"{self.root}: {info} has no calibrated camera (K is empty)")
        return K

    def _static_transforms(self) -> dict[tuple[str, str], np.ndarray]:
        """Every (parent, child) transform of /tf_static: the child's pose in the parent's frame."""
        if TF_STATIC not in self.bag.topics():
            return {}
        found = {}
        stream = TopicStream(self.bag, self.bag.connections(TF_STATIC, TF_TYPES, "tf_static"), TF_STATIC)
        k = 0
        while True:
            try:
                _, msg = stream.get(k)
            except IndexError:
                return found
            for t in msg.transforms:
                found[(t.header.frame_id.lstrip("/"), t.child_frame_id.lstrip("/"))] = transform_matrix(t.transform)
            k += 1

    def _ground_truth(self, topic: str, static, camera_frame: str) -> np.ndarray:
        """Camera poses at each scan, in the first one's frame, from an odometry topic (nearest in bag time)."""
        stream = TopicStream(self.bag, self.bag.connections(topic, ODOMETRY_TYPES, "gt"), topic)
        times, poses, child = [], [], None
        k = 0
        while True:
            try:
                t, msg = stream.get(k)
            except IndexError:
                break
            times.append(t)
            poses.append(pose_matrix(msg.pose.pose))
            child = msg.child_frame_id.lstrip("/")
            k += 1
        if not poses:
            raise InputError(f"{self.root}: no messages on {topic} (gt=)")
        T_child_cam = _chain(static, child, camera_frame, self.root, "gt= needs them linked")
        rows = nearest(np.asarray(times, dtype=np.int64), self.scans.times_ns)
        cams = np.stack([poses[r] @ T_child_cam for r in rows])
        return np.stack([invert(cams[0]) @ T for T in cams])


def transform_matrix(t) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w]).as_matrix()
    T[:3, 3] = [t.translation.x, t.translation.y, t.translation.z]
    return T


def pose_matrix(p) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]).as_matrix()
    T[:3, 3] = [p.position.x, p.position.y, p.position.z]
    return T


def _chain(static: dict, target: str, source: str, root: Path, alternative: str) -> np.ndarray:
    """``T_target_source`` (source coordinates -> target coordinates) through the /tf_static tree."""
    target, source = target.lstrip("/"), source.lstrip("/")
    if target == source:
        return np.eye(4)
    edges: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (parent, child), T in static.items():  # T: child -> parent coordinates
        edges.setdefault(child, []).append((parent, T))
        edges.setdefault(parent, []).append((child, invert(T)))
    reached = {source: np.eye(4)}  # frame -> T_frame_source
    queue = [source]
    while queue:
        frame = queue.pop(0)
        for other, T in edges.get(frame, []):
            if other not in reached:
                reached[other] = T @ reached[frame]
                queue.append(other)
    if target not in reached:
        known = sorted({f for pair in static for f in pair})
        raise InputError(f"{root}: /tf_static does not link frame {source!r} to {target!r} (its frames: "
                         f"{', '.join(known) or 'none'}); {alternative}")
    return orthonormalize(reached[target])


def kitti_lidar_to_camera(path: Path) -> np.ndarray:
    """``Tr`` of a KITTI calib.txt as a 4x4 LiDAR-to-camera transform."""
    from .kitti import read_calib

    calib = read_calib(path)
    if "Tr" not in calib:
        raise InputError(f"{path}: key Tr missing")
    return orthonormalize(np.vstack([calib["Tr"], [0, 0, 0, 1]]))
