"""A 2.5D ray-casting camera: one horizontal ray per image column, walls textured per pixel.

Every pixel's texture coordinate comes from the geometry of its own ray, so textures are
perspective-correct and near and far walls show true parallax. Distant walls sample coarser
mip levels. Below the walls is the road (hashed noise, lane markings, sidewalks), above is sky.
Pitch and roll are zero: the world is flat.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from . import textures as tx
from .noise import value_noise
from .raycast import cast
from .world import FRONT, World


@dataclass(frozen=True)
class Camera:
    """A pinhole camera looking along the vehicle's heading, ``mount_height`` metres above the road."""

    width: int = 640
    height: int = 480
    focal_ratio: float = 0.58  # fx / width, KITTI's 81 degree horizontal field of view
    mount_height: float = 1.65
    max_range: float = 150.0

    @property
    def fx(self) -> float:
        return self.focal_ratio * self.width

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.width / 2], [0, self.fx, self.height / 2], [0, 0, 1.0]])


@dataclass
class CameraImage:
    gray: np.ndarray  # uint8 H x W
    labels: np.ndarray  # uint8 H x W, textures.LABEL_NAMES
    depth: np.ndarray  # float32 H x W, along the optical axis, inf for sky
    color: np.ndarray | None = None  # uint8 H x W x 3 BGR


@dataclass(frozen=True)
class Lighting:
    """Illumination of one frame: exposure gain and offset, sun azimuth, sensor noise."""

    gain: float = 1.0
    offset: float = 0.0
    sun_azimuth: float = 0.8
    noise: float = 2.0


class TextureBank:
    """Facade textures made on first sight and kept for the most recently seen buildings."""

    def __init__(self, world: World, capacity: int = 160) -> None:
        self.world = world
        self.capacity = capacity
        self._cache: OrderedDict[tuple[int, int], tx.Texture] = OrderedDict()

    def get(self, building: int, face: int) -> tx.Texture:
        key = (building, face)
        tex = self._cache.get(key)
        if tex is None:
            b = self.world.buildings[building]
            make = tx.facade if face == FRONT else tx.side_wall
            width = b.frontage if face == FRONT else max(b.frontage, b.depth)
            tex = make(self.world.seed, b.seed, b.style, width, b.height)
            self._cache[key] = tex
            if len(self._cache) > self.capacity:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return tex


