"""Exact Hamming nearest neighbours of binary descriptors (rows of uint8): compiled, or faiss's.

``loopclosure._hamming`` (C, built with the package) finds each query's nearest codes in one
pass, and the mutual matcher's backward search (each code's nearest query) in that same pass:
the two nearest of 1,024 shared words of 1,000 ORB descriptors take 1.3 ms instead of faiss's
1.9, and matching two images with the backward check 1.5-1.6 ms instead of 2.1-2.5, on one core
of an AVX2 host (``benchmarks/hamming.py``). Where the extension is not built, faiss's flat index
gives the same neighbours. Ties go to the lower index either way.
"""

from __future__ import annotations

import numpy as np

try:  # the compiled module; image_words sums its fine-word scores with it too
    from . import _hamming as kernels
except ImportError:  # built without a compiler: faiss (and numpy in image_words) do the same
    kernels = None


def compiled() -> bool:
    """Whether the compiled searches are in use."""
    return kernels is not None


def _codes(a: np.ndarray, what: str) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=np.uint8)
    if a.ndim != 2:
        raise ValueError(f"{what} must be rows x bytes of uint8, got shape {a.shape}")
    return a


def knn(queries: np.ndarray, codes: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each query's ``k`` nearest codes: (distances int32, indices int64), rows x k, nearest first;
    where there are fewer than ``k`` codes, the rest are index -1."""
    queries, codes = _codes(queries, "queries"), _codes(codes, "codes")
    if queries.shape[1] != codes.shape[1]:
        raise ValueError(f"queries of {queries.shape[1]} bytes against codes of {codes.shape[1]}")
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if kernels is None:
        return faiss_knn(queries, codes, k)
    dist = np.empty((len(queries), k), np.int32)
    idx = np.empty((len(queries), k), np.int64)
    kernels.knn(queries, len(queries), codes, len(codes), queries.shape[1], k, dist, idx)
    return dist, idx


def faiss_knn(queries: np.ndarray, codes: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``knn`` by faiss's flat binary index: the search where the extension is not built, and the
    reference the compiled one is checked and timed against."""
    import faiss

    index = faiss.IndexBinaryFlat(codes.shape[1] * 8)
    index.add(np.ascontiguousarray(codes, dtype=np.uint8))
    dist, idx = index.search(np.ascontiguousarray(queries, dtype=np.uint8), k)
    return dist.astype(np.int32), idx.astype(np.int64)


def mutual_knn(queries: np.ndarray, codes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each query's two nearest codes (distances, indices; as ``knn`` with k = 2) and each code's
    nearest query (indices), from one pass over every pair."""
    queries, codes = _codes(queries, "queries"), _codes(codes, "codes")
    if queries.shape[1] != codes.shape[1]:
        raise ValueError(f"queries of {queries.shape[1]} bytes against codes of {codes.shape[1]}")
    if kernels is not None:
        dist, idx = np.empty((len(queries), 2), np.int32), np.empty((len(queries), 2), np.int64)
        nearest_query = np.empty(len(codes), np.int64)
        kernels.mutual(queries, len(queries), codes, len(codes), queries.shape[1], dist, idx,
                        np.empty(len(codes), np.int32), nearest_query)
        return dist, idx, nearest_query
    dist, idx = knn(queries, codes, 2)
    _, back = knn(codes, queries, 1)
    return dist, idx, back[:, 0]
