"""A spinning multi-beam LiDAR over the same walls and ground the camera sees.

Points are in the sensor frame of KITTI's Velodyne: x forward, y left, z up, metres, with an
intensity in [0, 1]. Range noise is Gaussian; a few returns drop out at random.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import textures as tx
from .raycast import cast
from .world import World


@dataclass(frozen=True)
class Lidar:
    beams: int = 64
    azimuths: int = 1024  # columns per revolution
    fov_up: float = 2.0  # degrees, the HDL-64E's vertical field of view
    fov_down: float = -24.8
    mount_height: float = 1.73
    max_range: float = 100.0
    range_noise: float = 0.02  # metres, standard deviation
    dropout: float = 0.02

    def elevations(self) -> np.ndarray:
        return np.radians(np.linspace(self.fov_up, self.fov_down, self.beams))


@dataclass
class Scan:
    points: np.ndarray  # N x 4 float32: x, y, z, intensity (sensor frame)
    labels: np.ndarray  # N uint8: textures labels of the surface hit


def scan(world: World, lidar: Lidar, x: float, y: float, yaw: float,
         rng: np.random.Generator | None = None) -> Scan:
    """One revolution from the sensor at (x, y, mount height) heading ``yaw``."""
    az = np.arange(lidar.azimuths) * (2 * np.pi / lidar.azimuths) - np.pi  # sensor frame, from behind
    hits = cast(world.walls, np.array([x, y]), yaw + az, lidar.max_range)
    el = lidar.elevations()[:, None]  # beams x 1
    tan_el = np.tan(el)
    wall_height = np.where(hits.wall >= 0, world.walls.height[np.maximum(hits.wall, 0)], 0.0)[None, :]
    with np.errstate(invalid="ignore"):
        z_at_wall = lidar.mount_height + hits.distance[None, :] * tan_el  # beams x azimuths
    on_wall = np.isfinite(z_at_wall) & (z_at_wall >= 0) & (z_at_wall <= wall_height)
    ground_dist = np.where(el < 0, lidar.mount_height / np.maximum(-tan_el, 1e-9), np.inf)  # beams x 1
    on_ground = (~on_wall) & (ground_dist <= lidar.max_range) & (ground_dist < hits.distance[None, :])
    horizontal = np.where(on_wall, hits.distance[None, :], np.broadcast_to(ground_dist, on_wall.shape))
    keep = on_wall | on_ground
    if rng is not None and lidar.dropout > 0:
        keep &= rng.random(keep.shape) >= lidar.dropout
    b, a = np.nonzero(keep)
    rng_true = horizontal[b, a] / np.cos(el[b, 0])  # slant range
    noisy = rng_true + (rng.normal(0, lidar.range_noise, rng_true.shape) if rng is not None else 0.0)
    scale = noisy / rng_true
    px = horizontal[b, a] * np.cos(az[a]) * scale
    py = horizontal[b, a] * np.sin(az[a]) * scale
    pz = horizontal[b, a] * tan_el[b, 0] * scale
    wall = on_wall[b, a]
    reflect = 0.15 + 0.5 * ((world.walls.building[np.maximum(hits.wall[a], 0)] * 2654435761) % 1000) / 1000.0
    intensity = np.where(wall, reflect, 0.08)
    points = np.stack([px, py, pz, intensity], axis=1).astype(np.float32)
    labels = np.where(wall, tx.FACADE, tx.ROAD).astype(np.uint8)
    return Scan(points, labels)
