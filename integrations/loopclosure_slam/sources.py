"""What the pipeline reads: camera images, LiDAR scans, calibration and optional ground truth.

``KittiSequence`` (kitti.py) reads them from disk; ``SimSource`` renders them from a
``loopclosure.sim`` sequence in memory (the demo's drive), frame by frame.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np


class SensorSequence(Protocol):
    name: str
    K: np.ndarray  # 3x3 camera intrinsics
    T_cam_velo: np.ndarray  # 4x4: LiDAR coordinates -> camera coordinates
    times: np.ndarray | None
    gt_poses: np.ndarray | None  # N x 4 x 4 camera poses in the first camera's frame
    skewed_scans: bool  # each scan was taken over a revolution while moving (not motion-compensated)

    @property
    def root(self) -> Path | str: ...

    def __len__(self) -> int: ...

    def image(self, i: int) -> np.ndarray: ...

    def scan(self, i: int) -> np.ndarray: ...


class SimSource:
    """A ``loopclosure.sim`` ``SimSequence`` seen as a sensor sequence (nothing written to disk)."""

    def __init__(self, sim) -> None:
        self.sim = sim
        self.name = sim.name
        self.root = f"{sim.name} (in memory)"
        self.K = np.asarray(sim.camera.K, dtype=np.float64)
        self.T_cam_velo = np.asarray(sim.camera_from_lidar, dtype=np.float64)
        self.times = np.asarray(sim.trajectory.t, dtype=np.float64)
        self.skewed_scans = sim.lidar.rolling
        first_inv = np.linalg.inv(sim.camera_pose(0))
        self.gt_poses = np.stack([first_inv @ sim.camera_pose(i) for i in range(len(sim))])

    def __len__(self) -> int:
        return len(self.sim)

    def image(self, i: int) -> np.ndarray:
        return self.sim.image(i).gray

    def scan(self, i: int) -> np.ndarray:
        return np.asarray(self.sim.scan(i).points[:, :3], dtype=np.float64)


def open_sensors(source: str | Path) -> SensorSequence:
    """``bag:PATH?image=...&points=...&info=...`` (bag.py) or a KITTI-layout folder (kitti.py)."""
    text = str(source)
    if text.startswith("bag:") and not Path(text).exists():
        import inspect

        from loopclosure.datasets.options import parse_spec
        from loopclosure.errors import InputError

        from .bag import BagSensors

        head, options = parse_spec(text)
        try:
            inspect.signature(BagSensors).bind(head[len("bag:"):], **options)
        except TypeError as exc:
            raise InputError(f"slam {head}: {exc} (options: image, points, info, gt, calib, every, start, "
                             "duration)") from None
        return BagSensors(head[len("bag:"):], **options)
    from .kitti import open_sequence

    return open_sequence(source)
