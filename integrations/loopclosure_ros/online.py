"""What a live node does with each message, without ROS: frames in, verified loops and the path out.

``OnlineLoops`` runs the detector exactly as ``loopclosure run`` does on a bag (header stamps as
timestamps, CameraInfo's K as the camera), so a node fed a bag reports ``run``'s loops. With the
camera's K, each loop also gets the relative pose from the essential matrix: rotation and the
translation's direction (its scale is unknown: ``metric`` is false and the translation variance huge).

``OnlineSlam`` runs the SLAM pipeline (``loopclosure_slam.pipeline.SlamState``) on point clouds as
they arrive, each with the camera image nearest in time (and the host's odometry pose where it has
one, instead of KISS-ICP's): loops are metric (ICP), and the optimised path is the iSAM2 estimate.
"""

from __future__ import annotations

import json
from collections import deque
from dataclasses import dataclass

import numpy as np

# variance of a translation whose scale is unknown: rotation-only constraints (m^2)
UNKNOWN_TRANSLATION_VARIANCE = 1e6


@dataclass
class LoopEvent:
    """One verified loop: frame ``query`` (at ``query_stamp``) closes a loop with the earlier ``match``."""

    query: int
    match: int
    query_stamp: float
    match_stamp: float
    inliers: int
    score: float
    pose: np.ndarray | None = None  # 4x4: the query's pose in the match's frame
    covariance: np.ndarray | None = None  # 6x6, (x, y, z, roll, pitch, yaw) as ROS orders it
    metric: bool = False  # False: the translation is a unit direction

    def as_dict(self) -> dict:
        return {"query": self.query, "match": self.match, "query_stamp": self.query_stamp,
                "match_stamp": self.match_stamp, "inliers": self.inliers, "score": round(float(self.score), 6),
                "metric": self.metric,
                "pose": None if self.pose is None else np.round(self.pose, 9).tolist(),
                "covariance": None if self.covariance is None else np.asarray(self.covariance).ravel().tolist()}

    def to_json(self) -> str:
        return json.dumps(self.as_dict())


def covariance_from_information(information: np.ndarray) -> np.ndarray:
    """A 6x6 covariance from an information matrix whose zero directions (an unknown scale) get
    ``UNKNOWN_TRANSLATION_VARIANCE``; the information is in (rotation, translation) order as GTSAM's,
    the covariance in ROS's (translation, rotation)."""
    info = np.asarray(information, dtype=np.float64)
    unknown = np.diag(info) <= 0
    info = info.copy()
    info[unknown, :] = 0.0
    info[:, unknown] = 0.0
    info[unknown, unknown] = 1.0 / UNKNOWN_TRANSLATION_VARIANCE
    cov = np.linalg.inv(info)
    order = [3, 4, 5, 0, 1, 2]
    return cov[np.ix_(order, order)]


class OnlineLoops:
    """The detector on a live image stream."""

    def __init__(self, config=None, fps: float | None = None) -> None:
        from loopclosure.detector import LoopDetector

        self.detector = LoopDetector(config, fps=fps)
        self.stamps: list[float] = []
        self.cameras: list[np.ndarray | None] = []

    @property
    def frames(self) -> int:
        return len(self.stamps)

    def add_image(self, stamp: float, image: np.ndarray, camera: np.ndarray | None = None,
                  name: str = "") -> LoopEvent | None:
        from loopclosure.types import Frame

        index = len(self.stamps)
        self.stamps.append(float(stamp))
        self.cameras.append(camera)
        result = self.detector.process(Frame(index=index, image=image, name=name, timestamp=float(stamp),
                                             camera=camera))
        if result.loop is None:
            return None
        loop = result.loop
        event = LoopEvent(index, loop.match, float(stamp), self.stamps[loop.match], loop.inliers, loop.score)
        if camera is not None:
            self._relative_pose(event, loop, camera)
        return event

    def _relative_pose(self, event: LoopEvent, loop, K: np.ndarray) -> None:
        from loopclosure_slam.api import CAMERA_ONLY_SIGMA_ROTATION_RAD
        from loopclosure_slam.epipolar import camera_motion

        motion = camera_motion(loop.query_points, loop.match_points, K, seed=loop.match * 1_000_003 + loop.query)
        if motion is None:
            return
        event.pose = motion.as_pose(scale=1.0)
        info = np.zeros((6, 6))
        info[:3, :3] = np.eye(3) / CAMERA_ONLY_SIGMA_ROTATION_RAD**2
        event.covariance = covariance_from_information(info)


