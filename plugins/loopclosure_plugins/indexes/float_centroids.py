"""Coarse float centroids for the IVF float word index: the shipped set, and training a new one.

The shipped set (``float_centroids_xfeat1024.npz``) holds 1,024 unit centroids of XFeat's 64-d
descriptors, trained with faiss's spherical k-means (fixed seed) on frames of the synthetic world
(seed 1001, a world no benchmark or test uses), so it is redistributable and reproducible:

    python -m loopclosure_plugins.indexes.float_centroids --out plugins/loopclosure_plugins/indexes/float_centroids_xfeat1024.npz

Any partition of the space is a valid coarse quantizer (search with ``nprobe == nlist`` is exact);
other 64-d unit descriptors work with these centroids, only with less even lists.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .binary_centroids import read_centroids, training_command

SHIPPED = {"xfeat1024": Path(__file__).with_name("float_centroids_xfeat1024.npz")}


def load_float_centroids(name: str) -> np.ndarray:
    """The centroids (nlist x dim, float32, unit rows) of a shipped set by name, or of an ``.npz`` by path."""
    return read_centroids(name, SHIPPED, np.float32, "float-index", "dim")


def train_float_centroids(descriptors: np.ndarray, nlist: int, seed: int = 1234, iterations: int = 20) -> np.ndarray:
    """Spherical k-means (faiss) of unit ``descriptors`` into ``nlist`` unit centroids, deterministic for a seed."""
    import faiss

    descriptors = np.ascontiguousarray(descriptors, dtype=np.float32)
    kmeans = faiss.Kmeans(descriptors.shape[1], nlist, niter=iterations, seed=seed, spherical=True,
                          max_points_per_centroid=256, verbose=False)
    kmeans.train(descriptors)
    centres = kmeans.centroids.astype(np.float32)
    return centres / np.maximum(np.linalg.norm(centres, axis=1, keepdims=True), 1e-12)


def main() -> None:
    training_command("float", "xfeat", train_float_centroids, lambda c: f"{c.shape[1]} dimensions")


if __name__ == "__main__":
    main()
