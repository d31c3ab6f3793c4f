"""Exact brute-force Hamming matching of binary descriptors (faiss), ratio test and mutual nearest neighbours."""

from __future__ import annotations

import numpy as np

from loopclosure.types import Features

from ..faiss_threads import set_faiss_threads


class BruteForceMatcher:
    """Exact brute-force Hamming matching (faiss) with Lowe's ratio test on the two nearest neighbours.

    faiss returns the neighbours as arrays, where OpenCV's ``knnMatch`` builds a Python object
    per match: the same pairs (exact search either way) in a third of the time. ``mutual``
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
        import faiss

        query, train = query.descriptors, train.descriptors
        if len(query) == 0 or len(train) < 2:
            return np.zeros((0, 2), dtype=np.int64)
        query = np.ascontiguousarray(query, dtype=np.uint8)
        train = np.ascontiguousarray(train, dtype=np.uint8)
        index = faiss.IndexBinaryFlat(train.shape[1] * 8)
        index.add(train)
        dist, nearest = index.search(query, 2)
        good = np.flatnonzero(dist[:, 0] < ratio * dist[:, 1])
        out = np.stack([good, nearest[good, 0]], axis=1).astype(np.int64)
        if self.mutual and len(out):
            # only the matched train descriptors are searched back: a few hundred, not all of them
            matched = np.unique(out[:, 1])
            back = faiss.IndexBinaryFlat(query.shape[1] * 8)
            back.add(query)
            _, nearest_query = back.search(np.ascontiguousarray(train[matched]), 1)
            owner = np.full(len(train), -1, dtype=np.int64)
            owner[matched] = nearest_query[:, 0]
            out = out[owner[out[:, 1]] == out[:, 0]]
        return out
