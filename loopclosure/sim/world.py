"""A procedural city: an irregular street grid whose blocks are lined with buildings.

The description is small (street lines and building rectangles, a few kB); facade textures are
made from each building's seed only when a camera sees it (see ``textures``).
World frame: x east, y north, z up, metres.
"""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass, field

import numpy as np

from .ground import Ground, GroundParams
from .noise import rng_for
from .props import box_corners, street_props
from .traffic import Cars, street_traffic

FRONT, SIDE = 0, 1  # which texture of its building a wall shows


@dataclass(frozen=True)
class WorldParams:
    """The knobs of the city generator (all lengths in metres)."""

    blocks_x: int = 6
    blocks_y: int = 6
    block_min: float = 42.0
    block_max: float = 75.0
    half_street: float = 8.0  # centreline to facade line: 5 m of road and 3 m of sidewalk
    road_half_width: float = 5.0
    frontage_min: float = 8.0
    frontage_max: float = 24.0
    height_min: float = 8.0
    height_max: float = 28.0
    depth: float = 14.0
    alley_probability: float = 0.15
    styles: int = 6  # shared facade styles: buildings of one style look alike (perceptual aliasing)
    posters: int = 8  # a small shared poster library, reused across the city
    ground: GroundParams = field(default_factory=GroundParams)
    pole_spacing: float = 30.0  # metres between lamp posts along a kerb
    tree_probability: float = 0.5  # of a street side between two crossings being lined with trees
    parking_probability: float = 0.4  # of a street side having cars parked along it
    # moving cars per kilometre of street in each direction: light city traffic, about one every
    # 80 m of lane (0: a street with no one else on it)
    traffic_per_km: float = 12.0


@dataclass
class Building:
    id: int
    seed: int
    style: int
    frontage: float  # width of the front facade
    depth: float
    height: float
    corners: np.ndarray  # 4 x 2, counter-clockwise footprint starting at the front facade's left end


@dataclass
class Walls:
    """Every wall as a vertical segment; arrays of equal length, one row per wall.

    Walls run counter-clockwise around their footprint, so a viewer outside sees ``p0`` on
    the left and the texture coordinate ``u`` grows left to right.
    """

    p0: np.ndarray  # W x 2
    p1: np.ndarray  # W x 2
    height: np.ndarray  # W
    building: np.ndarray  # W, index into World.buildings
    face: np.ndarray  # W, FRONT or SIDE (for props: the kind, ``props.POLE`` ...)
    base: np.ndarray | None = None  # W, height of the bottom edge above the ground (None: on the ground)
    length: np.ndarray = field(init=False)
    mid: np.ndarray = field(init=False)
    half_length: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        if self.base is None:
            self.base = np.zeros(len(self.height))
        self.length = np.linalg.norm(self.p1 - self.p0, axis=1)
        self.mid = 0.5 * (self.p0 + self.p1)
        self.half_length = 0.5 * self.length

    def __len__(self) -> int:
        return int(self.p0.shape[0])


