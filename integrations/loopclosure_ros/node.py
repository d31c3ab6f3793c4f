"""The node's behaviour, shared by the ROS 1 and ROS 2 front-ends: which adapter runs, what each
message does to it, and what is published. A front-end supplies the message classes and publishers."""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass

from loopclosure.bags import decode

from .online import LoopEvent, OnlineLoops, OnlineSlam, status_json, transform_from_text

CAMERA_INFO_WAIT_S = 5.0  # how long the first image waits for the first CameraInfo


@dataclass
class NodeSettings:
    """The node's parameters (ROS 1 private parameters ``~name``, ROS 2 parameters ``name``)."""

    image: str = "/camera/image_raw"
    info: str = ""  # sensor_msgs/CameraInfo topic; required with points
    points: str = ""  # sensor_msgs/PointCloud2 topic: the SLAM pipeline instead of the detector alone
    odometry: str = ""  # nav_msgs/Odometry of the LiDAR (with points): its poses instead of KISS-ICP's
    camera_from_lidar: str = ""  # "x y z qx qy qz qw": the LiDAR's pose in the camera frame
    fps: float = 0.0  # the camera's rate; 0: unknown
    config: str = ""  # detector configuration file or preset
    frame_id: str = "map"  # frame of the published path and markers

    def compressed(self) -> bool:
        return self.image.rstrip("/").endswith("/compressed")


class LoopNode:
    """Feeds the adapter from callbacks (any thread) and hands results to ``publish`` callables:
    ``publish_loop(LoopEvent)``, ``publish_status(json text)``, ``publish_path(stamps, poses, segments)``."""

    def __init__(self, settings: NodeSettings, publish_loop, publish_status, publish_path=None, log=None) -> None:
        from loopclosure.config import load_config

        self.settings = settings
        self.publish_loop, self.publish_status, self.publish_path = publish_loop, publish_status, publish_path
        self.log = log or (lambda text: None)
        config = load_config(settings.config or None, [])
        self.camera = None
        self._camera_known = threading.Event()
        self._lock = threading.Lock()
        self.loops = 0
        self.frames = 0
        self.slam = None
        self.detector = None
        self._early_images: deque = deque(maxlen=30)  # SLAM mode: images before the first CameraInfo
        self._odometry: deque = deque(maxlen=200)  # (stamp, 4x4 pose) of the host's odometry
        if settings.odometry and not settings.points:
            raise ValueError("odometry is used with points (the SLAM pipeline); give points too")
        if settings.points:
            if not settings.info or not settings.camera_from_lidar:
                raise ValueError("with points, give info (the CameraInfo topic) and camera_from_lidar "
                                 "('x y z qx qy qz qw', the LiDAR's pose in the camera frame)")
            self._T_cam_lidar = transform_from_text(settings.camera_from_lidar)
            self._config = config
        else:
            self.detector = OnlineLoops(config, fps=settings.fps or None)
        if not settings.info:
            self._camera_known.set()

    def on_info(self, msg) -> None:
        if self._camera_known.is_set() and self.camera is not None:
            return
        K = decode.camera_matrix(msg)
        if K is None:
            self.log(f"{self.settings.info}: CameraInfo without K; waiting for a calibrated one")
            return
        with self._lock:
            self.camera = K
            if self.settings.points and self.slam is None:
                self.slam = OnlineSlam(K, self._T_cam_lidar, self._config)
                for stamp, image in self._early_images:
                    self.slam.add_image(stamp, image)
                self._early_images.clear()
        self._camera_known.set()

    def on_image(self, msg) -> None:
        # the detector gives each frame the camera it had: the first frames wait for the CameraInfo
        if self.detector is not None and not self._camera_known.wait(CAMERA_INFO_WAIT_S):
            self.log(f"no CameraInfo on {self.settings.info} yet: images go on without intrinsics")
            self._camera_known.set()
        stamp = decode.stamp_seconds(msg)
        image = decode.image(msg, f"{self.settings.image} at {stamp:.3f}")
        with self._lock:
            if self.detector is not None:
                event = self.detector.add_image(stamp, image, self.camera, name=f"{stamp:.9f}")
                self.frames += 1
                self._report(event, stamp)
            elif self.slam is not None:
                self.slam.add_image(stamp, image)
            else:
                self._early_images.append((stamp, image))

    def on_odometry(self, msg) -> None:
        from loopclosure_slam.bag import pose_matrix

        with self._lock:
            self._odometry.append((decode.stamp_seconds(msg), pose_matrix(msg.pose.pose)))

    def on_points(self, msg) -> None:
        stamp = decode.stamp_seconds(msg)
        points = decode.point_cloud(msg, f"{self.settings.points} at {stamp:.3f}")
        with self._lock:
            if self.slam is None:
                return
            pose = None
            if self.settings.odometry:
                if not self._odometry:
                    return  # no pose for this scan yet
                pose = min(self._odometry, key=lambda item: abs(item[0] - stamp))[1]
            keyframes = len(self.slam.state.keyframe_frames)
            event = self.slam.add_scan(stamp, points, pose, skewed=decode.has_point_times(msg))
            self.frames = len(self.slam.scan_stamps)
            if self.publish_path is not None and len(self.slam.state.keyframe_frames) > keyframes:
                stamps, poses = self.slam.path()
                self.publish_path(stamps, poses, self.slam.loop_segments(poses))
            self._report(event, stamp)

    def _report(self, event: LoopEvent | None, stamp: float) -> None:
        if event is not None:
            self.loops += 1
            self.publish_loop(event)
        self.publish_status(status_json(self.frames, self.loops, stamp))