def render(world: World, bank: TextureBank, camera: Camera, x: float, y: float, yaw: float,
           lighting: Lighting = Lighting(), rng: np.random.Generator | None = None, color: bool = False) -> CameraImage:
    """Render the view from (x, y) heading ``yaw`` (radians, counter-clockwise from east)."""
    import cv2

    W, H, f = camera.width, camera.height, camera.fx
    xn = (np.arange(W) + 0.5 - W / 2) / f
    theta = yaw - np.arctan(xn)  # image x grows to the right, i.e. clockwise
    hits = cast(world.walls, np.array([x, y]), theta, camera.max_range)
    ray_scale = np.sqrt(1 + xn * xn)  # horizontal distance per unit of depth
    z_wall = hits.distance / ray_scale
    yn = ((np.arange(H) + 0.5 - H / 2) / f)[:, None]
    heights = np.where(hits.wall >= 0, world.walls.height[np.maximum(hits.wall, 0)], 0.0)
    with np.errstate(invalid="ignore"):
        hz = camera.mount_height - yn * z_wall[None, :]  # height on the wall seen by each pixel
    on_wall = (hz >= 0) & (hz <= heights[None, :]) & np.isfinite(z_wall)[None, :]

    gray = np.zeros((H, W), np.float32)
    labels = np.full((H, W), tx.SKY, np.uint8)
    depth = np.full((H, W), np.inf, np.float32)
    tint = np.ones((H, W, 3), np.float32) if color else None

    # walls, grouped by wall and mip level
    normal_angle = _outward_normal_angle(world)
    level = np.clip(np.floor(np.log2(np.maximum(tx.DENSITY * z_wall / f, 1.0))), 0, tx.MIP_LEVELS - 1)
    level = np.where(np.isfinite(level), level, 0).astype(np.int64)
    visible = hits.wall >= 0
    keys = hits.wall * tx.MIP_LEVELS + level
    for key in np.unique(keys[visible]):
        cols = np.flatnonzero(visible & (keys == key))
        wall, lvl = divmod(int(key), tx.MIP_LEVELS)
        tex = bank.get(int(world.walls.building[wall]), int(world.walls.face[wall]))
        lvl = min(lvl, len(tex.levels) - 1)
        img = tex.levels[lvl]
        scale = tx.DENSITY / (1 << lvl)
        height = world.walls.height[wall]
        mask = on_wall[:, cols]
        mapx = np.broadcast_to((hits.u[cols] * scale).astype(np.float32), mask.shape)
        mapy = ((height - hz[:, cols]) * scale).astype(np.float32)
        sampled = cv2.remap(img, np.ascontiguousarray(mapx), mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        lab = cv2.remap(tex.labels, np.ascontiguousarray(mapx * (1 << lvl)), mapy * (1 << lvl), cv2.INTER_NEAREST,
                        borderMode=cv2.BORDER_REFLECT)
        shade = 0.75 + 0.35 * max(0.0, np.cos(normal_angle[wall] - lighting.sun_azimuth))
        sub_g = gray[:, cols]
        sub_g[mask] = sampled[mask].astype(np.float32) * shade
        gray[:, cols] = sub_g
        sub_l = labels[:, cols]
        sub_l[mask] = lab[mask]
        labels[:, cols] = sub_l
        if tint is not None:
            sub_t = tint[:, cols]
            sub_t[mask] = tex.tint
            tint[:, cols] = sub_t
    depth[on_wall] = np.broadcast_to(z_wall[None, :], (H, W))[on_wall]

    _ground(world, camera, x, y, theta, ray_scale, yn, on_wall, gray, labels, depth, tint)
    sky = labels == tx.SKY
    if sky.any():
        rows, cols = np.nonzero(sky)
        elev = -yn[rows, 0]
        clouds = value_noise(theta[cols] * 8.0, elev * 12.0, 1.0, world.seed + 3)
        gray[sky] = 185 + 50 * np.clip(elev, 0, 1) + 18 * clouds
        if tint is not None:
            tint[sky] = (1.18, 1.0, 0.82)

    out = gray * lighting.gain + lighting.offset
    if rng is not None and lighting.noise > 0:
        out += rng.normal(0, lighting.noise, out.shape).astype(np.float32)
    gray8 = np.clip(out, 0, 255).astype(np.uint8)
    color8 = np.clip(out[:, :, None] * tint, 0, 255).astype(np.uint8) if tint is not None else None
    return CameraImage(gray8, labels, depth, color8)


def _outward_normal_angle(world: World) -> np.ndarray:
    d = world.walls.p1 - world.walls.p0
    return np.arctan2(-d[:, 0], d[:, 1])


def _ground(world: World, camera: Camera, x: float, y: float, theta: np.ndarray, ray_scale: np.ndarray,
            yn: np.ndarray, on_wall: np.ndarray, gray: np.ndarray, labels: np.ndarray, depth: np.ndarray,
            tint: np.ndarray | None) -> None:
    """Road, sidewalk and lane markings where a pixel's ray meets the ground before any wall."""
    p = world.params
    ground = (yn > 0) & ~on_wall
    rows, cols = np.nonzero(ground)
    if rows.size == 0:
        return
    z = camera.mount_height / yn[rows, 0]
    dist = z * ray_scale[cols]
    gx = x + dist * np.cos(theta[cols])
    gy = y + dist * np.sin(theta[cols])
    dx = _distance_to(world.street_x, gx)
    dy = _distance_to(world.street_y, gy)
    road = np.minimum(dx, dy) < p.road_half_width
    # fine grain fades with distance instead of aliasing into flicker
    fine = np.clip(1.0 - z / 20.0, 0.0, 1.0)
    coarse = value_noise(gx, gy, 0.7, world.seed + 5)
    grain = value_noise(gx, gy, 0.12, world.seed + 6)
    value = np.where(road, 72 + 30 * coarse, 128 + 25 * coarse) + 22 * fine * (grain - 0.5)
    slabs = (~road) & (((np.abs(gx) % 0.6) < 0.04) | ((np.abs(gy) % 0.6) < 0.04))
    value = np.where(slabs, value * 0.8, value)
    curb = (~road) & (np.minimum(dx, dy) < p.road_half_width + 0.2)
    value = np.where(curb, 175, value)
    # dashed centre lines, not inside the intersections
    along_x = (dx < 0.08) & (dy > p.road_half_width) & ((np.abs(gy) % 6.0) < 3.0)
    along_y = (dy < 0.08) & (dx > p.road_half_width) & ((np.abs(gx) % 6.0) < 3.0)
    marking = along_x | along_y
    value = np.where(marking, 215, value)
    gray[rows, cols] = value
    labels[rows, cols] = np.where(marking, tx.MARKING, np.where(road, tx.ROAD, tx.SIDEWALK))
    depth[rows, cols] = z
    if tint is not None:
        tint[rows, cols] = np.where(road[:, None], np.array([1.0, 1.0, 1.0]), np.array([0.95, 1.0, 1.05]))


def _distance_to(lines: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Distance from each value to the nearest of the sorted ``lines``."""
    k = np.clip(np.searchsorted(lines, v), 1, len(lines) - 1)
    return np.minimum(np.abs(v - lines[k - 1]), np.abs(v - lines[k]))
