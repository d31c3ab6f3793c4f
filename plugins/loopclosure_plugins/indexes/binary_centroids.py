"""Coarse binary centroids for the IVF word index: loading the shipped set, and training a new one.

The shipped set (``binary_centroids_orb1024.npz``) holds 1,024 centroids of 256-bit ORB
descriptors, trained with faiss's binary k-means (fixed seed) on frames of the synthetic world
(seed 1001, a world no benchmark or test uses), so it is redistributable and reproducible:

    python -m loopclosure_plugins.indexes.binary_centroids --out plugins/loopclosure_plugins/indexes/binary_centroids_orb1024.npz

Any partition of the descriptor space is a valid coarse quantizer: other 256-bit descriptors
(BRIEF, BEBLID, LATCH) work with these centroids, only with less even lists; search with
``nprobe == nlist`` is exact whatever the centroids.
"""

from __future__ import annotations

import argparse
import threading
from pathlib import Path
from typing import Callable

import numpy as np

SHIPPED = {"orb1024": Path(__file__).with_name("binary_centroids_orb1024.npz")}
_LOADED: dict[tuple[str, str], np.ndarray] = {}
_LOCK = threading.Lock()


def read_centroids(name: str, shipped: dict[str, Path], dtype, plugin: str, columns: str) -> np.ndarray:
    """The centroids (nlist x ``columns``) of a shipped set by name, or of an ``.npz`` file by path; read
    once per process and shared by every location's index."""
    from loopclosure.errors import PluginError

    path = shipped.get(name, Path(name))
    with _LOCK:
        if (plugin, name) not in _LOADED:
            try:
                with np.load(path) as data:
                    centroids = np.ascontiguousarray(data["centroids"], dtype=dtype)
            except (OSError, KeyError, ValueError) as exc:
                raise PluginError(f"index plugin {plugin!r}: cannot read centroids {name!r} ({path}): {exc}") from None
            if centroids.ndim != 2 or centroids.shape[0] < 1:
                raise PluginError(f"index plugin {plugin!r}: centroids {path} must be an nlist x {columns} array")
            _LOADED[plugin, name] = centroids
        return _LOADED[plugin, name]


def load_centroids(name: str) -> np.ndarray:
    """The binary centroids (nlist x bytes, uint8) of a shipped set by name, or of an ``.npz`` file by path."""
    return read_centroids(name, SHIPPED, np.uint8, "obindex-ivf", "bytes")


def train_centroids(descriptors: np.ndarray, nlist: int, seed: int = 1234, iterations: int = 10) -> np.ndarray:
    """Binary k-means (faiss) of ``descriptors`` into ``nlist`` centroids, deterministic for a seed."""
    import faiss

    descriptors = np.ascontiguousarray(descriptors, dtype=np.uint8)
    bits = descriptors.shape[1] * 8
    clustering = faiss.Clustering(bits, nlist)
    clustering.seed = seed
    clustering.niter = iterations
    clustering.max_points_per_centroid = 256
    # k-means on the bits as floats in {-1, +1}: the binarised centroids are then Hamming centroids
    floats = np.unpackbits(descriptors, axis=1).astype(np.float32) * 2.0 - 1.0
    index = faiss.IndexFlatL2(bits)
    clustering.train(floats, index)
    centres = faiss.vector_to_array(clustering.centroids).reshape(nlist, bits)
    return np.packbits(centres > 0, axis=1)


def synthetic_descriptors(frames: int, seed: int, step: int, features: str = "orb") -> np.ndarray:
    """Local descriptors of every ``step``-th frame of a synthetic drive (no external data needed)."""
    from loopclosure import plugins
    from loopclosure.sim.sequence import SimConfig, SimSequence

    seq = SimSequence(SimConfig(frames=frames, seed=seed))
    extractor = plugins.create("features", features)
    return np.concatenate([extractor.extract(seq[i].image).descriptors for i in range(0, frames, step)])


def training_command(kind: str, default_features: str, train, columns: Callable[[np.ndarray], str]) -> None:
    """``python -m`` entry point shared by both centroid sets: train on a synthetic drive, write the ``.npz``."""
    import io

    from loopclosure.io import atomic_write_bytes

    ap = argparse.ArgumentParser(description=f"Train coarse {kind} centroids on a synthetic drive.")
    ap.add_argument("--out", type=Path, required=True, help=".npz file to write")
    ap.add_argument("--features", default=default_features)
    ap.add_argument("--nlist", type=int, default=1024)
    ap.add_argument("--frames", type=int, default=3000, help="length of the synthetic drive")
    ap.add_argument("--step", type=int, default=30, help="use every step-th frame")
    ap.add_argument("--world-seed", type=int, default=1001)
    args = ap.parse_args()
    descriptors = synthetic_descriptors(args.frames, args.world_seed, args.step, args.features)
    centroids = train(descriptors, args.nlist)
    buffer = io.BytesIO()
    np.savez(buffer, centroids=centroids, features=args.features, world_seed=args.world_seed,
             frames=args.frames, step=args.step, training_descriptors=len(descriptors))
    atomic_write_bytes(args.out, buffer.getvalue())
    print(f"{args.out}: {centroids.shape[0]} centroids of {columns(centroids)} "
          f"from {len(descriptors)} {args.features} descriptors")


def main() -> None:
    training_command("binary", "orb", train_centroids, lambda c: f"{c.shape[1] * 8} bits")


if __name__ == "__main__":
    main()
