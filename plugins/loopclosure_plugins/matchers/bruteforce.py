"""Exact brute-force Hamming matching of binary descriptors, ratio test and mutual nearest neighbours."""

from __future__ import annotations

import numpy as np

from loopclosure import hamming
from loopclosure.types import Features

from ..faiss_threads import set_faiss_threads


class BruteForceMatcher:
    """Exact brute-force Hamming matching (``loopclosure.hamming``) with Lowe's ratio test on the two
    nearest neighbours.

    The neighbours come back as arrays, where OpenCV's ``knnMatch`` builds a Python object per
    match: the same pairs (exact search either way) in a third of the time. ``mutual``
    (the default) also keeps a pair only when the query descriptor is the nearest of the train
    one: in corridors, windows and tiled facades many query corners share one nearest train
    corner, and those one-to-many pairs are what lets a wrong place fit an epipolar model (on the
    real indoor set the most inliers a wrong pair gets drop from 45 to 30).
    """

    name = "bruteforce"
    descriptor_kinds = ("binary",)

    def __init__(self, mutual: bool = True, threads: int | None = 1) -> None:
        set_faiss_threads(threads)
        self.mutual = mutual

    def match(self, query: Features, train: Features, ratio: float) -> np.ndarray:
        query, train = query.descriptors, train.descriptors
        if len(query) == 0 or len(train) < 2:
            return np.zeros((0, 2), dtype=np.int64)
        if self.mutual:  # each train descriptor's nearest query comes from the same pass
            dist, nearest, owner = hamming.mutual_knn(query, train)
        else:
            dist, nearest = hamming.knn(query, train, 2)
        good = np.flatnonzero(dist[:, 0] < ratio * dist[:, 1])
        out = np.stack([good, nearest[good, 0]], axis=1).astype(np.int64)
        if self.mutual:
            out = out[owner[out[:, 1]] == out[:, 0]]
        return out
