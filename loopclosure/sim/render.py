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
from .noise import fractal_image, rng_for, value_noise
from .props import CAR, PROP_RANGE_M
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


# The road's grain: two tiles of incommensurate periods summed, so the pattern never repeats
# within a city (a repeating road texture would be a source of false loop closures).
COARSE_TILE_M, COARSE_PX_PER_M = 89.0, 4.0
FINE_TILE_M, FINE_PX_PER_M = 13.0, 16.0
PAVER_TILE_M = 12.0  # sidewalk slabs of 0.6 m
STREET_LUT_STEP = 0.05  # metres per entry of the distance-to-street lookup tables
GROUND_TEXTURE_RANGE = 300.0  # beyond this the ground is a blur anyway


class TextureBank:
    """Facade textures made on first sight and kept for the most recently seen buildings; road tiles."""

    def __init__(self, world: World, capacity: int = 160) -> None:
        self.world = world
        self.capacity = capacity
        self._cache: OrderedDict[tuple[int, int], tx.Texture] = OrderedDict()
        r = rng_for(world.seed, 50)
        n = int(COARSE_TILE_M * COARSE_PX_PER_M)
        self.coarse = (0.5 + 0.5 * fractal_image(r, (n, n), (3, 1), (0.8, 0.2))).astype(np.float32)
        n = int(FINE_TILE_M * FINE_PX_PER_M)
        self.fine = fractal_image(r, (n, n), (2, 1), (0.6, 0.4)).astype(np.float32)
        n = int(PAVER_TILE_M * FINE_PX_PER_M)
        yy, xx = np.mgrid[0:n, 0:n]
        slab = int(0.6 * FINE_PX_PER_M)
        joints = ((yy % slab) == 0) | ((xx % slab) == 0)
        shade = rng_for(world.seed, 51).uniform(-0.15, 0.15, (n // slab + 1, n // slab + 1))[yy // slab, xx // slab]
        grain = self.fine[np.arange(n) % self.fine.shape[0]][:, np.arange(n) % self.fine.shape[1]]
        self.pavers = (np.where(joints, -0.5, shade) + 0.2 * grain).astype(np.float32)
        self.street_x = _street_lut(world.street_x)
        self.street_y = _street_lut(world.street_y)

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
    W, H, f = camera.width, camera.height, camera.fx
    xn = (np.arange(W) + 0.5 - W / 2) / f
    theta = yaw - np.arctan(xn)  # image x grows to the right, i.e. clockwise
    hits = cast(world.walls, np.array([x, y]), theta, camera.max_range, np.array([np.cos(yaw), np.sin(yaw)]))
    ray_scale = np.sqrt(1 + xn * xn)  # horizontal distance per unit of depth
    z_wall = (hits.distance / ray_scale).astype(np.float32)
    yn = ((np.arange(H) + 0.5 - H / 2) / f).astype(np.float32)
    horizon = int(np.searchsorted(yn, 0.0, side="right"))  # rows >= horizon look down at the ground

    gray = np.empty((H, W), np.float32)
    labels = np.empty((H, W), np.uint8)
    depth = np.full((H, W), np.inf, np.float32)
    tint = np.ones((H, W, 3), np.float32) if color else None
    _sky(world, theta, yn[:horizon], gray[:horizon], labels[:horizon], tint)
    _ground(world, bank, camera, x, y, theta, ray_scale, yn[horizon:], gray[horizon:], labels[horizon:],
            depth[horizon:], tint[horizon:] if tint is not None else None)
    _walls(world, bank, camera, hits, z_wall, yn, lighting, gray, labels, depth, tint)
    _props(world, camera, x, y, yaw, theta, ray_scale, hits.distance, yn, lighting, gray, labels, depth, tint)

    out = gray * np.float32(lighting.gain) + np.float32(lighting.offset)
    if rng is not None and lighting.noise > 0:
        out += rng.standard_normal(out.shape, dtype=np.float32) * np.float32(lighting.noise)
    np.clip(out, 0, 255, out=out)
    gray8 = out.astype(np.uint8)
    color8 = np.clip(out[:, :, None] * tint, 0, 255).astype(np.uint8) if tint is not None else None
    return CameraImage(gray8, labels, depth, color8)


def _walls(world: World, bank: TextureBank, camera: Camera, hits, z_wall: np.ndarray, yn: np.ndarray,
           lighting: Lighting, gray: np.ndarray, labels: np.ndarray, depth: np.ndarray, tint: np.ndarray | None) -> None:
    """Texture every run of image columns that sees one wall at one mip level."""
    import cv2

    f = camera.fx
    level = np.zeros(z_wall.shape, np.int64)
    seen = hits.wall >= 0
    level[seen] = np.clip(np.floor(np.log2(np.maximum(tx.DENSITY * z_wall[seen] / f, 1.0))), 0, tx.MIP_LEVELS - 1)
    keys = np.where(seen, hits.wall * tx.MIP_LEVELS + level, -1)
    edges = np.flatnonzero(np.diff(keys)) + 1
    starts = np.concatenate([[0], edges])
    ends = np.concatenate([edges, [keys.size]])
    normal_angle = _outward_normal_angle(world)
    h_cam = camera.mount_height
    for a, b in zip(starts, ends):
        if keys[a] < 0:
            continue
        wall, lvl = divmod(int(keys[a]), tx.MIP_LEVELS)
        height = float(world.walls.height[wall])
        z = z_wall[a:b]
        # rows that can see this wall: from its top edge down to where it meets the road
        top = int(np.searchsorted(yn, (h_cam - height) / z.max(), side="left"))
        bottom = int(np.searchsorted(yn, h_cam / z.min(), side="right"))
        if bottom <= top:
            continue
        tex = bank.get(int(world.walls.building[wall]), int(world.walls.face[wall]))
        lvl = min(lvl, len(tex.levels) - 1)
        scale = np.float32(tx.DENSITY / (1 << lvl))
        hz = np.float32(h_cam) - yn[top:bottom, None] * z[None, :]
        mask = (hz >= 0) & (hz <= height)
        mapy = (np.float32(height) - hz) * scale
        mapx = np.ascontiguousarray(np.broadcast_to(hits.u[a:b].astype(np.float32) * scale, mask.shape))
        sampled = cv2.remap(tex.levels[lvl], mapx, mapy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        up = np.float32(1 << lvl)
        lab = cv2.remap(tex.labels, mapx * up, mapy * up, cv2.INTER_NEAREST, borderMode=cv2.BORDER_REFLECT)
        shade = np.float32(0.75 + 0.35 * max(0.0, np.cos(normal_angle[wall] - lighting.sun_azimuth)))
        np.copyto(gray[top:bottom, a:b], sampled.astype(np.float32) * shade, where=mask)
        np.copyto(labels[top:bottom, a:b], lab, where=mask)
        np.copyto(depth[top:bottom, a:b], np.broadcast_to(z[None, :], mask.shape), where=mask)
        if tint is not None:
            np.copyto(tint[top:bottom, a:b], np.array(tex.tint, np.float32), where=mask[:, :, None])


# grey level and colour of each kind of street furniture (props.POLE, TRUNK, CANOPY, CAR)
PROP_GREY = np.array([95.0, 70.0, 85.0, 120.0], np.float32)
PROP_TINT = np.array([(1.0, 1.0, 1.0), (0.8, 0.9, 1.1), (0.7, 1.15, 0.75), (1.0, 1.0, 1.0)], np.float32)


def _props(world: World, camera: Camera, x: float, y: float, yaw: float, theta: np.ndarray, ray_scale: np.ndarray,
           wall_distance: np.ndarray, yn: np.ndarray, lighting: Lighting, gray: np.ndarray, labels: np.ndarray,
           depth: np.ndarray, tint: np.ndarray | None) -> None:
    """Street furniture in front of the walls: each column shows the nearest prop's vertical extent,
    flat-shaded by its kind and its face's angle to the sun, with a per-object brightness."""
    hits = cast(world.props, np.array([x, y]), theta, PROP_RANGE_M, np.array([np.cos(yaw), np.sin(yaw)]))
    front = (hits.wall >= 0) & (hits.distance < wall_distance)
    if not front.any():
        return
    cols = np.flatnonzero(front)
    wall = hits.wall[cols]
    z = (hits.distance[cols] / ray_scale[cols]).astype(np.float32)
    h = np.float32(camera.mount_height)
    hz = h - yn[:, None] * z[None, :]  # height above the road of each row, at the prop's depth
    mask = (hz >= world.props.base[wall][None, :]) & (hz <= world.props.height[wall][None, :])
    kind = world.props.face[wall]
    d = world.props.p1[wall] - world.props.p0[wall]
    sun = 0.75 + 0.35 * np.maximum(0.0, np.cos(np.arctan2(-d[:, 0], d[:, 1]) - lighting.sun_azimuth))
    own = 0.85 + 0.3 * ((world.props.building[wall] * 2654435761) % 997) / 997.0
    value = (PROP_GREY[kind] * sun * own).astype(np.float32)
    # a car's windows are darker than its body
    glass = (kind == CAR)[None, :] & (hz > 0.95)
    shade = np.where(glass, np.float32(0.45), np.float32(1.0)) * value[None, :]
    sub_gray = gray[:, cols]
    np.copyto(sub_gray, shade, where=mask)
    gray[:, cols] = sub_gray
    sub_labels = labels[:, cols]
    np.copyto(sub_labels, np.uint8(tx.PROP), where=mask)
    labels[:, cols] = sub_labels
    sub_depth = depth[:, cols]
    np.copyto(sub_depth, np.broadcast_to(z[None, :], mask.shape), where=mask)
    depth[:, cols] = sub_depth
    if tint is not None:
        sub_tint = tint[:, cols]
        np.copyto(sub_tint, np.broadcast_to(PROP_TINT[kind][None], sub_tint.shape), where=mask[:, :, None])
        tint[:, cols] = sub_tint


def _sky(world: World, theta: np.ndarray, yn: np.ndarray, gray: np.ndarray, labels: np.ndarray,
         tint: np.ndarray | None) -> None:
    """Sky above the horizon: brighter overhead, soft clouds fixed to the compass (computed coarsely)."""
    import cv2

    labels[:] = tx.SKY
    if yn.size == 0:
        return
    h, w = gray.shape
    ch, cw = max(2, h // 8), max(2, w // 8)
    el = -yn[np.linspace(0, h - 1, ch).astype(int)]
    th = theta[np.linspace(0, w - 1, cw).astype(int)]
    clouds = value_noise(th[None, :] * 8.0, el[:, None] * 12.0, 1.0, world.seed + 3)
    clouds = cv2.resize(clouds.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    gray[:] = 185 + 50 * np.clip(-yn, 0, 1)[:, None] + 18 * clouds
    if tint is not None:
        tint[: h] = (1.18, 1.0, 0.82)


def _ground(world: World, bank: TextureBank, camera: Camera, x: float, y: float, theta: np.ndarray,
            ray_scale: np.ndarray, yn: np.ndarray, gray: np.ndarray, labels: np.ndarray, depth: np.ndarray,
            tint: np.ndarray | None) -> None:
    """Road, sidewalk, curbs and lane markings below the horizon (walls are drawn over them after)."""
    if yn.size == 0:
        return
    p = world.params
    z = (camera.mount_height / yn).astype(np.float32)  # depth of each ground row
    # texture lookups only need the ground point relative to the camera, within the table's reach
    dist = np.minimum(z, np.float32(GROUND_TEXTURE_RANGE))[:, None] * ray_scale.astype(np.float32)[None, :]
    rx = dist * np.cos(theta).astype(np.float32)[None, :]
    ry = dist * np.sin(theta).astype(np.float32)[None, :]
    ix = ((rx + np.float32(x - bank.street_x.origin)) * np.float32(1.0 / STREET_LUT_STEP)).astype(np.int32)
    iy = ((ry + np.float32(y - bank.street_y.origin)) * np.float32(1.0 / STREET_LUT_STEP)).astype(np.int32)
    dx = np.take(bank.street_x.table, ix, mode="clip")
    dy = np.take(bank.street_y.table, iy, mode="clip")
    near = np.minimum(dx, dy)
    road = near < p.road_half_width
    coarse = _tile(bank.coarse, COARSE_TILE_M, COARSE_PX_PER_M, x, y, rx, ry)
    fine = _tile(bank.fine, FINE_TILE_M, FINE_PX_PER_M, x, y, rx, ry)
    pavers = _tile(bank.pavers, PAVER_TILE_M, FINE_PX_PER_M, x, y, rx, ry)
    fade = np.clip(1.0 - z / 20.0, 0.0, 1.0)[:, None]  # fine grain fades out instead of aliasing into flicker
    value = np.where(road, 72 + 14 * fade * fine, 128 + 40 * fade * pavers) + 30 * coarse
    curb = (~road) & (near < p.road_half_width + 0.2)
    value[curb] = 175
    # dashed centre lines, not inside the intersections
    marking = (((dx < 0.08) & (dy > p.road_half_width) & np.take(bank.street_y.dash, iy, mode="clip"))
               | ((dy < 0.08) & (dx > p.road_half_width) & np.take(bank.street_x.dash, ix, mode="clip")))
    value[marking] = 215
    gray[:] = value
    labels[:] = np.where(marking, tx.MARKING, np.where(road, tx.ROAD, tx.SIDEWALK))
    depth[:] = z[:, None]
    if tint is not None:
        tint[~road] = (0.95, 1.0, 1.05)


def _tile(tile: np.ndarray, period_m: float, px_per_m: float, x: float, y: float, rx: np.ndarray,
          ry: np.ndarray) -> np.ndarray:
    """Sample a wrapping ground tile at camera-relative ground points (small map values for remap)."""
    import cv2

    ox = np.float32((x % period_m) * px_per_m)
    oy = np.float32((y % period_m) * px_per_m)
    s = np.float32(px_per_m)
    return cv2.remap(tile, rx * s + ox, ry * s + oy, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def _outward_normal_angle(world: World) -> np.ndarray:
    d = world.walls.p1 - world.walls.p0
    return np.arctan2(-d[:, 0], d[:, 1])


@dataclass
class _StreetLut:
    origin: float
    table: np.ndarray  # distance to the nearest street line, every STREET_LUT_STEP metres
    dash: np.ndarray  # whether a dashed centre line is painted at this coordinate (3 m on, 3 m off)


def _street_lut(lines: np.ndarray, margin: float = 400.0) -> _StreetLut:
    origin = float(lines[0] - margin)
    v = origin + np.arange(int((lines[-1] - lines[0] + 2 * margin) / STREET_LUT_STEP) + 1) * STREET_LUT_STEP
    k = np.clip(np.searchsorted(lines, v), 1, len(lines) - 1)
    table = np.minimum(np.abs(v - lines[k - 1]), np.abs(v - lines[k])).astype(np.float32)
    return _StreetLut(origin, table, np.mod(v, 6.0) < 3.0)
