"""A spinning multi-beam LiDAR over the same walls, street furniture and ground the camera sees.

Points are in the sensor frame of KITTI's Velodyne: x forward, y left, z up, metres, with an
intensity in [0, 1]. The beams' elevations are those of real sensors (``LIDAR_MODELS``); the
sensor pitches and rolls with the vehicle; range noise is Gaussian; a few returns drop out at
random, and grazing beams that do not settle on the uneven ground return nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import textures as tx
from .props import CANOPY, PROP_RANGE_M
from .raycast import cast
from .world import World

# Vertical angles (degrees) of real sensors. The HDL-64E (KITTI's) has an upper block of 32
# lasers from +2 to -8.33 degrees at 1/3 degree and a lower block of 32 from -8.83 to -24.33 at
# 1/2 degree; the VLP-16 has 16 lasers from -15 to +15 every 2 degrees.
LIDAR_MODELS = {
    "hdl64": tuple(np.round(np.concatenate([2.0 - np.arange(32) / 3.0, -8.83 - np.arange(32) * 0.5]), 3)),
    "vlp16": tuple(float(v) for v in np.arange(15, -16, -2)),
}
# Range noise (1 sigma) from the data sheets: HDL-64E under 2 cm, VLP-16 +-3 cm.
MODEL_RANGE_NOISE = {"hdl64": 0.02, "vlp16": 0.03}


@dataclass(frozen=True)
class Lidar:
    """A sensor: a named beam pattern (``hdl64``, ``vlp16``) or ``uniform`` beams between the fov bounds."""

    model: str = "hdl64"
    beams: int = 64  # for ``uniform``
    azimuths: int = 1024  # columns per revolution
    fov_up: float = 2.0  # degrees, for ``uniform``
    fov_down: float = -24.8
    mount_height: float = 1.73
    max_range: float = 100.0
    range_noise: float | None = None  # metres, standard deviation; None: the model's data sheet
    dropout: float = 0.02
    # What a factory calibration leaves: each laser's true elevation and range offset differ from
    # the ones the driver applies (degrees and metres, standard deviations across the lasers).
    elevation_error_deg: float = 0.05
    range_offset_error: float = 0.01
    canopy_depth: float = 1.5  # metres: leaves return from anywhere this deep inside a tree's crown
    # The head spins once per frame (both sensors run at 5 to 20 Hz), clockwise seen from above
    # from straight behind, so a point's time within the scan is 0.5 * (1 - azimuth / pi),
    # KISS-ICP's convention for raw Velodyne scans. False: every point at the same instant.
    rolling: bool = True

    def __post_init__(self) -> None:
        if self.model != "uniform" and self.model not in LIDAR_MODELS:
            raise ValueError(f"unknown LiDAR model {self.model!r} (known: uniform, {', '.join(LIDAR_MODELS)})")

    def elevations(self) -> np.ndarray:
        if self.model == "uniform":
            return np.radians(np.linspace(self.fov_up, self.fov_down, self.beams))
        return np.radians(np.array(LIDAR_MODELS[self.model]))

    @property
    def noise(self) -> float:
        if self.range_noise is not None:
            return self.range_noise
        return MODEL_RANGE_NOISE.get(self.model, 0.02)


@dataclass
class Scan:
    points: np.ndarray  # N x 4 float32: x, y, z, intensity (sensor frame at each point's own time)
    labels: np.ndarray  # N uint8: textures labels of the surface hit
    times: np.ndarray | None = None  # N float64 in [0, 1]: when in the revolution each point was taken
    # (None for a sensor that takes every point at once)


def scan_times(azimuth: np.ndarray) -> np.ndarray:
    """Fraction of the revolution at which a clockwise head from straight behind sees ``azimuth``."""
    return 0.5 * (1.0 - np.asarray(azimuth) / np.pi)


@dataclass(frozen=True)
class Calibration:
    """One sensor's residual calibration errors, per laser: true minus assumed elevation (radians)
    and a range offset (metres)."""

    elevation: np.ndarray
    range_offset: np.ndarray

    @classmethod
    def draw(cls, lidar: Lidar, rng: np.random.Generator) -> "Calibration":
        n = lidar.elevations().size
        return cls(np.radians(rng.normal(0.0, lidar.elevation_error_deg, n)), rng.normal(0.0, lidar.range_offset_error, n))


def scan(world: World, lidar: Lidar, pose: np.ndarray, rng: np.random.Generator | None = None,
         calibration: Calibration | None = None, velocity: np.ndarray | None = None,
         revolution_s: float = 0.1) -> Scan:
    """One revolution of the sensor that ends at ``pose`` (4x4 world from sensor): a scan is
    stamped when it is complete, and KISS-ICP deskews a scan to its last point's time.

    With ``velocity`` (the sensor's twist over the revolution, 6: rotation then translation per
    second, in the sensor frame, an se(3) element) each point is taken from where the sensor is at
    its time in a revolution of ``revolution_s`` seconds, so a moving sensor's scan is skewed as a
    real one's is. With ``calibration`` the lasers point and range slightly off what the points
    are computed with, as a real sensor's do."""
    R, origin = pose[:3, :3], pose[:3, 3]
    az = np.arange(lidar.azimuths) * (2 * np.pi / lidar.azimuths) - np.pi  # sensor frame, from behind
    assumed = lidar.elevations()
    el = assumed + (calibration.elevation if calibration is not None else 0.0)
    beams = np.stack([np.cos(el)[:, None] * np.cos(az)[None, :], np.cos(el)[:, None] * np.sin(az)[None, :],
                      np.broadcast_to(np.sin(el)[:, None], (el.size, az.size))], axis=-1)  # B x A x 3
    world_dir = beams @ R.T
    # one horizontal ray per column (the beams of a column lean apart by a fraction of a column
    # when the sensor tilts); each beam keeps its own slope in the world
    heading = np.arctan2(world_dir[el.size // 2, :, 1], world_dir[el.size // 2, :, 0])
    tan_el = world_dir[..., 2] / np.hypot(world_dir[..., 0], world_dir[..., 1])  # B x A
    horizontal = np.stack([np.cos(heading), np.sin(heading)], axis=-1)  # A x 2
    xy = origin[:2]
    z0 = origin[2]
    ground = world.ground

    def surface_hit(walls, max_range):
        hits = cast(walls, xy, heading, max_range)
        idx = np.maximum(hits.wall, 0)
        found = hits.wall >= 0
        foot = xy + np.where(found, hits.distance, 0.0)[:, None] * horizontal
        g = ground.sample(foot[:, 0], foot[:, 1])  # the wall stands on the ground where the ray meets it
        with np.errstate(invalid="ignore"):
            z = z0 + np.where(found, hits.distance, 0.0)[None, :] * tan_el - g[None, :]  # above the wall's foot
        on = found[None, :] & (z >= walls.base[idx][None, :]) & (z <= walls.height[idx][None, :])
        return hits, np.where(on, hits.distance[None, :], np.inf)

    wall_hits, d_wall = surface_hit(world.walls, lidar.max_range)
    prop_hits, d_prop = surface_hit(world.props, min(PROP_RANGE_M, lidar.max_range))
    d_ground = ground.intersect(origin, np.broadcast_to(horizontal[None], tan_el.shape + (2,)), tan_el, lidar.max_range)
    d = np.minimum(np.minimum(d_wall, d_prop), d_ground)
    keep = np.isfinite(d)
    if rng is not None and lidar.dropout > 0:
        keep &= rng.random(keep.shape) >= lidar.dropout
    b, a = np.nonzero(keep)
    dist = d[b, a]
    kind = np.where(d_prop[b, a] == dist, 1, np.where(d_wall[b, a] == dist, 0, 2))  # prop, wall, ground
    if rng is not None and lidar.canopy_depth > 0:  # leaves, not a solid crown
        leaves = (kind == 1) & (world.props.face[np.maximum(prop_hits.wall[a], 0)] == CANOPY)
        dist = dist + leaves * rng.uniform(0.0, lidar.canopy_depth, dist.shape)
    hit = np.stack([xy[0] + dist * horizontal[a, 0], xy[1] + dist * horizontal[a, 1], z0 + dist * tan_el[b, a]], axis=1)
    column_times = scan_times(az)  # a column's points share their time
    if velocity is not None and lidar.rolling:
        # the sensor at each point's time: the pose at the end moved back along the twist
        # (T(s) = T_end exp(s xi), s in [-1, 0] over the revolution, as KISS-ICP deskews)
        turn, shift = _se3_exp((column_times - 1.0)[:, None] * velocity[None, :] * revolution_s)
        rel = (hit - origin) @ R - shift[a]  # in the final frame, from the moved origin
        ray = np.einsum("nji,nj->ni", turn[a], rel)  # into the moved sensor frame
    else:
        ray = (hit - origin) @ R  # the beam's true direction and length, in the sensor frame
    true_range = np.linalg.norm(ray, axis=1)
    measured = true_range + (rng.normal(0, lidar.noise, true_range.shape) if rng is not None else 0.0)
    if calibration is not None:  # the driver assumes the nominal elevation and no range offset
        measured = measured + calibration.range_offset[b]
        horiz = np.hypot(ray[:, 0], ray[:, 1])
        elevation = np.arctan2(ray[:, 2], horiz) - calibration.elevation[b]
        azimuth = np.arctan2(ray[:, 1], ray[:, 0])
        local = measured[:, None] * np.stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                                              np.sin(elevation)], axis=1)
    else:
        local = ray * (measured / true_range)[:, None]
    wall_reflect = 0.15 + 0.5 * ((world.walls.building[np.maximum(wall_hits.wall[a], 0)] * 2654435761) % 1000) / 1000.0
    prop_reflect = 0.25 + 0.4 * ((world.props.building[np.maximum(prop_hits.wall[a], 0)] * 40503) % 1000) / 1000.0
    intensity = np.select([kind == 0, kind == 1], [wall_reflect, prop_reflect], 0.08)
    points = np.column_stack([local, intensity]).astype(np.float32)
    labels = np.select([kind == 0, kind == 1], [tx.FACADE, tx.PROP], tx.ROAD).astype(np.uint8)
    return Scan(points, labels, column_times[a] if lidar.rolling else None)


def _se3_exp(xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (n x 3 x 3) and translations (n x 3) of exp(xi) for twists xi = (omega, v) (n x 6)."""
    w, v = xi[:, :3], xi[:, 3:]
    theta = np.linalg.norm(w, axis=1)
    small = theta < 1e-8
    t = np.where(small, 1.0, theta)
    a = np.where(small, 1.0, np.sin(t) / t)
    b = np.where(small, 0.5, (1 - np.cos(t)) / t**2)
    c = np.where(small, 1.0 / 6.0, (t - np.sin(t)) / t**3)
    K = np.zeros((len(xi), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    K2 = K @ K
    eye = np.eye(3)[None]
    R = eye + a[:, None, None] * K + b[:, None, None] * K2
    V = eye + b[:, None, None] * K + c[:, None, None] * K2
    return R, np.einsum("nij,nj->ni", V, v)
