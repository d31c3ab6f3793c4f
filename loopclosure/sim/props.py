"""Street furniture: lamp posts, trees and parked cars along the kerbs, as boxes of vertical walls.

On a street of flat facades, ICP is free to slide along the street; real streets are lined with
poles, trunks and cars that pin the scan down along it. Each street side gets its own mix (trees
on some, parking on others), so streets also differ in what a camera sees.
"""

from __future__ import annotations

import numpy as np

from .noise import rng_for

POLE, TRUNK, CANOPY, CAR = range(4)
PROP_NAMES = ("pole", "trunk", "canopy", "car")
PROP_RANGE_M = 40.0  # beyond this a prop covers under a pixel column and a few LiDAR points: not cast


def street_props(street_x: np.ndarray, street_y: np.ndarray, half_street: float, road_half_width: float,
                 seed: int, tree_probability: float, parking_probability: float, pole_spacing: float):
    """The boxes of every street side between two crossings: ``(kind, centre x, centre y, half size
    in x, half size in y, base, top)`` rows (metres; base and top above the local ground)."""
    rows = []
    for axis, lines, cross in ((0, street_x, street_y), (1, street_y, street_x)):
        for k, c in enumerate(lines):
            for j in range(len(cross) - 1):
                start, end = cross[j] + half_street + 3.0, cross[j + 1] - half_street - 3.0
                if end - start < 6.0:
                    continue
                for side in (-1.0, 1.0):
                    rng = rng_for(seed, 60, axis, k, j, int(side > 0))
                    rows += _side(rng, axis, c, side, start, end, road_half_width, tree_probability,
                                  parking_probability, pole_spacing)
    return np.array(rows, np.float64).reshape(-1, 7)


def _side(rng, axis: int, line: float, side: float, start: float, end: float, road_half: float,
          tree_probability: float, parking_probability: float, pole_spacing: float) -> list:
    out = []

    def put(kind, along, offset, size_along, size_across, base, top):
        # (along, offset) in street coordinates; offset measured from the centreline, signed by side
        across = line + side * offset
        if axis == 0:  # a street along y at x = line
            out.append((kind, across, along, size_across / 2, size_along / 2, base, top))
        else:
            out.append((kind, along, across, size_along / 2, size_across / 2, base, top))

    pos = start + rng.uniform(0, pole_spacing)
    while pos < end:
        put(POLE, pos, road_half + 0.6, 0.25, 0.25, 0.0, rng.uniform(6.0, 8.0))
        pos += pole_spacing * rng.uniform(0.8, 1.2)
    if rng.random() < tree_probability:
        pos = start + rng.uniform(1.0, 6.0)
        while pos < end:
            top = rng.uniform(5.5, 8.5)
            put(TRUNK, pos, road_half + 1.6, 0.4, 0.4, 0.0, 2.6)
            width = rng.uniform(2.5, 3.6)
            put(CANOPY, pos, road_half + 1.6, width, width, 2.6, top)
            pos += rng.uniform(7.0, 11.0)
    if rng.random() < parking_probability:
        pos = start + rng.uniform(0.0, 4.0)
        while pos + 4.4 < end:
            if rng.random() < 0.75:
                put(CAR, pos + 2.2, road_half - 0.05, rng.uniform(4.0, 4.8), 1.8, 0.0, rng.uniform(1.4, 1.6))
            pos += rng.uniform(5.5, 8.0)
    return out


def box_corners(rows: np.ndarray) -> np.ndarray:
    """Counter-clockwise footprints (n x 4 x 2) of the boxes, seen from above."""
    corners = np.empty((len(rows), 4, 2))
    for m, (sx, sy) in enumerate(((-1, -1), (1, -1), (1, 1), (-1, 1))):
        corners[:, m, 0] = rows[:, 1] + sx * rows[:, 3]
        corners[:, m, 1] = rows[:, 2] + sy * rows[:, 4]
    return corners
