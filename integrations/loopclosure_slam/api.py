"""The object a host SLAM system calls: keyframes in, verified loop constraints out.

The host keeps its own odometry and back end. Each keyframe goes through the HTMap detector;
a verified visual loop (i, j) is turned into a relative pose:

* with scans for both keyframes: the metric pose of j in i's frame from KISS-ICP registration
  seeded with the essential-matrix rotation, and a 6x6 information from the fit;
* camera only: the essential matrix's rotation and the *unit* translation direction, i.e. the
  relative pose **up to scale** (``metric=False``); only the rotation block of the information
  is non-zero, so a host must fix the scale (e.g. with its own map) before using the translation.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field

import numpy as np

from loopclosure.config import Config
from loopclosure.detector import LoopDetector
from loopclosure.types import Frame, FrameResult

from .constraints import LoopConstraint, RegistrationParams, Rejection, ScanRegistration, scan_constraint
from .epipolar import camera_motion
from .geometry import change_frame, relative, transform_points
from kiss_icp.voxelization import voxel_down_sample

# Camera-only constraints: the five-point rotation of a verified pair is good to about a degree.
CAMERA_ONLY_SIGMA_ROTATION_RAD = np.radians(1.0)


@dataclass
class LoopResult:
    """What one keyframe produced: the detector's result and, for a loop, a constraint or a rejection."""

    detection: FrameResult
    constraint: LoopConstraint | None = None
    rejection: Rejection | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)  # detection, registration


@dataclass
class _StoredKeyframe:
    pose: np.ndarray | None
    scan: np.ndarray | None  # voxel-downsampled, float32


@dataclass
class LoopCloserOptions:
    """``local_map_keyframes``: target = keyframe i's scan plus this many neighbours on each side,
    placed with the host's pose guesses (locally accurate even when the host has drifted)."""

    registration: RegistrationParams = field(default_factory=RegistrationParams)
    local_map_keyframes: int = 1
    recent_window: int | None = None  # keyframes too recent to close a loop with; None: the detector's rule
    # A revisit is detected at nearly every keyframe along it; one constraint every few keyframes
    # holds the graph as well, so a loop that continues the last accepted one (query and match
    # both within this many keyframe ids of it) is reported but not registered. 0: register all.
    loop_spacing_keyframes: int = 3


