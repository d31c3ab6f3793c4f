"""Moving traffic: cars that drive along every street in both directions, placed at any instant.

Real LiDAR odometry errs partly because the street moves: an oncoming or crossing car returns
points that agree with each other but not with the buildings, and a scan's points of it are taken
while it moves. Each car keeps to the right-hand lane of its street at its own constant speed, and
after the street's last crossing it comes back at its first. Where a car is at time t follows from
the seed alone, so a frame can be generated in any order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .noise import rng_for
from .props import CAR

LANE_OFFSET_M = 2.0  # right of the centreline: the middle of the lane, clear of the parked cars
SPEED_RANGE_MS = (6.0, 12.0)  # 22 to 43 km/h, city streets
CAR_LENGTH_M = (4.0, 4.8)
CAR_HALF_WIDTH_M = 0.9
CAR_TOP_M = (1.4, 1.6)


@dataclass(frozen=True)
class Cars:
    """Every moving car, one row per car (arrays of equal length)."""

    axis: np.ndarray  # 0: a street along y at x = line; 1: along x at y = line
    line: np.ndarray  # the street's centreline coordinate
    start: np.ndarray  # where the street begins and how long it is (metres along it)
    length: np.ndarray
    direction: np.ndarray  # +1 or -1 along the street's axis
    speed: np.ndarray  # metres per second
    phase: np.ndarray  # metres along the street at t = 0
    half_length: np.ndarray
    top: np.ndarray

    def __len__(self) -> int:
        return int(self.axis.size)

    def centres(self, t: np.ndarray | float, rows: np.ndarray | None = None) -> np.ndarray:
        """The centres (n x 2, world metres) of the cars ``rows`` (all by default) at time ``t``
        (seconds: one for all, or one per row)."""
        r = np.arange(len(self)) if rows is None else np.asarray(rows)
        s = self.start[r] + np.mod(self.phase[r] + self.direction[r] * self.speed[r] * np.asarray(t, float),
                                   self.length[r])
        # right-hand traffic: driving +y the right is +x, driving +x the right is -y
        along_y = self.axis[r] == 0
        across = self.line[r] + np.where(along_y, self.direction[r], -self.direction[r]) * LANE_OFFSET_M
        return np.where(along_y[:, None], np.stack([across, s], 1), np.stack([s, across], 1))

    def boxes(self, t: np.ndarray | float, rows: np.ndarray | None = None) -> np.ndarray:
        """The same cars as street-furniture boxes: ``(kind, centre x, centre y, half size in x,
        half size in y, base, top)`` rows, as ``props.street_props`` gives them."""
        r = np.arange(len(self)) if rows is None else np.asarray(rows)
        centre = self.centres(t, r)
        along_y = self.axis[r] == 0
        hx = np.where(along_y, CAR_HALF_WIDTH_M, self.half_length[r])
        hy = np.where(along_y, self.half_length[r], CAR_HALF_WIDTH_M)
        return np.column_stack([np.full(r.size, CAR, float), centre, hx, hy, np.zeros(r.size), self.top[r]])


def street_traffic(street_x: np.ndarray, street_y: np.ndarray, per_km: float, seed: int) -> Cars:
    """Cars on every street line, ``per_km`` per kilometre in each direction (Poisson-many, spread
    uniformly), with speeds, lengths and heights drawn from the seed."""
    cols: dict[str, list] = {k: [] for k in Cars.__dataclass_fields__}
    for axis, lines, cross in ((0, street_x, street_y), (1, street_y, street_x)):
        start, length = float(cross[0]), float(cross[-1] - cross[0])
        for k, line in enumerate(lines):
            for direction in (-1.0, 1.0):
                rng = rng_for(seed, 70, axis, k, int(direction > 0))
                n = int(rng.poisson(per_km * length / 1000.0)) if per_km > 0 else 0
                cols["axis"] += [axis] * n
                cols["line"] += [float(line)] * n
                cols["start"] += [start] * n
                cols["length"] += [length] * n
                cols["direction"] += [direction] * n
                cols["speed"] += list(rng.uniform(*SPEED_RANGE_MS, n))
                cols["phase"] += list(rng.uniform(0.0, length, n))
                cols["half_length"] += list(rng.uniform(*CAR_LENGTH_M, n) / 2)
                cols["top"] += list(rng.uniform(*CAR_TOP_M, n))
    return Cars(**{k: np.asarray(v, int if k == "axis" else float) for k, v in cols.items()})
