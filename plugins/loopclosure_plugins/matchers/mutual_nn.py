"""Mutual nearest neighbours of float descriptors (exact inner product, one matrix product)."""

from __future__ import annotations

import numpy as np

from loopclosure.types import Features

from ..blas_threads import blas_threads
from ..indexes.float import unit_distance


class MutualNearestNeighbours:
    """Pairs of descriptors that are each other's most similar (exact inner product).

    No ratio test by default: on learned descriptors it removes true matches faster than wrong
    ones (XFeat on RTAB-Map at 160x120: true pairs' median inliers 191 with mutual matches alone,
    70 with a 0.8 ratio test, for the same separation from wrong pairs). ``ratio_test`` applies the
    detector's ratio to the Euclidean distances of the two nearest. ``threads``: the BLAS threads
    of the product (one by default, as for faiss: a busy machine's waiting threads cost more).
    """

    name = "mutual-nn"
    descriptor_kinds = ("float",)

    def __init__(self, min_similarity: float = 0.0, ratio_test: bool = False, threads: int | None = 1) -> None:
        if threads is not None and threads < 1:
            raise ValueError("threads must be >= 1 (or None to leave the BLAS library's setting)")
        self.min_similarity = min_similarity
        self.ratio_test = ratio_test
        self.threads = threads

    def match(self, query: Features, train: Features, ratio: float) -> np.ndarray:
        q = np.ascontiguousarray(query.descriptors, dtype=np.float32)
        t = np.ascontiguousarray(train.descriptors, dtype=np.float32)
        if len(q) == 0 or len(t) < 2:
            return np.zeros((0, 2), dtype=np.int64)
        # one product serves both directions (two faiss flat searches cost twice as much)
        similarity = self._similarities(q, t)
        rows = np.arange(len(q))
        nearest = similarity.argmax(axis=1)
        best = similarity[rows, nearest]
        good = (similarity.argmax(axis=0)[nearest] == rows) & (best >= self.min_similarity)
        if self.ratio_test:
            similarity[rows, nearest] = -np.inf
            good &= unit_distance(best) < ratio * unit_distance(similarity.max(axis=1))
        keep = np.flatnonzero(good)
        return np.stack([keep, nearest[keep]], axis=1).astype(np.int64)

    def _similarities(self, q: np.ndarray, t: np.ndarray) -> np.ndarray:
        with blas_threads(self.threads):
            return q @ t.T