class LoopCloser:
    """Visual loop detection plus metric verification for any host SLAM.

    ``K`` is the camera's 3x3 intrinsics; ``T_cam_sensor`` maps scan (sensor) coordinates into the
    camera frame, so constraints come out in the frame of the poses the host passes (the sensor's).
    """

    def __init__(self, K: np.ndarray, T_cam_sensor: np.ndarray | None = None, config: Config | None = None,
                 options: LoopCloserOptions | None = None, *, fps: float | None = None,
                 sequence_length: int | None = None) -> None:
        self.K = np.asarray(K, dtype=np.float64)
        self.T_cam_sensor = np.eye(4) if T_cam_sensor is None else np.asarray(T_cam_sensor, np.float64)
        self.options = options or LoopCloserOptions()
        config = copy.deepcopy(config or Config())
        if self.options.recent_window is not None:
            config.detector.recent_window = self.options.recent_window
        self.detector = LoopDetector(config, fps=fps, sequence_length=sequence_length)
        self.registration = ScanRegistration(self.options.registration)
        self.keyframes: dict[int, _StoredKeyframe] = {}
        self._order: list[int] = []
        self.constraints: list[LoopConstraint] = []
        self.rejections: list[Rejection] = []
        self.continuing = 0  # loops detected along an accepted one's revisit and not registered

    def add_keyframe(self, id: int, image: np.ndarray, pose: np.ndarray | None = None,
                     scan: np.ndarray | None = None) -> LoopResult:
        """Add keyframe ``id`` (increasing) with its image, optional pose guess and optional scan."""
        if self._order and id <= self._order[-1]:
            raise ValueError(f"keyframe ids must increase: {id} after {self._order[-1]}")
        stored_scan = None
        if scan is not None:
            voxel = self.options.registration.voxel_size
            stored_scan = voxel_down_sample(np.asarray(scan, np.float64)[:, :3], voxel * 0.5).astype(np.float32)
        self.keyframes[id] = _StoredKeyframe(None if pose is None else np.asarray(pose, np.float64), stored_scan)
        self._order.append(id)
        t0 = time.perf_counter()
        detection = self.detector.process(Frame(index=id, image=image))
        timings = {"detection": (time.perf_counter() - t0) * 1000.0, "registration": 0.0}
        if detection.loop is None:
            return LoopResult(detection, timings_ms=timings)
        if self._continues_last_loop(detection.loop.query, detection.loop.match):
            self.continuing += 1
            return LoopResult(detection, timings_ms=timings)
        t0 = time.perf_counter()
        outcome = self.constraint_for(detection)
        timings["registration"] = (time.perf_counter() - t0) * 1000.0
        if isinstance(outcome, LoopConstraint):
            self.constraints.append(outcome)
            return LoopResult(detection, constraint=outcome, timings_ms=timings)
        self.rejections.append(outcome)
        return LoopResult(detection, rejection=outcome, timings_ms=timings)

    def _continues_last_loop(self, j: int, i: int) -> bool:
        n = self.options.loop_spacing_keyframes
        if n <= 0 or not self.constraints:
            return False
        last = self.constraints[-1]
        return j - last.j < n and abs(i - last.i) < n

    def constraint_for(self, detection: FrameResult) -> LoopConstraint | Rejection:
        """Turn the detector's verified loop into a constraint T_i_j (i = matched, j = query)."""
        loop = detection.loop
        i, j = loop.match, loop.query
        motion = camera_motion(loop.query_points, loop.match_points, self.K, seed=i * 1_000_003 + j)
        if motion is None:
            return Rejection(i, j, "essential matrix undetermined by the image correspondences",
                             {"image_inliers": loop.inliers})
        if self.keyframes[i].scan is None or self.keyframes[j].scan is None:
            return self._camera_only(i, j, motion, loop)
        # the camera's motion, expressed in the sensor frame; translation left to the ICP
        seed = change_frame(motion.as_pose(scale=0.0), self.T_cam_sensor)
        seed[:3, 3] = 0.0
        # the camera's translation direction in the sensor frame (the lever arm is negligible
        # against metre-scale baselines, and the direction only seeds and checks the ICP)
        direction = self.T_cam_sensor[:3, :3].T @ motion.direction
        return scan_constraint(i, j, self._local_map(i), self._scan(j), seed, self.registration,
                               seed_is_visual=True, inliers=loop.inliers, score=loop.score, direction=direction)

    def _camera_only(self, i: int, j: int, motion, loop) -> LoopConstraint:
        T_cam = motion.as_pose(scale=1.0)
        T = change_frame(T_cam, self.T_cam_sensor)
        # the direction rotates into the sensor frame; the lever arm would need the unknown scale
        T[:3, 3] = self.T_cam_sensor[:3, :3].T @ motion.direction
        info = np.zeros((6, 6))
        info[:3, :3] = np.eye(3) / CAMERA_ONLY_SIGMA_ROTATION_RAD**2
        return LoopConstraint(i, j, T, info, loop.inliers, loop.score, metric=False)

    def _scan(self, k: int) -> np.ndarray:
        return self.keyframes[k].scan.astype(np.float64)

    def _local_map(self, k: int) -> np.ndarray:
        """Keyframe k's scan with its neighbours' scans, in k's sensor frame (needs pose guesses)."""
        n = self.options.local_map_keyframes
        centre = self.keyframes[k]
        if n == 0 or centre.pose is None:
            return self._scan(k)
        pos = self._order.index(k)
        parts = [self._scan(k)]
        for other in self._order[max(0, pos - n): pos + n + 1]:
            kf = self.keyframes[other]
            if other != k and kf.scan is not None and kf.pose is not None:
                parts.append(transform_points(relative(centre.pose, kf.pose), kf.scan.astype(np.float64)))
        return np.vstack(parts)

