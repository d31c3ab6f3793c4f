"""The topological map: locations, their global descriptors, their image indexes, and the links between them."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Literal

import numpy as np

from .distances import distance, minmax
from .image_graph import ImageGraph
from .types import LocalIndex, Metric

try:  # the compiled nearest-image distances (loopclosure/_nearest.c); numpy's passes where not built
    from . import _nearest
except ImportError:
    _nearest = None

NearestImageSearch = Literal["exact", "hnsw"]
# the nearest images a graph search asks for first: enough to hold several distinct locations
# (a location's images lie along one stretch of street, so its nearest few are often its own)
GRAPH_NEIGHBOURS = 64
# the metrics loopclosure._nearest computes, by its number for each
_COMPILED_METRICS = {"euclidean": 0, "cosine": 1}


def compiled_nearest() -> str:
    """How nearest-image distances are computed here: ``"numpy"`` (the extension is not built),
    ``"one pass"``, or ``"half-precision bounds"`` (Euclidean ones, on a CPU with F16C)."""
    if _nearest is None:
        return "numpy"
    return "half-precision bounds" if _nearest.two_stage() else "one pass"


class UnindexedImages:
    """A location's stand-in for an index of its images' local features where none is searched
    (``detector.image_search = image_words`` scores them by their fine words): it keeps nothing."""

    descriptor_kinds = ("binary", "float")

    def __init__(self) -> None:
        self._images = 0

    def add(self, image: int, descriptors: np.ndarray | None) -> None:
        self._images += 1

    def search(self, descriptors: np.ndarray, ratio: float) -> dict[int, float]:
        return {}

    def __len__(self) -> int:
        return self._images


class ImageDescriptors:
    """Every mapped image's global descriptor and location, in growing arrays, for nearest-image distances.

    Euclidean and cosine distances to all rows are one matrix-vector product (float32, norms kept
    per row): under a millisecond for 20,000 images of 128 dimensions; chi-squared (PHOG's 1260
    dimensions) about 50 ms there. ``einsum`` computes it in
    this thread; a BLAS ``@`` spreads a product this small over threads that wait on each other
    (ten times slower on a busy 2-core machine).
    """

    def __init__(self, metric: Metric, search: NearestImageSearch = "exact") -> None:
        self.metric = metric
        self.search = search
        self._graph: ImageGraph | None = None  # with search="hnsw": built with the first image
        self.n = 0
        self._rows = np.zeros((0, 0), dtype=np.float32)
        self._sq = np.zeros(0, dtype=np.float32)
        self.location = np.zeros(0, dtype=np.int64)
        # where each run of consecutive images in one location starts: a drive stays in a location
        # for many frames, so the runs are far fewer than the images
        self._run_starts: list[int] = []
        self._run_arrays: tuple[np.ndarray, np.ndarray] | None = None  # (starts, locations), built on demand
        # with the compiled Euclidean search: each row in half precision and how far it lies from the
        # row, which bound the distances from half the bytes (loopclosure/_nearest.c)
        self._halves = _nearest is not None and metric == "euclidean" and _nearest.two_stage()
        self._half = np.zeros((0, 0), dtype=np.float16)
        self._slack = np.zeros(0, dtype=np.float32)
        self._halved = 0  # rows [0, _halved) have their copy: made in bulk before a search (a loaded map's at once)

    def append(self, g: np.ndarray, location: int) -> None:
        if self.n == len(self._rows):  # amortised growth: double the capacity
            capacity = max(256, 2 * len(self._rows))
            rows = np.zeros((capacity, g.size), dtype=np.float32)
            if self.n:
                rows[:self.n] = self._rows[:self.n]
            self._rows = rows
            self._sq = np.resize(self._sq, capacity)
            self.location = np.resize(self.location, capacity)
            if self._halves:
                half = np.zeros((capacity, g.size), dtype=np.float16)
                if self.n:
                    half[:self.n] = self._half[:self.n]
                self._half, self._slack = half, np.resize(self._slack, capacity)
        self._rows[self.n] = g
        if self.search == "hnsw":
            if self._graph is None:
                self._graph = ImageGraph(g.size, self.metric)
            self._graph.add(g)
        # Euclidean and cosine keep each row's squared norm, chi-squared its sum (see _chi2)
        row = self._rows[self.n]
        self._sq[self.n] = float(row.sum()) if self.metric == "chi2" else float(row @ row)
        self.location[self.n] = location
        if self.n == 0 or self.location[self.n - 1] != location:
            self._run_starts.append(self.n)
            self._run_arrays = None
        self.n += 1

    def nearest_per_location(self, g: np.ndarray, n: int, locations: int) -> np.ndarray:
        """Per location (of ``locations``), the distance from ``g`` to its nearest image among the first
        ``n`` (inf for a location with none of them).

        The minimum is taken over each run of consecutive images first (one vectorised reduction),
        then over the runs of each location: ``np.minimum.at`` over every image instead cost 2 ms a
        frame at 21,815 images, five times the distances themselves. Where ``loopclosure._nearest``
        is built, Euclidean and cosine distances are one compiled pass over the rows that keeps
        only each run's minimum, and Euclidean ones are bounded first from the rows in half
        precision, to the same floats: 1.3 ms a frame instead of 2.2-2.3 at 50,000 images of 128
        dimensions of a synthetic drive's map (``benchmarks/nearest_images.py``)."""
        d = np.full(locations, np.inf)
        if n <= 0:
            return d
        if self._run_arrays is None:
            starts = np.asarray(self._run_starts, dtype=np.int64)
            self._run_arrays = (starts, self.location[starts])
        starts, run_location = self._run_arrays
        if _nearest is not None and self.metric in _COMPILED_METRICS:
            q = np.ascontiguousarray(g, dtype=np.float32).reshape(-1)
            if q.size != self._rows.shape[1]:
                raise ValueError(f"a descriptor of {q.size} dimensions against images of {self._rows.shape[1]}")
            if self._halves:
                self._copy_halves()
            half, slack = (self._half, self._slack) if self._halves else (None, None)
            _nearest.nearest_per_run(self._rows, half, slack, len(self._rows), q.size, self._sq, q, float(q @ q),
                                     float(np.linalg.norm(q)), _COMPILED_METRICS[self.metric], starts,
                                     run_location, starts.size, min(n, self.n), d, locations)
            return d
        runs = int(np.searchsorted(starts, n))  # the runs that begin among the first n images
        np.minimum.at(d, run_location[:runs], np.minimum.reduceat(self.distances(g, n), starts[:runs]))
        return d

    def _copy_halves(self) -> None:
        """The half-precision copy of the rows appended since the last search, and how far each lies
        from its row, rounded up so that it is never less than the distance it stands for."""
        lo, hi = self._halved, self.n
        if lo == hi:
            return
        with np.errstate(over="ignore", invalid="ignore"):  # past float16's range the copy is inf, its slack too
            self._half[lo:hi] = self._rows[lo:hi]
            gap = self._rows[lo:hi].astype(np.float64) - self._half[lo:hi].astype(np.float64)
            slack = np.sqrt(np.einsum("ij,ij->i", gap, gap)).astype(np.float32)
        self._slack[lo:hi] = np.nextafter(slack, np.float32(np.inf))
        self._halved = hi

    def nearest_locations(self, g: np.ndarray, n: int, locations: int, limit: int) -> list[int]:
        """The ``limit`` locations whose nearest image among the first ``n`` is nearest to ``g``,
        nearest first (ties: the older location): exactly, or through the HNSW graph."""
        if self._graph is None:
            d = self.nearest_per_location(g, n, locations)
            order = np.argsort(d, kind="stable")
            return order[np.isfinite(d[order])][:limit].tolist()
        n = min(n, self.n)
        k = GRAPH_NEIGHBOURS
        while True:
            ids = self._graph.search(g, n, k)
            found = list(dict.fromkeys(self.location[ids].tolist()))  # distinct, nearest first
            if len(found) >= limit or k >= n:
                return found[:limit]
            k *= 4  # the nearest images all lie in fewer locations: look further

    def distances(self, g: np.ndarray, n: int) -> np.ndarray:
        """Distance from ``g`` to each of the first ``n`` images."""
        rows, q = self._rows[:n], np.asarray(g, dtype=np.float32)
        if self.metric == "euclidean":
            return np.sqrt(np.maximum(self._sq[:n] - 2.0 * np.einsum("ij,j->i", rows, q) + float(q @ q), 0.0))
        if self.metric == "cosine":
            norms = np.sqrt(self._sq[:n]) * float(np.linalg.norm(q))
            with np.errstate(divide="ignore", invalid="ignore"):
                dots = np.einsum("ij,j->i", rows, q)
                return 1.0 - np.where(norms > 0, dots / np.where(norms > 0, norms, 1.0), 0.0)
        if self.metric == "chi2":
            return self._chi2(q, n)
        return distance(self.metric, g, rows)

    def _chi2(self, q: np.ndarray, n: int, chunk: int = 2048) -> np.ndarray:
        """Chi-squared from ``q`` to the first ``n`` rows, exactly, in float32.

        sum (a-b)^2 / (a+b) = sum a + sum b - 4 sum ab / (a+b), and only the bins where q is
        non-zero have a cross term: about half of PHOG's 1260, so the work is a gather and three
        operations on those columns (50 ms at 20,000 images instead of a second in float64).
        """
        bins = np.flatnonzero(q > 0)
        qb = q[bins]
        cross = np.empty(n, dtype=np.float32)
        for start in range(0, n, chunk):
            r = self._rows[start:min(n, start + chunk)][:, bins]
            cross[start:start + len(r)] = (r * qb / (r + qb)).sum(axis=1)
        return np.maximum(self._sq[:n] + float(q.sum()) - 4.0 * cross, 0.0).astype(np.float64)


