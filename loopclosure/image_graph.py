"""An HNSW graph (faiss) over the mapped images' global descriptors: a frame's nearest images in sub-linear time.

Comparing a frame with every image is one matrix-vector product, linear in the map: about 1 ms
per frame at 50,000 images of 64 dimensions, and it would be ten times that at 500,000. The graph
answers the same question, which images are nearest, by walking a navigable small-world graph
(Malkov & Yashunin 2018): about 0.15 ms at 50,000 images, and growing with the logarithm of the
map, but inserting each image costs 0.2-0.6 ms in a running detector (docs/scale.md), so it pays
only in maps past about 100,000 images. It is approximate; with the settings below, the three locations whose nearest images are
nearest were the exact ones for every one of 400 frames at 50,000 images, on both drives of
docs/scale.md.

Images are inserted one at a time, in the order they are mapped, so the graph is a function of the
images alone: a loaded map rebuilds the graph the run had, and a resumed run proposes what an
uninterrupted one does. A search keeps to the first ``n`` images (those old enough to be
candidates) with an ID range, so the graph holds every image from the moment it is mapped.
"""

from __future__ import annotations

import numpy as np

from .types import Metric

# Links per node, and the candidate lists of insertion and search. Inserted one at a time, a graph
# with 32 links and an insertion depth of 64 strands revisits: on the drives of
# tests/test_image_graph.py (streets driven three times) its nearest location was wrong for one
# frame in six; with 48 links and depth 200, for none of 600 (insertion: 0.08 ms an image at
# 50,000 images of 64 dimensions with the graph in the cache). A search asks for at least SEARCH_DEPTH candidates.
LINKS = 48
INSERT_DEPTH = 200
SEARCH_DEPTH = 128
GRAPH_METRICS = ("euclidean", "cosine")


class ImageGraph:
    """The HNSW graph of the images' descriptors, in mapping order."""

    def __init__(self, dim: int, metric: Metric) -> None:
        import faiss

        if metric not in GRAPH_METRICS:
            raise ValueError(f"an HNSW graph needs a euclidean or cosine descriptor, not {metric!r}")
        self._faiss = faiss
        self._cosine = metric == "cosine"
        self._index = faiss.IndexHNSWFlat(int(dim), LINKS)
        self._index.hnsw.efConstruction = INSERT_DEPTH

    def __len__(self) -> int:
        return int(self._index.ntotal)

    def add(self, g: np.ndarray) -> None:
        """Insert the next image's descriptor."""
        row = np.asarray(g, dtype=np.float32).reshape(1, -1)
        self._index.add(np.ascontiguousarray(self._unit(row)))

    def search(self, g: np.ndarray, n: int, k: int) -> np.ndarray:
        """The indices of the (up to) ``k`` nearest of the first ``n`` images, nearest first."""
        n = min(int(n), len(self))
        if n <= 0 or k <= 0:
            return np.zeros(0, np.int64)
        faiss = self._faiss
        params = faiss.SearchParametersHNSW()
        params.efSearch = max(SEARCH_DEPTH, int(k))
        selector = faiss.IDSelectorRange(0, n)  # kept referenced: params does not own it
        params.sel = selector
        q = np.ascontiguousarray(self._unit(np.asarray(g, dtype=np.float32).reshape(1, -1)))
        _, ids = self._index.search(q, min(int(k), n), params=params)
        return ids[0][ids[0] >= 0].astype(np.int64)

    def _unit(self, rows: np.ndarray) -> np.ndarray:
        if not self._cosine:
            return rows
        norms = np.linalg.norm(rows, axis=1, keepdims=True)
        return rows / np.where(norms > 0, norms, 1.0)