class OnlineSlam:
    """The SLAM pipeline on a live LiDAR stream, each scan with the camera image nearest in time."""

    def __init__(self, K: np.ndarray, T_cam_lidar: np.ndarray, config=None, params=None,
                 image_buffer: int = 30) -> None:
        from loopclosure.config import Config
        from loopclosure_slam.pipeline import SlamParams, SlamState

        self.state = SlamState(K, T_cam_lidar, params or SlamParams(), config or Config())
        self.images: deque[tuple[float, np.ndarray]] = deque(maxlen=image_buffer)
        self.scan_stamps: list[float] = []

    def add_image(self, stamp: float, image: np.ndarray) -> None:
        self.images.append((float(stamp), image))

    def nearest_image(self, stamp: float) -> np.ndarray | None:
        if not self.images:
            return None
        return min(self.images, key=lambda item: abs(item[0] - stamp))[1]

    def add_scan(self, stamp: float, points: np.ndarray, pose: np.ndarray | None = None,
                 skewed: bool = False) -> LoopEvent | None:
        """One scan (N x 3 or more, sensor frame), with the sensor's pose where the host's odometry gives
        it (else KISS-ICP's); ``skewed``: a raw revolution, to deskew. None until an image has
        arrived, or without a loop."""
        image = self.nearest_image(stamp)
        if image is None:
            return None
        f = len(self.scan_stamps)
        self.scan_stamps.append(float(stamp))
        result = self.state.step(f, np.asarray(points, dtype=np.float64)[:, :3], lambda: image, pose, skewed)
        if result is None or result.constraint is None:
            return None
        c = result.constraint
        frames = self.state.keyframe_frames
        return LoopEvent(frames[c.j], frames[c.i], self.scan_stamps[frames[c.j]], self.scan_stamps[frames[c.i]],
                         c.inliers, c.score, pose=c.T_i_j,
                         covariance=covariance_from_information(c.information), metric=c.metric)

    def path(self) -> tuple[list[float], np.ndarray]:
        """The keyframes' stamps and optimised camera poses (first camera's frame)."""
        stamps = [self.scan_stamps[f] for f in self.state.keyframe_frames]
        return stamps, self.state.camera_trajectory()

    def loop_segments(self, poses: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(poses[c.i][:3, 3], poses[c.j][:3, 3]) for c in self.state.closer.constraints]


def transform_from_text(text: str) -> np.ndarray:
    """``"x y z qx qy qz qw"`` (a pose, as tf prints it) as a 4x4 matrix; a ``ValueError`` naming the text otherwise."""
    from scipy.spatial.transform import Rotation

    try:
        values = [float(v) for v in str(text).replace(",", " ").split()]
    except ValueError:
        values = []
    if len(values) != 7:
        raise ValueError(f"{text!r} is not 'x y z qx qy qz qw'")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(values[3:]).as_matrix()
    T[:3, 3] = values[:3]
    return T


def pose_fields(T: np.ndarray) -> tuple[list[float], list[float]]:
    """Position (x, y, z) and orientation quaternion (x, y, z, w) of a 4x4 pose, for a geometry_msgs/Pose."""
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].tolist(), Rotation.from_matrix(T[:3, :3]).as_quat().tolist()


def status_json(frames: int, loops: int, stamp: float | None) -> str:
    return json.dumps({"frames": frames, "loops": loops, "last_stamp": stamp})
