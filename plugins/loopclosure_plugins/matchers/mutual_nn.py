"""Mutual nearest neighbours of float descriptors (faiss, exact inner product)."""

from __future__ import annotations

import numpy as np

from loopclosure.types import Features

from ..faiss_threads import set_faiss_threads
from ..indexes.float import unit_distance


class MutualNearestNeighbours:
    """Pairs of descriptors that are each other's most similar (faiss, exact inner product).

    No ratio test by default: on learned descriptors it removes true matches faster than wrong
    ones (XFeat on RTAB-Map at 160x120: true pairs' median inliers 191 with mutual matches alone,
    70 with a 0.8 ratio test, for the same separation from wrong pairs). ``ratio_test`` applies the
    detector's ratio to the Euclidean distances of the two nearest.
    """

    name = "mutual-nn"
    descriptor_kinds = ("float",)

    def __init__(self, min_similarity: float = 0.0, ratio_test: bool = False, threads: int | None = 1) -> None:
        set_faiss_threads(threads)
        self.min_similarity = min_similarity
        self.ratio_test = ratio_test

    def match(self, query: Features, train: Features, ratio: float) -> np.ndarray:
        import faiss

        q = np.ascontiguousarray(query.descriptors, dtype=np.float32)
        t = np.ascontiguousarray(train.descriptors, dtype=np.float32)
        if len(q) == 0 or len(t) < 2:
            return np.zeros((0, 2), dtype=np.int64)
        forward = faiss.IndexFlatIP(t.shape[1])
        forward.add(t)
        similarity, nearest = forward.search(q, 2)
        backward = faiss.IndexFlatIP(q.shape[1])
        backward.add(q)
        _, owner = backward.search(t, 1)
        rows = np.arange(len(q))
        good = (owner[nearest[:, 0], 0] == rows) & (similarity[:, 0] >= self.min_similarity)
        if self.ratio_test:
            d = unit_distance(similarity)
            good &= d[:, 0] < ratio * d[:, 1]
        keep = np.flatnonzero(good)
        return np.stack([keep, nearest[keep, 0]], axis=1).astype(np.int64)
