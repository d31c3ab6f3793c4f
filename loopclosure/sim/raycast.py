"""Horizontal rays against the world's vertical walls, all rays and nearby walls at once."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .world import Walls


@dataclass
class Hits:
    """Nearest wall along each ray: distance (inf for none), wall row, and metres along the wall."""

    distance: np.ndarray
    wall: np.ndarray  # -1 where nothing was hit
    u: np.ndarray


def nearby_walls(walls: Walls, origin: np.ndarray, max_range: float) -> np.ndarray:
    """Rows of the walls that can lie within ``max_range`` of ``origin``."""
    d = walls.mid - origin
    reach = max_range + walls.half_length
    return np.flatnonzero(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] <= reach * reach)


def cast(walls: Walls, origin: np.ndarray, angles: np.ndarray, max_range: float,
         forward: np.ndarray | None = None) -> Hits:
    """Cast one horizontal ray per angle (radians, counter-clockwise from east) from ``origin``.

    With ``forward`` (a unit vector; every ray must point into its half-plane), walls wholly
    behind the origin are skipped.
    """
    rows = nearby_walls(walls, origin, max_range)
    if forward is not None and rows.size:
        ahead = ((walls.p0[rows] - origin) @ forward > 0) | ((walls.p1[rows] - origin) @ forward > 0)
        rows = rows[ahead]
    n = angles.shape[0]
    if rows.size == 0:
        return Hits(np.full(n, np.inf), np.full(n, -1), np.zeros(n))
    r = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # n x 2
    p0 = walls.p0[rows]
    d = walls.p1[rows] - p0  # m x 2
    q = p0 - origin  # m x 2
    denom = r[:, :1] * d[None, :, 1] - r[:, 1:] * d[None, :, 0]  # n x m: cross(r, d)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (q[None, :, 0] * d[None, :, 1] - q[None, :, 1] * d[None, :, 0]) / denom
        s = (q[None, :, 0] * r[:, 1:] - q[None, :, 1] * r[:, :1]) / denom
    # only walls seen from outside (ray against the outward normal), so the inside of a footprint never shows
    valid = (t > 1e-6) & (s >= 0) & (s <= 1) & (denom < 0) & (t <= max_range)
    t = np.where(valid, t, np.inf)
    best = np.argmin(t, axis=1)
    dist = t[np.arange(n), best]
    hit = np.isfinite(dist)
    wall = np.where(hit, rows[best], -1)
    u = np.where(hit, s[np.arange(n), best] * walls.length[np.maximum(wall, 0)], 0.0)
    return Hits(dist, wall, u)
