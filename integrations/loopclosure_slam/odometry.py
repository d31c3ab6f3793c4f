"""LiDAR odometry with KISS-ICP used as a library, and keyframe selection by motion."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from kiss_icp.config import load_config
from kiss_icp.kiss_icp import KissICP

from .geometry import orthonormalize, relative, rotation_angle_deg

# A skewed scan is deskewed with the mean of the last this many frame motions (see LidarOdometry).
DESKEW_MOTIONS = 4


@dataclass(frozen=True)
class KeyframePolicy:
    """A frame becomes a keyframe once the sensor moved or turned this much since the last one."""

    distance_m: float = 2.0
    rotation_deg: float = 10.0


@dataclass
class Keyframe:
    """One keyframe: its camera image, its scan (in the sensor frame) and its odometry pose."""

    id: int  # keyframe number, 0..K-1: the pose graph key X(id)
    frame: int  # the sequence's frame index
    image: np.ndarray | None
    scan: np.ndarray | None  # N x 3, sensor frame (deskewed by KISS-ICP)
    pose: np.ndarray  # 4x4 odometry pose of the sensor in the odometry world frame
    timestamp: float | None = None


def kiss_config(max_range: float = 100.0, min_range: float = 0.0, deskew: bool = False,
                voxel_size: float | None = None):
    """A KISS-ICP configuration through its own loader (voxel size from the range as KISS-ICP does)."""
    config = load_config(None)
    config.data.max_range = max_range
    config.data.min_range = min_range
    config.data.deskew = deskew
    config.mapping.voxel_size = voxel_size if voxel_size is not None else max_range / 100.0
    config.registration.max_num_threads = 1
    return config


def azimuth_times(points: np.ndarray) -> np.ndarray:
    """Each point's time within its revolution, 0 to 1, from its azimuth: a head spinning clockwise
    from straight behind, the convention KISS-ICP applies to raw Velodyne scans (kitti_raw)."""
    return 0.5 * (1.0 - np.arctan2(points[:, 1], points[:, 0]) / np.pi)


def mean_motion(*motions: np.ndarray) -> np.ndarray:
    """The constant motion whose twist is the mean of the frame motions' twists."""
    import gtsam

    xi = np.mean([np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(orthonormalize(m)))) for m in motions], axis=0)
    return gtsam.Pose3.Expmap(xi).matrix()


class LidarOdometry:
    """KISS-ICP frame-to-map odometry; ``step`` returns the pose of each new scan.

    One step is KISS-ICP's ``register_frame`` (its preprocessor, voxelisation, adaptive threshold,
    registration and local map) with one change: a skewed scan is deskewed with the mean of the
    last two frame motions instead of the last one alone. Deskewing with the last motion feeds
    each registration's error into the next scan's motion compensation, and through turns at
    5-10 Hz that loop rings: on the generated drives the frame-to-frame error oscillated with a
    period of about six frames and reached a metre per frame. The mean damps it (see
    docs/slam.md); the registration still starts from KISS-ICP's constant-velocity guess.
    """

    def __init__(self, config=None) -> None:
        self.config = config or kiss_config()
        self._icp = KissICP(self.config)
        self._motions = deque([np.eye(4)], maxlen=DESKEW_MOTIONS)  # the last frames' motions
        self._last: tuple | None = None  # the last scan: its points, point times and preprocessed frame

    def step(self, points: np.ndarray, timestamps: np.ndarray | None = None) -> np.ndarray:
        """Register one scan (N x 3, sensor frame); return its 4x4 pose.

        With deskewing on and no ``timestamps``, each point's time comes from its azimuth. KISS-ICP
        deskews a scan with the motion predicted from the frames before it; ``deskewed_scan``
        gives it deskewed with the motion then estimated over its own revolution."""
        points = np.ascontiguousarray(points, dtype=np.float64)
        if timestamps is not None:
            stamps = np.asarray(timestamps, np.float64)
        elif self.config.data.deskew:
            stamps = azimuth_times(points)
        else:
            stamps = np.zeros(len(points))
        icp = self._icp
        frame = icp.preprocessor.preprocess(points, stamps, mean_motion(*self._motions))
        source, frame_downsample = icp.voxelize(frame)
        sigma = icp.adaptive_threshold.get_threshold()
        initial_guess = icp.last_pose @ icp.last_delta
        new_pose = icp.registration.align_points_to_map(points=source, voxel_map=icp.local_map,
                                                        initial_guess=initial_guess,
                                                        max_correspondance_distance=3 * sigma, kernel=sigma)
        icp.adaptive_threshold.update_model_deviation(np.linalg.inv(initial_guess) @ new_pose)
        icp.local_map.update(frame_downsample, new_pose)
        icp.last_delta = np.linalg.inv(icp.last_pose) @ new_pose
        self._motions.append(icp.last_delta)
        icp.last_pose = new_pose
        self._last = (points, stamps, frame)
        return icp.last_pose.copy()

    def deskewed_scan(self) -> np.ndarray:
        """The last scan in its sensor frame, deskewed with the motion estimated over its revolution
        (what loop registration gets; the difference to the registered scan is one frame's
        acceleration). Computed on request: only keyframes need it."""
        points, stamps, frame = self._last
        if not self.config.data.deskew:
            return np.asarray(frame)
        return np.asarray(self._icp.preprocessor.preprocess(points, stamps, self._icp.last_delta))


class KeyframeSelector:
    """Decides which odometry poses become keyframes (the first always does)."""

    def __init__(self, policy: KeyframePolicy | None = None) -> None:
        self.policy = policy or KeyframePolicy()
        self._last: np.ndarray | None = None

    def accept(self, pose: np.ndarray) -> bool:
        if self._last is None:
            self._last = pose
            return True
        motion = relative(self._last, pose)
        if (np.linalg.norm(motion[:3, 3]) >= self.policy.distance_m
                or rotation_angle_deg(motion[:3, :3]) >= self.policy.rotation_deg):
            self._last = pose
            return True
        return False
