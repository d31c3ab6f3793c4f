"""The topological map: locations, their global descriptors, their image indexes, and the links between them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Literal

import numpy as np

from .distances import distance, minmax
from .types import BinaryIndex, Metric


@dataclass
class Location:
    """A group of consecutive-looking images summarised by one global descriptor."""

    id: int
    descriptor: np.ndarray
    index: BinaryIndex
    images: list[int] = field(default_factory=list)
    descriptor_sum: np.ndarray | None = None  # for the "members" update rule


class LocationMap:
    """Locations, the image -> location assignment, and an undirected graph of linked locations."""

    def __init__(self, metric: Metric, new_index: Callable[[], BinaryIndex],
                 update: Literal["pairwise", "members"] = "pairwise") -> None:
        self.metric = metric
        self.new_index = new_index
        self.update_rule = update
        self.locations: list[Location] = []
        self.image_location: list[int] = []
        self.links: dict[int, set[int]] = {}
        self._descriptors: np.ndarray | None = None  # rows = location descriptors, kept in sync

    def __len__(self) -> int:
        return len(self.locations)

    @property
    def descriptors(self) -> np.ndarray:
        if self._descriptors is None:
            raise IndexError("the map has no locations yet")
        return self._descriptors

    def distances(self, g: np.ndarray) -> np.ndarray:
        """Distance from a global descriptor to every location's descriptor."""
        if not self.locations:
            return np.zeros(0)
        return distance(self.metric, g, self.descriptors)

    def propose(self, g: np.ndarray, t_llc: float, active: int | None, limit: int | None = None) -> list[int]:
        """Locations with 1 - d_n(g, L) > t_llc, plus the active one (d_n min-max normalised).

        ``limit`` keeps only that many of the most similar ones (ties: the older location), so
        the number of locations searched per frame stops growing with the map.
        """
        if not self.locations:
            return []
        similar = 1.0 - minmax(self.distances(g))
        above = np.flatnonzero(similar > t_llc)
        if limit is not None and above.size > limit:
            above = above[np.argsort(-similar[above], kind="stable")[:limit]]
        proposed = set(above.tolist())
        if active is not None:
            proposed.add(active)
        return sorted(proposed)

    def open_location(self, g: np.ndarray) -> int:
        loc = Location(id=len(self.locations), descriptor=g.astype(np.float64).copy(), index=self.new_index(),
                       descriptor_sum=np.zeros_like(g, dtype=np.float64))
        self.locations.append(loc)
        self.links[loc.id] = set()
        row = loc.descriptor[None, :]
        self._descriptors = row.copy() if self._descriptors is None else np.vstack([self._descriptors, row])
        return loc.id

    def add_image(self, location: int, image: int, g: np.ndarray, descriptors: np.ndarray) -> None:
        """Put an image into a location: index its local descriptors and update the location descriptor."""
        loc = self.locations[location]
        if image != len(self.image_location):
            raise ValueError(f"images must be added in order: expected {len(self.image_location)}, got {image}")
        g = g.astype(np.float64)
        first = not loc.images
        loc.images.append(image)
        loc.index.add(image, descriptors)
        loc.descriptor_sum = loc.descriptor_sum + g
        if first:
            loc.descriptor = g.copy()
        elif self.update_rule == "pairwise":
            loc.descriptor = 0.5 * (loc.descriptor + g)
        else:
            loc.descriptor = loc.descriptor_sum / len(loc.images)
        self._descriptors[location] = loc.descriptor
        self.image_location.append(location)

    def link(self, a: int, b: int) -> None:
        if a != b:
            self.links[a].add(b)
            self.links[b].add(a)
