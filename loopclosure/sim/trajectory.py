"""The vehicle's drive: a route of laps around blocks, smoothed into lanes, timed with a speed profile.

Laps around a block come back to where they started in the same direction, and two laps of
the same orientation around neighbouring blocks drive their shared street in opposite
directions, so a long drive revisits streets both ways. The vehicle keeps to the right lane,
slows for corners (lateral acceleration limit) and accelerates and brakes within limits.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .noise import rng_for, value_noise
from .world import World

Node = tuple[int, int]


@dataclass(frozen=True)
class DriveParams:
    fps: float = 10.0
    max_speed: float = 9.0  # m/s (32 km/h, a city street)
    lateral_accel: float = 2.0  # m/s^2 in corners
    accel: float = 1.2
    decel: float = 2.0
    lane_offset: float = 2.0  # right of the centreline
    wander: float = 0.3  # slow lateral drift within the lane, metres
    right_turn_radius: float = 6.0
    left_turn_radius: float = 9.0
    repeat_probability: float = 0.35  # drive a lap twice
    transfer_probability: float = 0.3  # drive on to another corner instead of starting a lap


def plan_route(world: World, length: float, seed: int, params: DriveParams) -> list[Node]:
    """Intersections to drive through, at least ``length`` metres of centreline, with no U-turns."""
    rng = rng_for(seed, 20)
    nx, ny = world.nodes_shape
    node: Node = (int(rng.integers(1, max(2, nx - 1))), int(rng.integers(1, max(2, ny - 1))))
    route = [node]
    total = 0.0

    def step_to(nxt: Node) -> None:
        nonlocal total
        total += float(np.linalg.norm(world.node_xy(nxt) - world.node_xy(route[-1])))
        route.append(nxt)

    while total < length:
        prev = route[-2] if len(route) > 1 else None
        laps = [lap for lap in _laps_from(world, route[-1]) if lap[1] != prev]
        if laps and rng.random() >= params.transfer_probability:
            lap = laps[int(rng.integers(len(laps)))]
            for _ in range(2 if rng.random() < params.repeat_probability else 1):
                for nxt in lap[1:]:
                    step_to(nxt)
        else:
            options = [n for n in world.neighbours(route[-1]) if n != prev]
            step_to(options[int(rng.integers(len(options)))])
    return route


def _laps_from(world: World, node: Node) -> list[list[Node]]:
    """Every lap around a block that has ``node`` as a corner, both orientations, from node back to node."""
    nx, ny = world.nodes_shape
    i, j = node
    laps = []
    for bx in (i - 1, i):
        for by in (j - 1, j):
            if 0 <= bx < nx - 1 and 0 <= by < ny - 1:
                ring = [(bx, by), (bx + 1, by), (bx + 1, by + 1), (bx, by + 1)]
                k = ring.index(node)
                ccw = ring[k:] + ring[:k]
                laps.append(ccw + [node])
                laps.append([node] + ccw[:0:-1] + [node])
    return laps


def _lane_polyline(world: World, route: list[Node], offset: float) -> tuple[np.ndarray, np.ndarray]:
    """Corner points of the right lane and the turn sign at each (+1 left, -1 right, 0 straight)."""
    pts = np.array([world.node_xy(n) for n in route], float)
    d = np.diff(pts, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    right = np.stack([d[:, 1], -d[:, 0]], axis=1)
    corners = [pts[0] + right[0] * offset]
    turns = [0.0]
    for k in range(1, len(pts) - 1):
        a, b = d[k - 1], d[k]
        cross = a[0] * b[1] - a[1] * b[0]
        if abs(cross) < 1e-9:
            corners.append(pts[k] + right[k] * offset)
            turns.append(0.0)
        else:  # perpendicular streets: the lanes' offset lines meet here
            corners.append(pts[k] + (right[k - 1] + right[k]) * offset)
            turns.append(float(np.sign(cross)))
    corners.append(pts[-1] + right[-1] * offset)
    turns.append(0.0)
    return np.array(corners), np.array(turns)


def _dense_path(corners: np.ndarray, turns: np.ndarray, params: DriveParams, ds: float):
    """Samples every ``ds`` metres of the lane with corners filleted by arcs: x, y, curvature."""
    pieces_xy, pieces_k = [], []
    start = corners[0]
    for k in range(1, len(corners)):
        end = corners[k]
        a = end - start
        seg_len = float(np.linalg.norm(a))
        if seg_len < 1e-9:
            continue
        a /= seg_len
        radius, tangent = 0.0, 0.0
        if k < len(corners) - 1 and turns[k] != 0:
            radius = params.left_turn_radius if turns[k] > 0 else params.right_turn_radius
            tangent = radius  # a right angle: the arc starts one radius before the corner
        stop = end - a * tangent
        n = max(1, int(np.linalg.norm(stop - start) / ds))
        f = np.arange(n)[:, None] / n
        pieces_xy.append(start + (stop - start) * f)
        pieces_k.append(np.zeros(n))
        if tangent:
            b = corners[k + 1] - end
            b /= np.linalg.norm(b)
            left = np.array([-a[1], a[0]]) * turns[k]
            centre = stop + left * radius
            phi = np.arange(max(1, int(0.5 * np.pi * radius / ds))) / max(1, int(0.5 * np.pi * radius / ds)) * 0.5 * np.pi
            v0 = stop - centre
            c, s = np.cos(phi * turns[k]), np.sin(phi * turns[k])
            pieces_xy.append(centre + np.stack([v0[0] * c - v0[1] * s, v0[0] * s + v0[1] * c], axis=1))
            pieces_k.append(np.full(len(phi), 1.0 / radius))
            start = end + b * tangent
        else:
            start = stop
    return np.concatenate(pieces_xy), np.concatenate(pieces_k)


@dataclass
class Trajectory:
    """Per-frame time and planar pose of the vehicle (the camera and LiDAR ride on it)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray  # heading, radians counter-clockwise from east (unwrapped)
    speed: np.ndarray
    fps: float

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def yaw_rate(self) -> np.ndarray:
        return np.gradient(self.yaw, self.t)


