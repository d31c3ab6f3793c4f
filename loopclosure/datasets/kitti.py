"""KITTI odometry: ``sequences/NN`` with ``image_2`` (left colour) or ``image_0`` (left grey),
``times.txt``, and ground-truth poses (``poses=FILE``, ``NN/poses.txt`` or ``../../poses/NN.txt``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io import list_images, read_image
from ..types import Frame


class KittiSequence:
    def __init__(self, path: str | Path, camera: str | None = None, poses: str | None = None,
                 fps: float = 10.0, step: int = 1) -> None:
        self.root = Path(path)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: no such KITTI sequence folder")
        cameras = [camera] if camera else ["image_2", "image_0"]
        folder = next((self.root / c for c in cameras if (self.root / c).is_dir()), None)
        if folder is None:
            raise InputError(f"{self.root}: no {' or '.join(cameras)} folder")
        if step < 1:
            raise InputError(f"kitti: step must be >= 1, got {step}")
        self.paths = list_images(folder)[::step]
        self.step = step
        self.name = f"kitti-{self.root.name}"
        self.fps = fps / step
        self.times = _read_times(self.root / "times.txt")
        self.camera = camera_matrix(self.root / "calib.txt", folder.name)
        self.poses_file = Path(poses) if poses else next(
            (p for p in (self.root / "poses.txt", self.root.parent.parent / "poses" / f"{self.root.name}.txt")
             if p.is_file()), None)

    def __len__(self) -> int:
        return len(self.paths)

    def frame_number(self, i: int) -> int:
        """KITTI frame number of item ``i`` (from the 6-digit file name)."""
        stem = self.paths[i].stem
        return int(stem) if stem.isdigit() else i * self.step

    def __getitem__(self, i: int) -> Frame:
        path = self.paths[i]
        n = self.frame_number(i)
        t = float(self.times[n]) if self.times is not None and n < len(self.times) else None
        return Frame(index=i, image=read_image(path), name=path.name, timestamp=t, camera=self.camera)

    def ground_truth(self, distance: float = 5.0, angle: float | None = None, exclude: int = 100):
        """Loops from the poses: closer than ``distance`` m, views within ``angle`` degrees,
        more than ``exclude`` frames (of this, possibly subsampled, sequence) apart."""
        from ..groundtruth.poses import ground_truth_from_poses, read_poses

        if self.poses_file is None:
            raise InputError(f"{self.root}: no poses file (give kitti:PATH?poses=FILE)")
        positions, forward = read_poses(self.poses_file)
        rows = np.array([self.frame_number(i) for i in range(len(self))])
        if rows.max() >= len(positions):
            raise InputError(f"{self.poses_file}: {len(positions)} poses, but the images reach frame {rows.max()}")
        return ground_truth_from_poses(positions[rows], None if forward is None else forward[rows],
                                       distance, angle, exclude, source=str(self.poses_file))


def numbers(line: str, path: Path, key: str, count: int) -> np.ndarray:
    """The ``count`` numbers of one line of a KITTI text file, or an ``InputError`` naming the file and key."""
    try:
        values = np.array(line.split(), dtype=np.float64)
    except ValueError as exc:
        raise InputError(f"{path}: key {key} is not numeric") from exc
    if values.size != count:
        raise InputError(f"{path}: key {key} has {values.size} numbers, expected {count}")
    return values


def read_kitti_calib(path: Path) -> dict[str, np.ndarray]:
    """Every ``KEY: 12 numbers`` line of a KITTI ``calib.txt`` as a 3x4 matrix."""
    out = {}
    for line in Path(path).read_text().splitlines():
        key, sep, rest = line.partition(":")
        if sep and rest.strip():
            out[key.strip()] = numbers(rest, path, key.strip(), 12).reshape(3, 4)
    return out


def camera_matrix(calib: Path, image_folder: str) -> np.ndarray | None:
    """The 3x3 intrinsics of ``image_0`` (P0) or ``image_2`` (P2) from ``calib.txt``; None without the file or key."""
    if not calib.is_file():
        return None
    key = "P" + image_folder.rsplit("_", 1)[-1]
    P = read_kitti_calib(calib).get(key)
    return None if P is None else P[:, :3].copy()


def _read_times(path: Path) -> np.ndarray | None:
    if not path.is_file():
        return None
    try:
        return np.loadtxt(path, ndmin=1)
    except ValueError as exc:
        raise InputError(f"{path}: not a list of times ({exc})") from None
