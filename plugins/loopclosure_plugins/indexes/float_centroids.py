"""Coarse float centroids for the IVF float word index: the shipped set, and training a new one.

The shipped set (``float_centroids_xfeat1024.npz``) holds 1,024 unit centroids of XFeat's 64-d
descriptors, trained with faiss's spherical k-means (fixed seed) on frames of the synthetic world
(seed 1001, a world no benchmark or test uses), so it is redistributable and reproducible:

    python -m loopclosure_plugins.indexes.float_centroids --out plugins/loopclosure_plugins/indexes/float_centroids_xfeat1024.npz

Any partition of the space is a valid coarse quantizer (search with ``nprobe == nlist`` is exact);
other 64-d unit descriptors work with these centroids, only with less even lists.
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np

from .binary_centroids import read_centroids, synthetic_descriptors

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
    ap = argparse.ArgumentParser(description="Train coarse float centroids on a synthetic drive.")
    ap.add_argument("--out", type=Path, required=True, help=".npz file to write")
    ap.add_argument("--features", default="xfeat")
    ap.add_argument("--nlist", type=int, default=1024)
    ap.add_argument("--frames", type=int, default=3000, help="length of the synthetic drive")
    ap.add_argument("--step", type=int, default=30, help="use every step-th frame")
    ap.add_argument("--world-seed", type=int, default=1001)
    args = ap.parse_args()
    from loopclosure.io import atomic_write_bytes

    descriptors = synthetic_descriptors(args.frames, args.world_seed, args.step, args.features)
    centroids = train_float_centroids(descriptors, args.nlist)
    buffer = io.BytesIO()
    np.savez(buffer, centroids=centroids, features=args.features, world_seed=args.world_seed,
             frames=args.frames, step=args.step, training_descriptors=len(descriptors))
    atomic_write_bytes(args.out, buffer.getvalue())
    print(f"{args.out}: {centroids.shape[0]} centroids of {centroids.shape[1]} dimensions "
          f"from {len(descriptors)} {args.features} descriptors")


if __name__ == "__main__":
    main()
