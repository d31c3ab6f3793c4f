"""A KITTI odometry-layout sequence: camera images, Velodyne scans, calib.txt, optional poses.

Layout (as KITTI ships it and as ``loopclosure sim`` writes it; a dataset root with a single
``sequences/NN`` folder stands for that sequence)::

    SEQ/image_0/000000.png (or image_2/)   SEQ/velodyne/000000.bin (float32 x, y, z, reflectance)
    SEQ/calib.txt (P0.., Tr)               SEQ/times.txt (optional)
    SEQ/poses.txt or SEQ/../../poses/NN.txt (optional ground truth, camera frame, 3x4 per line)
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from loopclosure.datasets.kitti import numbers as _numbers, read_kitti_calib
from loopclosure.errors import InputError
from loopclosure.io import check_complete, read_image

from .geometry import make_pose, orthonormalize

IMAGE_FOLDERS = ("image_0", "image_2")


@dataclass
class KittiSequence:
    root: Path
    image_dir: Path
    images: list[Path]
    scans: list[Path]
    K: np.ndarray  # 3x3 intrinsics of the chosen camera
    T_cam_velo: np.ndarray  # 4x4: maps Velodyne coordinates into the chosen camera's
    times: np.ndarray | None
    gt_poses: np.ndarray | None  # N x 4 x 4 camera poses in the first camera's frame
    poses_file: Path | None
    # KITTI's odometry scans are motion-compensated; a generated sequence's world.json says
    # whether its scans were taken over a moving revolution
    skewed_scans: bool = False

    @property
    def name(self) -> str:
        return self.root.name

    @property
    def fps(self) -> float | None:
        if self.times is None or len(self.times) < 2:
            return None
        dt = float(np.median(np.diff(self.times)))
        return 1.0 / dt if dt > 0 else None

    def __len__(self) -> int:
        return len(self.scans)

    def image(self, i: int) -> np.ndarray:
        return read_image(self.images[i])

    def scan(self, i: int) -> np.ndarray:
        path = self.scans[i]
        data = np.fromfile(path, dtype=np.float32)
        if data.size % 4:
            raise InputError(f"{path}: not a KITTI Velodyne scan (float32 x4 per point)")
        return data.reshape(-1, 4)[:, :3].astype(np.float64)


def read_calib(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise InputError(f"{path}: calib.txt not found (needs the camera matrix P0/P2 and Tr)")
    return read_kitti_calib(path)


def read_poses(path: Path) -> np.ndarray:
    """KITTI poses: one 3x4 row-major matrix per line."""
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            rows.append(_numbers(line, path, f"line {n}", 12))
    return np.stack([orthonormalize(np.vstack([r.reshape(3, 4), [0, 0, 0, 1]])) for r in rows])


def _single_sequence(root: Path) -> Path:
    """A dataset root holding one sequence (``ROOT/sequences/NN``, as ``loopclosure sim`` writes
    it) stands for that sequence; any other folder is taken as the sequence itself."""
    if (root / "velodyne").is_dir() or not (root / "sequences").is_dir():
        return root
    found = [d for d in sorted((root / "sequences").iterdir()) if (d / "velodyne").is_dir()]
    if len(found) > 1:
        raise InputError(f"{root}: {len(found)} sequences in {root / 'sequences'}; name one "
                         f"(e.g. {found[0]})")
    return found[0] if found else root


def open_sequence(root: str | Path) -> KittiSequence:
    """Open a KITTI-layout sequence folder, or fail naming what is missing."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: sequence folder not found")
    root = _single_sequence(root)
    check_complete(root, levels=2)  # OUT/sequences/00 of an unfinished `loopclosure sim --out OUT`
    velodyne = root / "velodyne"
    scans = sorted(velodyne.glob("*.bin"))
    if not scans:
        raise InputError(f"{velodyne}: no Velodyne scans (*.bin)")
    image_dir = next((root / d for d in IMAGE_FOLDERS if (root / d).is_dir()), None)
    if image_dir is None:
        raise InputError(f"{root}: no camera folder ({' or '.join(IMAGE_FOLDERS)})")
    images = sorted(p for p in image_dir.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))
    if len(images) != len(scans):
        raise InputError(f"{root}: {len(images)} images in {image_dir.name} but {len(scans)} scans")
    calib_path = root / "calib.txt"
    calib = read_calib(calib_path)
    cam = "P2" if image_dir.name == "image_2" else "P0"
    for key in (cam, "Tr"):
        if key not in calib:
            raise InputError(f"{calib_path}: key {key} missing")
    P = calib[cam]
    K = P[:, :3].copy()
    # rectified KITTI cameras share cam0's orientation; P's last column is K times the offset from cam0
    T_cam_cam0 = make_pose(t=np.linalg.solve(K, P[:, 3]))
    T_cam_velo = T_cam_cam0 @ orthonormalize(np.vstack([calib["Tr"], [0, 0, 0, 1]]))
    times_path = root / "times.txt"
    times = np.loadtxt(times_path, ndmin=1) if times_path.is_file() else None
    poses_file = next((p for p in (root / "poses.txt", root.parent.parent / "poses" / f"{root.name}.txt")
                       if p.is_file()), None)
    gt = read_poses(poses_file) if poses_file else None
    if gt is not None and len(gt) != len(scans):
        raise InputError(f"{poses_file}: {len(gt)} poses for {len(scans)} scans")
    if gt is not None and image_dir.name == "image_2":
        gt = np.stack([T_cam_cam0 @ T @ np.linalg.inv(T_cam_cam0) for T in gt])  # cam0 poses -> cam2 poses
    return KittiSequence(root, image_dir, images, scans, K, T_cam_velo, times, gt, poses_file, _skewed(root))


def _skewed(root: Path) -> bool:
    """Whether the world.json of a ``loopclosure sim`` folder (two levels up) says its LiDAR spun
    while it moved."""
    import json

    meta = root.parent.parent / "world.json"
    if not meta.is_file():
        return False
    try:
        lidar = json.loads(meta.read_text())["config"]["lidar"]
    except (ValueError, KeyError, TypeError):
        raise InputError(f"{meta}: not the world.json of a generated sequence") from None
    return bool(lidar.get("rolling", False))
