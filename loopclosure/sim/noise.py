"""Deterministic noise: seeded generators per entity, and lattice value noise hashed from coordinates.

The hashed noise needs no stored texture, so the ground of an unbounded world never repeats.
"""

from __future__ import annotations

import numpy as np


def rng_for(*keys: int) -> np.random.Generator:
    """A generator that depends only on the integer keys (world seed, entity id, ...)."""
    return np.random.default_rng(np.random.SeedSequence([int(k) & 0xFFFFFFFF for k in keys]))


def _hash(ix: np.ndarray, iy: np.ndarray, salt: int) -> np.ndarray:
    """A uniform value in [0, 1) per integer lattice point (a 32-bit integer hash)."""
    h = (ix.astype(np.int64) * 374761393 + iy.astype(np.int64) * 668265263 + salt * 2246822519) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF).astype(np.float32) / np.float32(1 << 24)


def value_noise(x: np.ndarray, y: np.ndarray, cell: float, salt: int) -> np.ndarray:
    """Smooth value noise in [0, 1) at world points (x, y) on a lattice of ``cell`` metres."""
    gx = np.asarray(x, np.float64) / cell
    gy = np.asarray(y, np.float64) / cell
    ix = np.floor(gx)
    iy = np.floor(gy)
    fx = (gx - ix).astype(np.float32)
    fy = (gy - iy).astype(np.float32)
    fx = fx * fx * (3 - 2 * fx)  # smoothstep: no visible lattice seams
    fy = fy * fy * (3 - 2 * fy)
    ix = ix.astype(np.int64)
    iy = iy.astype(np.int64)
    a = _hash(ix, iy, salt)
    b = _hash(ix + 1, iy, salt)
    c = _hash(ix, iy + 1, salt)
    d = _hash(ix + 1, iy + 1, salt)
    return (a + (b - a) * fx) * (1 - fy) + (c + (d - c) * fx) * fy


def fractal_image(rng: np.random.Generator, shape: tuple[int, int], scales: tuple[int, ...],
                  weights: tuple[float, ...]) -> np.ndarray:
    """Multi-scale noise image in about [-1, 1]: random grids of ``scale`` pixels, resized bicubically."""
    import cv2

    h, w = shape
    out = np.zeros(shape, np.float32)
    for scale, weight in zip(scales, weights):
        gh, gw = max(2, h // scale + 2), max(2, w // scale + 2)
        grid = rng.uniform(-1, 1, (gh, gw)).astype(np.float32)
        out += weight * cv2.resize(grid, (gw * scale, gh * scale), interpolation=cv2.INTER_CUBIC)[:h, :w]
    return out
