"""The study's analysis of a map: continuity, distinctiveness, location sizes, descriptor geometry.

Continuity: a location should cover a stretch of road, not a frame or two; the fraction of
locations with fewer than ``t_ci`` images measures how fragmented the map is (lower is better).
``t_ci`` is the number of frames a location of ``extent`` metres spans at ``speed`` m/s and ``fps``.
Distinctiveness: the inverse of the FPLC count (higher is better: fewer wrong locations proposed).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class ContinuitySettings:
    fps: float = 10.0
    speed: float = 10.0  # m/s
    extent: float = 5.0  # metres a location should cover at least
    t_ci: int | None = None  # set directly, overriding fps/speed/extent

    def threshold(self) -> int:
        if self.t_ci is not None:
            return int(self.t_ci)
        return max(1, math.ceil(self.fps * self.extent / self.speed))


def images_per_location(image_location: np.ndarray) -> np.ndarray:
    """The image count of every location (skipped frames, -1, are left out)."""
    loc = np.asarray(image_location)
    loc = loc[loc >= 0]
    return np.bincount(loc) if loc.size else np.zeros(0, np.int64)


def continuity(image_location: np.ndarray, settings: ContinuitySettings = ContinuitySettings()) -> dict:
    sizes = images_per_location(image_location)
    t_ci = settings.threshold()
    short = int(np.sum(sizes < t_ci))
    return {"t_ci": t_ci, "locations": int(sizes.size), "short_locations": short,
            "continuity_fraction_short": short / sizes.size if sizes.size else 0.0,
            "images_per_location_median": float(np.median(sizes)) if sizes.size else 0.0,
            "settings": asdict(settings)}


def distinctiveness(fplc_total: int) -> float | None:
    """1 / FPLC; None when no false location was proposed (unbounded)."""
    return 1.0 / fplc_total if fplc_total > 0 else None


def cumulative_histogram(sizes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(image counts k, fraction of locations with <= k images)."""
    if sizes.size == 0:
        return np.zeros(0), np.zeros(0)
    ks = np.arange(1, int(sizes.max()) + 1)
    return ks, np.searchsorted(np.sort(sizes), ks, side="right") / sizes.size


def distance_matrix(descriptors: np.ndarray, metric: str) -> np.ndarray:
    """Pairwise distances between image descriptors under the descriptor's own metric."""
    from ..distances import distance

    d = np.asarray(descriptors, dtype=np.float64)
    return np.stack([distance(metric, row, d) for row in d]) if len(d) else np.zeros((0, 0))


def tsne_embedding(image_descriptors: np.ndarray, image_location: np.ndarray, seed: int = 0,
                   max_images: int = 1500) -> dict:
    """2-D t-SNE of the image descriptors together with each location's mean descriptor."""
    from sklearn.manifold import TSNE
    from threadpoolctl import threadpool_limits

    d = np.asarray(image_descriptors, dtype=np.float64)
    loc = np.asarray(image_location)[:len(d)]
    keep = np.flatnonzero(loc >= 0)
    if keep.size > max_images:  # t-SNE is quadratic; an even subsample keeps the picture
        keep = keep[np.linspace(0, keep.size - 1, max_images).astype(int)]
    ids = np.unique(loc[keep])
    centres = np.stack([d[keep][loc[keep] == i].mean(axis=0) for i in ids]) if ids.size else np.zeros((0, d.shape[1]))
    points = np.vstack([d[keep], centres])
    perplexity = float(max(2.0, min(30.0, (len(points) - 1) / 3)))
    with threadpool_limits(1):  # OpenMP threads only thrash on small inputs and shared machines
        xy = TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed, n_jobs=1).fit_transform(points)
    return {"images": xy[:keep.size], "image_location": loc[keep], "locations": xy[keep.size:], "location_ids": ids}