def drive(world: World, frames: int, seed: int, params: DriveParams | None = None) -> Trajectory:
    """A drive of ``frames`` frames at ``params.fps`` through ``world``."""
    p = params or DriveParams()
    needed = frames / p.fps * p.max_speed + 200.0
    route = plan_route(world, needed, seed, p)
    corners, turns = _lane_polyline(world, route, p.lane_offset)
    ds = 0.05
    xy, kappa = _dense_path(corners, turns, p, ds)
    s = np.arange(len(xy)) * ds
    # lateral wander: a smooth offset along the path, different on every pass
    d = np.gradient(xy, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1)
    xy = xy + normal * (p.wander * (2 * value_noise(s, np.zeros_like(s), 25.0, seed) - 1))[:, None]
    # speed: each straight has its own cruise speed; corners are capped by lateral acceleration
    cruise = p.max_speed * (0.8 + 0.2 * value_noise(s, np.ones_like(s), 120.0, seed + 1))
    v = np.minimum(cruise, np.sqrt(p.lateral_accel / np.maximum(kappa, 1e-6)))
    v[0] = 0.5
    # acceleration limit forwards, braking limit backwards: v[i]^2 <= v[i-1]^2 + 2 a ds is a running
    # minimum of v[k]^2 + 2 a ds (i - k) over k <= i
    k = np.arange(len(v))
    w = np.minimum.accumulate(v * v - 2 * p.accel * ds * k) + 2 * p.accel * ds * k
    w = (np.minimum.accumulate(w[::-1] - 2 * p.decel * ds * k) + 2 * p.decel * ds * k)[::-1]
    v = np.sqrt(w)
    t_path = np.concatenate([[0.0], np.cumsum(ds / (0.5 * (v[1:] + v[:-1])))])
    t = np.arange(frames) / p.fps
    if t[-1] > t_path[-1]:
        raise ValueError("route too short for the requested frames")
    heading = np.unwrap(np.arctan2(np.gradient(xy[:, 1]), np.gradient(xy[:, 0])))
    return Trajectory(t=t, x=np.interp(t, t_path, xy[:, 0]), y=np.interp(t, t_path, xy[:, 1]),
                      yaw=np.interp(t, t_path, heading), speed=np.interp(t, t_path, v), fps=p.fps)