class World:
    """Streets (centreline coordinates along x and y) and the buildings of every block."""

    def __init__(self, seed: int = 0, params: WorldParams | None = None) -> None:
        self.seed = int(seed)
        self.params = p = params or WorldParams()
        rng = rng_for(self.seed, 1)
        self.street_x = np.concatenate([[0.0], np.cumsum(rng.uniform(p.block_min, p.block_max, p.blocks_x)
                                                          + 2 * p.half_street)])
        self.street_y = np.concatenate([[0.0], np.cumsum(rng.uniform(p.block_min, p.block_max, p.blocks_y)
                                                          + 2 * p.half_street)])
        self.buildings: list[Building] = []
        # one ring of blocks beyond the outer streets, so that no street looks out onto nothing
        for bx in range(-1, p.blocks_x + 1):
            for by in range(-1, p.blocks_y + 1):
                self._fill_block(bx, by)
        self.walls = self._walls()
        self.ground = Ground(p.ground, self.street_x, self.street_y, p.road_half_width, self.seed)
        self.props = self._props()
        self.traffic: Cars = street_traffic(self.street_x, self.street_y, p.traffic_per_km, self.seed)

    # --- the street graph ---------------------------------------------------------------

    @property
    def nodes_shape(self) -> tuple[int, int]:
        return len(self.street_x), len(self.street_y)

    def node_xy(self, node: tuple[int, int]) -> np.ndarray:
        return np.array([self.street_x[node[0]], self.street_y[node[1]]])

    def neighbours(self, node: tuple[int, int]) -> list[tuple[int, int]]:
        nx, ny = self.nodes_shape
        i, j = node
        out = [(i + di, j + dj) for di, dj in ((1, 0), (0, 1), (-1, 0), (0, -1))]
        return [(a, b) for a, b in out if 0 <= a < nx and 0 <= b < ny]

    # --- buildings ------------------------------------------------------------------------

    def _fill_block(self, bx: int, by: int) -> None:
        p = self.params
        rng = rng_for(self.seed, 2, bx, by)
        x0, x1 = _block_span(self.street_x, bx, p.half_street, p.depth)
        y0, y1 = _block_span(self.street_y, by, p.half_street, p.depth)
        d = min(p.depth, 0.5 * (y1 - y0) - 1.0, 0.5 * (x1 - x0) - 1.0)
        # South and north sides span the whole block; east and west sides fill between them.
        # Each side as (origin, unit direction along the facade, inward normal, length).
        sides = [
            (np.array([x0, y0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), x1 - x0),
            (np.array([x1, y1]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]), x1 - x0),
            (np.array([x1, y0 + d]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), (y1 - y0) - 2 * d),
            (np.array([x0, y1 - d]), np.array([0.0, -1.0]), np.array([1.0, 0.0]), (y1 - y0) - 2 * d),
        ]
        for origin, along, inward, length in sides:
            pos = 0.0
            while length - pos > 3.0:
                frontage = min(rng.uniform(p.frontage_min, p.frontage_max), length - pos)
                if length - pos - frontage < p.frontage_min * 0.6:
                    frontage = length - pos  # no sliver at the end of the side
                setback = rng.choice([0.0, 0.0, rng.uniform(0.5, 2.0)])
                gap = rng.uniform(2.0, 4.0) if rng.random() < p.alley_probability else 0.0
                a = origin + along * (pos + gap * 0.5) + inward * setback
                width = frontage - gap
                if width > 3.0:
                    depth = d - setback
                    # counter-clockwise footprint seen from above: front facade left end first
                    corners = np.array([a, a + along * width, a + along * width + inward * depth, a + inward * depth])
                    if _signed_area(corners) < 0:
                        corners = corners[[1, 0, 3, 2]]
                    bid = len(self.buildings)
                    self.buildings.append(Building(
                        id=bid, seed=int(rng.integers(1 << 31)), style=int(rng.integers(p.styles)),
                        frontage=float(width), depth=float(depth),
                        height=float(rng.uniform(p.height_min, p.height_max)), corners=corners))
                pos += frontage

    def _walls(self) -> Walls:
        p0, p1, height, building, face = [], [], [], [], []
        for b in self.buildings:
            c = b.corners
            for k in range(4):
                p0.append(c[k])
                p1.append(c[(k + 1) % 4])
                height.append(b.height)
                building.append(b.id)
                face.append(FRONT if k == 0 else SIDE)
        return Walls(np.array(p0), np.array(p1), np.array(height), np.array(building), np.array(face))

    def _props(self) -> Walls:
        p = self.params
        rows = street_props(self.street_x, self.street_y, p.half_street, p.road_half_width, self.seed,
                            p.tree_probability, p.parking_probability, p.pole_spacing)
        return _box_walls(rows, np.arange(len(rows)))

    def with_cars(self, boxes: np.ndarray, cars: np.ndarray) -> "World":
        """This world with moving cars in it: ``boxes`` (rows as ``Cars.boxes`` gives) of the cars
        ``cars`` (their rows in ``traffic``). Everything else is shared, not copied."""
        if len(boxes) == 0:
            return self
        moving = _box_walls(boxes, len(self.props) // 4 + np.asarray(cars))  # own object ids after the props'
        out = copy.copy(self)
        s = self.props
        out.props = Walls(np.concatenate([s.p0, moving.p0]), np.concatenate([s.p1, moving.p1]),
                          np.concatenate([s.height, moving.height]), np.concatenate([s.building, moving.building]),
                          np.concatenate([s.face, moving.face]), np.concatenate([s.base, moving.base]))
        return out

    def bounds(self) -> tuple[float, float, float, float]:
        return float(self.street_x[0]), float(self.street_x[-1]), float(self.street_y[0]), float(self.street_y[-1])

    def describe(self) -> dict:
        """The few numbers that rebuild this world."""
        return {"seed": self.seed, "params": asdict(self.params), "buildings": len(self.buildings),
                "walls": len(self.walls), "props": len(self.props) // 4, "cars": len(self.traffic)}


def _box_walls(rows: np.ndarray, ids: np.ndarray) -> Walls:
    """The four walls of each box row (``props.street_props``' layout), object ``ids[k]`` for row k."""
    corners = box_corners(rows)
    k = np.arange(4)
    return Walls(p0=corners[:, k].reshape(-1, 2), p1=corners[:, (k + 1) % 4].reshape(-1, 2),
                 height=np.repeat(rows[:, 6], 4), building=np.repeat(ids, 4),
                 face=np.repeat(rows[:, 0].astype(int), 4), base=np.repeat(rows[:, 5], 4))


def _block_span(streets: np.ndarray, k: int, half_street: float, depth: float) -> tuple[float, float]:
    """Extent of the k-th block between street lines; -1 and len(streets)-1 are the border blocks."""
    if k < 0:
        return float(streets[0] - half_street - 2 * depth - 2), float(streets[0] - half_street)
    if k >= len(streets) - 1:
        return float(streets[-1] + half_street), float(streets[-1] + half_street + 2 * depth + 2)
    return float(streets[k] + half_street), float(streets[k + 1] - half_street)


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
