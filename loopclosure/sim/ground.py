"""The ground's height: rolling terrain, a cambered road between kerbs, raised sidewalks, roughness.

A perfectly flat ground gives a spinning LiDAR rings that move with the sensor, and point-to-point
ICP then underestimates the distance driven; real roads are cambered, kerbed and uneven, and the
vehicle pitches and rolls with them. The height is a pure function of the world point, hashed
like the ground texture, so nothing is stored.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .noise import value_noise

RASTER_M = 0.5  # cell of the height raster the LiDAR samples (bilinear between cells)
RASTER_MARGIN_M = 120.0  # beyond the outer streets: past the outer blocks and a LiDAR's reach
WHEELBASE_M = 2.7  # axle to axle, a compact car
TRACK_M = 1.6  # wheel to wheel across


@dataclass(frozen=True)
class GroundParams:
    relief: float = 1.5  # metres, amplitude of the rolling terrain (grades up to about 3 %)
    relief_scale: float = 160.0  # metres between the terrain's lattice points
    camber: float = 0.02  # cross slope of the road from its crown down to the gutter
    kerb: float = 0.14  # metres from the gutter up to the sidewalk
    sidewalk_slope: float = 0.015  # the sidewalk rises gently towards the facades
    roughness: float = 0.015  # metres, amplitude of bumps a few metres long

    @property
    def flat(self) -> bool:
        return not (self.relief or self.camber or self.kerb or self.sidewalk_slope or self.roughness)


class Ground:
    """``height(x, y)`` of the ground at world points (metres, z up), and the vehicle's attitude on it."""

    def __init__(self, params: GroundParams, street_x: np.ndarray, street_y: np.ndarray, road_half_width: float,
                 seed: int) -> None:
        self.params = params
        self.street_x = np.asarray(street_x, np.float64)
        self.street_y = np.asarray(street_y, np.float64)
        self.road_half_width = float(road_half_width)
        self._salt = int(seed) * 7 + 90001
        self._raster: tuple[np.ndarray, float, float] | None = None

    def sample(self, x, y) -> np.ndarray:
        """``height`` read from a raster of ``RASTER_M`` cells (made on first use): the LiDAR asks for
        hundreds of thousands of heights a scan, which the raster answers a hundred times faster."""
        import cv2

        if self.params.flat:
            return np.zeros(np.broadcast(x, y).shape)
        if self._raster is None:
            x0, y0 = self.street_x[0] - RASTER_MARGIN_M, self.street_y[0] - RASTER_MARGIN_M
            nx = int(np.ceil((self.street_x[-1] + RASTER_MARGIN_M - x0) / RASTER_M)) + 1
            ny = int(np.ceil((self.street_y[-1] + RASTER_MARGIN_M - y0) / RASTER_M)) + 1
            gx, gy = np.meshgrid(x0 + np.arange(nx) * RASTER_M, y0 + np.arange(ny) * RASTER_M)
            self._raster = (self.height(gx, gy).astype(np.float32), x0, y0)
        grid, x0, y0 = self._raster
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        n = x.size
        width = 1024  # remap's maps must stay under 32,767 rows and columns
        rows = -(-n // width) if n else 0
        mx = np.zeros(rows * width, np.float32)
        my = np.zeros(rows * width, np.float32)
        mx[:n] = (x.ravel() - x0) / RASTER_M
        my[:n] = (y.ravel() - y0) / RASTER_M
        if not n:
            return np.zeros(x.shape)
        out = cv2.remap(grid, mx.reshape(rows, width), my.reshape(rows, width), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
        return out.ravel()[:n].reshape(x.shape).astype(np.float64)

    def height(self, x, y) -> np.ndarray:
        p = self.params
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        h = np.zeros(np.broadcast(x, y).shape)
        if p.flat:
            return h
        if p.relief:
            h += p.relief * (value_noise(x, y, p.relief_scale, self._salt) * 2 - 1)
            h += 0.4 * p.relief * (value_noise(x, y, p.relief_scale / 2.7, self._salt + 1) * 2 - 1)
        near = np.minimum(_distance_to_lines(x, self.street_x), _distance_to_lines(y, self.street_y))
        road = near < self.road_half_width
        h += np.where(road, -p.camber * near,
                      -p.camber * self.road_half_width + p.kerb + p.sidewalk_slope * (near - self.road_half_width))
        if p.roughness:
            h += p.roughness * (value_noise(x, y, 2.5, self._salt + 2) * 2 - 1)
        return h

    def vehicle(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(height, pitch, roll) of a vehicle standing at (x, y) heading ``yaw``, from its four wheels.

        Pitch is positive nose up, roll positive with the left side up (radians)."""
        x, y, yaw = (np.asarray(v, np.float64) for v in (x, y, yaw))
        fx, fy = np.cos(yaw), np.sin(yaw)  # forward
        lx, ly = -fy, fx  # left
        a, b = 0.5 * WHEELBASE_M, 0.5 * TRACK_M
        z = {(s, t): self.height(x + s * a * fx + t * b * lx, y + s * a * fy + t * b * ly)
             for s in (1, -1) for t in (1, -1)}
        front = 0.5 * (z[1, 1] + z[1, -1])
        rear = 0.5 * (z[-1, 1] + z[-1, -1])
        left = 0.5 * (z[1, 1] + z[-1, 1])
        right = 0.5 * (z[1, -1] + z[-1, -1])
        return 0.5 * (front + rear), np.arctan2(front - rear, WHEELBASE_M), np.arctan2(left - right, TRACK_M)

    def intersect(self, origin: np.ndarray, direction_xy: np.ndarray, tan_elevation: np.ndarray,
                  max_range: float, iterations: int = 4, tolerance: float = 0.02) -> np.ndarray:
        """Horizontal distance at which rays from ``origin`` (x, y, z) meet the ground; inf where they
        do not within ``max_range`` (rising rays, or grazing ones that do not settle).

        ``direction_xy`` is (..., 2) unit horizontal directions and ``tan_elevation`` (...) the rays'
        slopes. Fixed-point iteration from the flat-ground answer: it converges where the ground's
        slope along the ray is well below the ray's own, which is where a LiDAR beam returns."""
        down = tan_elevation < -1e-6
        slope = np.where(down, -tan_elevation, 1.0)
        z0 = origin[2]
        r = np.where(down, (z0 - self.sample(origin[0], origin[1])) / slope, np.inf)
        r = np.clip(r, 0.0, max_range * 1.5)
        for _ in range(iterations):
            g = self.sample(origin[0] + r * direction_xy[..., 0], origin[1] + r * direction_xy[..., 1])
            r = np.clip((z0 - g) / slope, 0.0, max_range * 1.5)
        g = self.sample(origin[0] + r * direction_xy[..., 0], origin[1] + r * direction_xy[..., 1])
        settled = np.abs(z0 + r * tan_elevation - g) < tolerance
        return np.where(down & settled & (r <= max_range), r, np.inf)


def _distance_to_lines(v: np.ndarray, lines: np.ndarray) -> np.ndarray:
    k = np.clip(np.searchsorted(lines, v), 1, len(lines) - 1)
    return np.minimum(np.abs(v - lines[k - 1]), np.abs(v - lines[k]))
