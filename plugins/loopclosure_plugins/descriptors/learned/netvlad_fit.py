"""Fitting NetVLAD without labels: k-means centres on backbone features, PCA-whitening, calibrated thresholds."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from loopclosure.errors import InputError
from loopclosure.io import atomic_write_bytes, atomic_write_text, list_images, read_image
from loopclosure.types import Frame

from .calibration import check_calibration, consecutive_t_nn
from .netvlad import GEM_BLOCK, VLAD_BLOCK, WEIGHTS_FORMAT
from .provenance import training_sources

Progress = Callable[[str, int, int], None]


@dataclass
class FitConfig:
    images: list[str]
    clusters: int = 64
    pca_dim: int = 4096
    max_images_per_folder: int = 0
    features_per_image: int = 50
    width: int = 320
    height: int = 240
    batch_size: int = 16
    seed: int = 0
    calibration_step: int = 1  # t_nn: median distance between images this many apart in each folder
    device: str | None = None


def _folders(config: FitConfig) -> list[list[Path]]:
    out = []
    for folder in config.images:
        paths = list_images(folder)
        n = config.max_images_per_folder
        if n and len(paths) > n:
            paths = [paths[i] for i in np.linspace(0, len(paths) - 1, n).round().astype(int)]
        out.append(paths)
    return out


def fit(config: FitConfig, out: Path, on_progress: Progress | None = None) -> dict:
    import torch
    from sklearn.cluster import KMeans
    from sklearn.decomposition import PCA
    from torch.nn import functional as F

    from .backbone import Backbone
    from .pooling import NetVlad, PcaWhitening, gem

    progress = on_progress or (lambda stage, done, total: None)
    folders = _folders(config)
    paths = [p for folder in folders for p in folder]
    bounds = np.cumsum([0] + [len(f) for f in folders])
    sequences = [np.arange(bounds[i], bounds[i + 1]) for i in range(len(folders))]
    if len(paths) < 3:
        raise InputError(f"netvlad fitting needs at least 3 images, got {len(paths)}")
    check_calibration(sequences, config.calibration_step)
    rng = np.random.default_rng(config.seed)
    backbone = Backbone((VLAD_BLOCK, GEM_BLOCK), config.width, config.height, config.device)
    local_maps, gems, samples = [], [], []
    with torch.inference_mode():
        for start in range(0, len(paths), config.batch_size):
            chunk = [Frame(i, read_image(p), p.name) for i, p in enumerate(paths[start:start + config.batch_size], start)]
            vlad_maps, last = backbone(chunk)
            gems.append(gem(last).numpy())
            local_maps.append(vlad_maps.half())
            flat = F.normalize(vlad_maps, dim=1).flatten(2).transpose(1, 2).numpy()  # N x HW x D
            for image_features in flat:
                take = rng.choice(len(image_features), min(config.features_per_image, len(image_features)), replace=False)
                samples.append(image_features[take])
            progress("backbone", min(start + config.batch_size, len(paths)), len(paths))
    samples = np.concatenate(samples)
    progress("k-means", 0, 1)
    kmeans = KMeans(config.clusters, n_init=1, max_iter=100, random_state=config.seed).fit(samples)
    centres = kmeans.cluster_centers_.astype(np.float32)
    # alpha: the nearest centre gets ~100x the weight of the second nearest, on average
    d2 = np.sort(((samples[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
    alpha = float(np.log(100.0) / max(1e-6, np.mean(d2[:, 1] - d2[:, 0])))
    vlad_layer = NetVlad(centres, alpha).eval()
    with torch.inference_mode():
        vlads = np.concatenate([vlad_layer(m.float()).numpy() for m in local_maps])
    rank = min(vlads.shape) - 1
    pca_dim = min(config.pca_dim, rank)
    progress("pca", 0, 1)
    pca = PCA(pca_dim, whiten=True, svd_solver="randomized" if pca_dim < rank // 2 else "full",
              random_state=config.seed).fit(vlads)
    projection = (pca.components_ / np.sqrt(pca.explained_variance_)[:, None]).astype(np.float16)
    whitening = PcaWhitening(pca.mean_, projection)
    lengths = [n for n in (64, 128, 256, 512, 1024, 2048, 4096) if n < pca_dim] + [pca_dim]
    with torch.inference_mode():
        whitened = whitening(torch.from_numpy(vlads.astype(np.float32))).numpy()
    values = []
    for n in lengths:
        cropped = whitened[:, :n] / np.linalg.norm(whitened[:, :n], axis=1, keepdims=True).clip(1e-12)
        values.append(consecutive_t_nn([cropped[s] for s in sequences], config.calibration_step))
    gem_t_nn = consecutive_t_nn([np.concatenate(gems)[s] for s in sequences], config.calibration_step)
    report = {"config": asdict(config), "sources": training_sources(config.images, [len(f) for f in folders]),
              "images": len(paths), "vlad_dim": int(vlads.shape[1]), "pca_dim": pca_dim,
              "alpha": alpha, "t_nn": dict(zip(map(str, lengths), values)), "gem_t_nn": gem_t_nn,
              "explained_variance": float(pca.explained_variance_ratio_.sum())}
    import io

    buffer = io.BytesIO()
    np.savez_compressed(buffer, format=np.array(WEIGHTS_FORMAT), centres=centres, alpha=np.float32(alpha),
                        pca_mean=pca.mean_.astype(np.float32), pca_projection=projection,
                        t_nn_lengths=np.array(lengths), t_nn_values=np.array(values, dtype=np.float64),
                        gem_t_nn=np.float64(gem_t_nn), recipe=np.array(json.dumps(report)))
    atomic_write_bytes(out, buffer.getvalue())
    atomic_write_text(out.with_suffix(".json"), json.dumps(report, indent=2) + "\n")
    return report
