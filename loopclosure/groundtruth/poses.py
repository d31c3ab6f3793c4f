"""Ground truth from trajectories: two images show the same place when they were taken close
together (distance threshold) looking the same way (angle threshold), and not just frames apart."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..errors import InputError
from .loops import GroundTruth


def read_poses(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Positions (N x 3) and camera forward axes (N x 3, or None) of a pose file.

    Columns by count: 12 = KITTI 3x4 row-major; 13 = time + KITTI; 8 = TUM ``t x y z qx qy qz qw``;
    2 or 3 = positions only; 4 = time + x y z. The forward axis is the camera z axis.
    """
    path = Path(path)
    try:
        data = np.loadtxt(path, comments="#", delimiter=None, ndmin=2)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable pose file ({exc})") from None
    cols = data.shape[1]
    if cols in (12, 13):
        m = data[:, -12:].reshape(-1, 3, 4)
        return m[:, :, 3], m[:, :, 2]
    if cols == 8:
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_quat(data[:, 4:8]).as_matrix()
        return data[:, 1:4], rot[:, :, 2]
    if cols in (2, 3):
        return np.pad(data, ((0, 0), (0, 3 - cols))), None
    if cols == 4:
        return data[:, 1:4], None
    raise InputError(f"{path}: {cols} columns per line; expected 12/13 (KITTI), 8 (TUM), 2-4 (positions)")


def latlon_to_metres(latlon: np.ndarray) -> np.ndarray:
    """GPS latitude/longitude (degrees) to local east/north metres (equirectangular, fine over a city)."""
    lat, lon = np.radians(latlon[:, 0]), np.radians(latlon[:, 1])
    r = 6_371_000.0
    x = r * (lon - lon[0]) * np.cos(lat.mean())
    y = r * (lat - lat[0])
    return np.stack([x, y, np.zeros_like(x)], axis=1)


def ground_truth_from_poses(positions: np.ndarray, forward: np.ndarray | None = None, distance: float = 5.0,
                            angle: float | None = None, exclude: int = 100, source: str = "") -> GroundTruth:
    """Pairs (i, j), j < i - ``exclude``, closer than ``distance`` and, when orientations are known and
    ``angle`` is given, with viewing directions less than ``angle`` degrees apart."""
    positions = np.asarray(positions, dtype=np.float64)
    pairs = cKDTree(positions).query_pairs(r=float(distance), output_type="ndarray")
    if pairs.size:
        i, j = np.maximum(pairs[:, 0], pairs[:, 1]), np.minimum(pairs[:, 0], pairs[:, 1])
        keep = (i - j) > exclude
        if angle is not None and forward is not None:
            f = forward / np.linalg.norm(forward, axis=1, keepdims=True)
            cos = np.einsum("ij,ij->i", f[i], f[j])
            keep &= cos >= np.cos(np.radians(angle))
        i, j = i[keep], j[keep]
    else:
        i = j = np.zeros(0, np.int64)
    n = len(positions)
    return GroundTruth.from_matrix(sp.csr_matrix((np.ones(i.size, bool), (i, j)), shape=(n, n)), source)


def ground_truth_from_pose_file(path: str, distance: float = 5.0, angle: float | None = None,
                                exclude: int = 100, latlon: bool = False) -> GroundTruth:
    """``poses:FILE?distance=5&angle=30&exclude=100[&latlon=true]``."""
    positions, forward = read_poses(path)
    if latlon:
        positions = latlon_to_metres(positions[:, :2])
    return ground_truth_from_poses(positions, forward, distance, angle, exclude, source=f"poses:{path}")