@dataclass
class Location:
    """A group of consecutive-looking images summarised by one global descriptor."""

    id: int
    descriptor: np.ndarray
    index: LocalIndex
    images: list[int] = field(default_factory=list)
    descriptor_sum: np.ndarray | None = None  # for the "members" update rule


class LocationMap:
    """Locations, the image -> location assignment, and an undirected graph of linked locations."""

    def __init__(self, metric: Metric, new_index: Callable[[], LocalIndex],
                 update: Literal["pairwise", "members"] = "pairwise",
                 compare: Literal["descriptor", "nearest_image"] = "descriptor",
                 search: NearestImageSearch = "exact") -> None:
        self.metric = metric
        self.new_index = new_index
        self.update_rule = update
        self.compare = compare
        # every image's descriptor, kept only where proposals compare with images
        self.images = ImageDescriptors(metric, search) if compare == "nearest_image" else None
        self.locations: list[Location] = []
        self.image_location: list[int] = []
        self.links: dict[int, set[int]] = {}
        self._descriptors: np.ndarray | None = None  # rows = location descriptors, kept in sync

    def __len__(self) -> int:
        return len(self.locations)

    @property
    def search(self) -> NearestImageSearch:
        """How the nearest images are found (``exact`` where proposals compare location descriptors)."""
        return "exact" if self.images is None else self.images.search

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

    def nearest_image_distances(self, g: np.ndarray, eligible: int) -> np.ndarray:
        """Per location, the distance from ``g`` to its nearest image among the first ``eligible``
        images (inf for a location with none of them)."""
        return self.images.nearest_per_location(g, eligible, len(self.locations))

    def propose(self, g: np.ndarray, t_llc: float, active: int | None, limit: int | None = None,
                eligible: int | None = None) -> list[int]:
        """Locations with 1 - d_n(g, L) > t_llc, plus the active one (d_n min-max normalised).

        d(g, L) is the distance to the location's descriptor (HTMap), or with ``compare=
        "nearest_image"`` to its nearest image among the first ``eligible`` (the images old enough
        to be candidates; locations with none are not proposed). ``limit`` keeps only that many
        of the most similar ones (ties: the older location), so the number of locations searched
        per frame stops growing with the map. With ``search="hnsw"`` they are the ``limit``
        locations whose nearest images the HNSW graph finds nearest, without ``t_llc``: its
        normalisation needs the distance to every location, and on long drives the few most
        similar locations pass it anyway.
        """
        if not self.locations:
            return []
        n = len(self.image_location) if eligible is None else eligible
        if self.search == "hnsw":
            if limit is None:
                raise ValueError("an HNSW search proposes a fixed number of locations: give limit")
            proposed = set(self.images.nearest_locations(g, n, len(self.locations), limit))
            if active is not None:
                proposed.add(active)
            return sorted(proposed)
        if self.compare == "nearest_image":
            d = self.nearest_image_distances(g, n)
            finite = np.isfinite(d)
            similar = np.full(d.size, -1.0)
            similar[finite] = 1.0 - minmax(d[finite])
        else:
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

    def add_image(self, location: int, image: int, g: np.ndarray, descriptors: np.ndarray | None) -> None:
        """Put an image into a location: index its local descriptors (None where the locations keep no
        index of them) and update the location descriptor."""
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
        if self.images is not None:
            self.images.append(g, location)

    def link(self, a: int, b: int) -> None:
        if a != b:
            self.links[a].add(b)
            self.links[b].add(a)
