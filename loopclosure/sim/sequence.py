"""A generated sequence: a world, a drive through it, and a camera and LiDAR on the vehicle.

Frames are rendered on demand, so a sequence of any length costs only its trajectory in memory.
Everything is a function of the seed and the frame index: the same seed gives the same bytes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from ..types import Frame
from .groundtruth import FacadeViews, LoopCriterion, facade_views, loops_from_views
from .lidar import Calibration, Lidar, Scan, scan, scan_times
from .noise import rng_for
from .render import Camera, CameraImage, Lighting, TextureBank, render
from .trajectory import DriveParams, Trajectory, drive
from .ground import GroundParams
from .props import PROP_RANGE_M
from .world import World, WorldParams

# vehicle body frame: x forward, y left, z up, origin on the road below the camera
BODY_FROM_CAMERA_ROTATION = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
LIDAR_FORWARD = -0.27  # the LiDAR sits behind the camera, as on KITTI's car
# A moving car whose centre is within this far ahead or behind (metres) and to either side of the
# vehicle's would run into it: it is left out while it is there (traffic does not brake).
EGO_CLEARANCE_M = (7.0, 2.4)


@dataclass(frozen=True)
class SimConfig:
    """Everything that defines a sequence; written beside it as ``world.json``."""

    frames: int = 600
    seed: int = 0
    width: int = 640
    height: int = 480
    appearance_change: float = 1.0  # 0: constant light; 1: exposure, sun and noise drift over minutes
    world: WorldParams = field(default_factory=WorldParams)
    drive: DriveParams = field(default_factory=DriveParams)
    lidar: Lidar = field(default_factory=Lidar)

    def as_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "SimConfig":
        data = dict(data)
        world = dict(data.pop("world", {}))
        world["ground"] = GroundParams(**world.get("ground", {}))
        return cls(world=WorldParams(**world), drive=DriveParams(**data.pop("drive", {})),
                   lidar=Lidar(**data.pop("lidar", {})), **data)


def _transform(rotation: np.ndarray, translation) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def _level_from_body(pitch: float, roll: float) -> np.ndarray:
    """Rotation of a vehicle pitched nose up by ``pitch`` and rolled left side up by ``roll`` (radians)."""
    cp, sp, cr, sr = np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    nose_up = np.array([[cp, 0, -sp], [0, 1, 0], [sp, 0, cp]])  # about the left axis, x towards z
    left_up = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])  # about the forward axis, y towards z
    return nose_up @ left_up


def _tilt(im: CameraImage, K: np.ndarray, body_from_camera: np.ndarray, level_from_body: np.ndarray) -> CameraImage:
    """The level rendering seen by a camera turned with the vehicle: each output pixel's ray, turned
    into the level camera, samples the rendering there (rows and columns at the border repeat)."""
    import cv2

    if np.allclose(level_from_body, np.eye(3)):
        return im
    level_from_camera = body_from_camera.T @ level_from_body @ body_from_camera
    H = K @ level_from_camera @ np.linalg.inv(K)  # tilted pixel -> level pixel
    size = (im.gray.shape[1], im.gray.shape[0])
    flags = cv2.WARP_INVERSE_MAP

    def warp(a, interp):
        return cv2.warpPerspective(a, H, size, flags=flags | interp, borderMode=cv2.BORDER_REPLICATE)

    return CameraImage(warp(im.gray, cv2.INTER_LINEAR), warp(im.labels, cv2.INTER_NEAREST),
                       warp(im.depth, cv2.INTER_NEAREST),
                       warp(im.color, cv2.INTER_LINEAR) if im.color is not None else None)


def _criterion_value(key: str, value):
    """A ground-truth option as given in a source spec (``?radius=5``) or in code."""
    if not isinstance(value, str):
        return value
    if key == "overlap" and value.lower() == "none":
        return None
    return int(value) if key == "rays" else float(value)


class SimSequence:
    """A FrameSource over a generated drive; also renders LiDAR scans and reports poses."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = c = config or SimConfig()
        if c.frames < 1 or c.width < 16 or c.height < 16:
            raise ValueError("a sequence needs at least one frame and an image of at least 16 x 16")
        self.world = World(c.seed, c.world)
        self.trajectory: Trajectory = drive(self.world, c.frames, c.seed, c.drive)
        self.camera = Camera(width=c.width, height=c.height)
        self.lidar = c.lidar
        self.bank = TextureBank(self.world)
        self.name = f"sim-seed{c.seed}"
        self.fps = c.drive.fps
        self.body_from_camera = _transform(BODY_FROM_CAMERA_ROTATION, [0.0, 0.0, self.camera.mount_height])
        self.body_from_lidar = _transform(np.eye(3), [LIDAR_FORWARD, 0.0, self.lidar.mount_height])
        self.camera_from_lidar = np.linalg.inv(self.body_from_camera) @ self.body_from_lidar  # KITTI's Tr
        tr = self.trajectory
        self._z, self._pitch, self._roll = self.world.ground.vehicle(tr.x, tr.y, tr.yaw)
        self.calibration = Calibration.draw(self.lidar, rng_for(c.seed, 32))  # this vehicle's sensor

    def __len__(self) -> int:
        return len(self.trajectory)

    # --- poses ---------------------------------------------------------------------------

    def body_pose(self, i: int) -> np.ndarray:
        """4x4 world-from-vehicle: on the ground under its wheels, pitched and rolled with it."""
        tr = self.trajectory
        c, s = np.cos(tr.yaw[i]), np.sin(tr.yaw[i])
        T = np.eye(4)
        T[:3, :3] = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ _level_from_body(self._pitch[i], self._roll[i])
        T[:3, 3] = [tr.x[i], tr.y[i], self._z[i]]
        return T

    def camera_pose(self, i: int) -> np.ndarray:
        """4x4 world-from-camera (camera x right, y down, z forward)."""
        return self.body_pose(i) @ self.body_from_camera

    def lidar_pose(self, i: int) -> np.ndarray:
        return self.body_pose(i) @ self.body_from_lidar

    def positions(self) -> np.ndarray:
        return np.stack([self.trajectory.x, self.trajectory.y], axis=1)

    def facade_views(self, criterion: LoopCriterion = LoopCriterion()) -> FacadeViews:
        """The facade cells each camera sees (rays only: nothing is rendered)."""
        tr = self.trajectory
        return facade_views(self.world.walls, self.positions(), tr.yaw, self.camera.focal_ratio, criterion)

    def ground_truth_loops(self, criterion: LoopCriterion = LoopCriterion()) -> list[list[int]]:
        """For each image, the earlier images that are true loops (see ``groundtruth.LoopCriterion``)."""
        tr = self.trajectory
        views = None if criterion.overlap is None else self.facade_views(criterion)
        return loops_from_views(views, self.positions(), tr.yaw, tr.t, criterion)

    def ground_truth(self, **criterion):
        """The true loops as an evaluation ``GroundTruth``; keywords override ``LoopCriterion``'s fields."""
        from ..groundtruth.loops import GroundTruth
        from ..errors import InputError

        try:
            crit = LoopCriterion(**{k: _criterion_value(k, v) for k, v in criterion.items()})
        except (TypeError, ValueError) as exc:
            raise InputError(f"ground truth of {self.name}: {exc}") from None
        rows = self.ground_truth_loops(crit)
        return GroundTruth.from_rows(rows, n=len(self), source=f"{self.name} views ({crit.describe()})")

    # --- sensors -------------------------------------------------------------------------

    def world_at(self, i: int, lidar: bool = False) -> World:
        """The world as frame i finds it: the moving cars within sensor range where they are at its
        time. For the LiDAR (``lidar=True``) each car is where it was when the spinning head looked
        its way, up to one revolution earlier."""
        cars = self.world.traffic
        if len(cars) == 0:
            return self.world
        tr = self.trajectory
        t = float(tr.t[i])
        d = cars.centres(t) - np.array([tr.x[i], tr.y[i]])
        c, s = np.cos(tr.yaw[i]), np.sin(tr.yaw[i])
        ahead, left = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
        clear = (np.abs(ahead) >= EGO_CLEARANCE_M[0]) | (np.abs(left) >= EGO_CLEARANCE_M[1])
        rows = np.flatnonzero(clear & (np.hypot(d[:, 0], d[:, 1]) < PROP_RANGE_M + 10.0))
        times: np.ndarray | float = t
        if lidar and self.lidar.rolling and rows.size:
            pose = self.lidar_pose(i)
            centres = np.column_stack([cars.centres(t, rows), np.full(rows.size, pose[2, 3])])
            local = (centres - pose[:3, 3]) @ pose[:3, :3]
            times = t - (1.0 - scan_times(np.arctan2(local[:, 1], local[:, 0]))) / self.fps
        return self.world.with_cars(cars.boxes(times, rows), rows)

    def lighting(self, i: int) -> Lighting:
        a = self.config.appearance_change
        t = float(self.trajectory.t[i])
        phase = rng_for(self.config.seed, 40).uniform(0, 2 * np.pi, 3)
        return Lighting(gain=1.0 + 0.3 * a * np.sin(2 * np.pi * t / 240 + phase[0]),
                        offset=15.0 * a * np.sin(2 * np.pi * t / 170 + phase[1]),
                        sun_azimuth=0.8 + a * 2 * np.pi * t / 600,
                        noise=2.0 + 3.0 * a * (0.5 + 0.5 * np.sin(2 * np.pi * t / 97 + phase[2])))

    def image(self, i: int, color: bool = False) -> CameraImage:
        """The camera's view: rendered level at its position and heading, then turned by the
        vehicle's pitch and roll (a pure rotation about the camera centre is a homography)."""
        tr = self.trajectory
        im = render(self.world_at(i), self.bank, self.camera, float(tr.x[i]), float(tr.y[i]), float(tr.yaw[i]),
                    self.lighting(i), rng_for(self.config.seed, 30, i), color=color)
        return _tilt(im, self.camera.K, self.body_from_camera[:3, :3], _level_from_body(self._pitch[i], self._roll[i]))

    def scan(self, i: int) -> Scan:
        return scan(self.world_at(i, lidar=True), self.lidar, self.lidar_pose(i), rng_for(self.config.seed, 31, i),
                    self.calibration, self.lidar_velocity(i), revolution_s=1.0 / self.fps)

    def lidar_velocity(self, i: int) -> np.ndarray:
        """The LiDAR's twist over the revolution that ends at frame i (rotation, then translation,
        per second, in its own frame): the constant one that carries frame i-1's pose to frame i's."""
        import gtsam

        if i == 0 or len(self) < 2:
            a, b = 0, min(1, len(self) - 1)
        else:
            a, b = i - 1, i
        if a == b:
            return np.zeros(6)
        dt = float(self.trajectory.t[b] - self.trajectory.t[a])
        rel = np.linalg.inv(self.lidar_pose(a)) @ self.lidar_pose(b)
        return np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(rel))) / dt

    def __getitem__(self, i: int) -> Frame:
        if not -len(self) <= i < len(self):
            raise IndexError(i)
        i = i % len(self)
        return self.frame(i, self.image(i))

    def frame(self, i: int, im: CameraImage) -> Frame:
        """Frame i of the sequence around its rendered image ``im``."""
        return Frame(index=i, image=im.gray, name=f"{i:06d}.png", timestamp=float(self.trajectory.t[i]),
                     labels=im.labels, camera=self.camera.K)
