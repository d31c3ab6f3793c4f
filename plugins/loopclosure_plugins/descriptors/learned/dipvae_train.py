"""Training the DIP-VAE: seeded, checkpointed every epoch, resumable from the last finished epoch."""

from __future__ import annotations

import io
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from loopclosure.errors import InputError
from loopclosure.io import atomic_write_bytes, atomic_write_text, list_images, read_image
from loopclosure.types import Frame

from .calibration import check_calibration, consecutive_t_nn
from .dipvae import WEIGHTS_FORMAT
from .provenance import training_sources
from ...torch_runtime import equalized, rgb_resized, torch_device

StepCallback = Callable[[int, int, int, dict], None]  # (epoch, step, steps per epoch, metrics)


@dataclass
class TrainConfig:
    images: list[str]
    size: int = 64
    latent: int = 128
    epochs: int = 10
    batch_size: int = 64
    lr: float = 1e-3
    lambda_od: float = 10.0
    lambda_d: float = 100.0
    beta: float = 1.0
    seed: int = 0
    max_images_per_folder: int = 0  # 0: all; else an even subsample, for quick runs
    equalize: bool = True  # train (and describe) on luminance-equalised images: exposure-invariant
    calibration_step: int = 1  # t_nn: median distance between images this many apart in each folder
    device: str | None = None

    def architecture(self) -> dict:
        """What a checkpoint must agree on to be resumed (the epoch count and the calibration may change)."""
        d = asdict(self)
        for key in ("epochs", "device", "calibration_step"):
            d.pop(key)
        return d


@dataclass
class TrainingSet:
    images: np.ndarray  # N x S x S x 3 uint8 RGB, as the descriptor sees them
    sequences: list[np.ndarray] = field(default_factory=list)  # row indices of each folder, in order


def load_training_set(folders: Sequence[str], size: int, max_per_folder: int = 0,
                      on_image: Callable[[int, int], None] | None = None) -> TrainingSet:
    paths_per_folder = []
    for folder in folders:
        paths = list_images(folder)
        if max_per_folder and len(paths) > max_per_folder:
            paths = [paths[i] for i in np.linspace(0, len(paths) - 1, max_per_folder).round().astype(int)]
        paths_per_folder.append(paths)
    total = sum(len(p) for p in paths_per_folder)
    images = np.zeros((total, size, size, 3), dtype=np.uint8)
    sequences = []
    row = 0
    for paths in paths_per_folder:
        sequences.append(np.arange(row, row + len(paths)))
        for path in paths:
            images[row] = rgb_resized(Frame(row, read_image(path), path.name), size, size)
            row += 1
            if on_image:
                on_image(row, total)
    return TrainingSet(images, sequences)


def _augment(batch, generator):
    """Small shifts (reflect-padded crops) and brightness/contrast changes: a place seen slightly differently."""
    import torch
    from torch.nn import functional as F

    n, _, s, _ = batch.shape
    pad = max(1, s // 16)
    padded = F.pad(batch, (pad, pad, pad, pad), mode="reflect")
    offsets = torch.randint(0, 2 * pad + 1, (n, 2), generator=generator)
    out = torch.stack([padded[i, :, y:y + s, x:x + s] for i, (y, x) in enumerate(offsets.tolist())])
    gain = 0.8 + 0.4 * torch.rand(n, 1, 1, 1, generator=generator)
    bias = 0.1 * (torch.rand(n, 1, 1, 1, generator=generator) - 0.5)
    return (out * gain + bias).clamp(0.0, 1.0)


def _to_tensor(images: np.ndarray):
    import torch

    return torch.from_numpy(images.transpose(0, 3, 1, 2).astype(np.float32) / 255.0)


def encode(encoder, images: np.ndarray, device, batch: int = 512) -> np.ndarray:
    import torch

    out = []
    with torch.inference_mode():
        for start in range(0, len(images), batch):
            out.append(encoder.mean(_to_tensor(images[start:start + batch]).to(device)).cpu().numpy())
    return np.concatenate(out) if out else np.zeros((0, encoder.mu.out_features), np.float32)


def _save_torch(obj, path: Path) -> None:
    import torch

    buffer = io.BytesIO()
    torch.save(obj, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def train(config: TrainConfig, out: Path, checkpoint: Path, data: TrainingSet,
          on_step: StepCallback | None = None, resume: bool = True) -> dict:
    """Train (or resume) and write the encoder weights to ``out``; return the training report."""
    import torch

    from .dipvae_model import DipLoss, DipVae, DipVaeShape

    device = torch_device(config.device)
    torch.manual_seed(config.seed)
    model = DipVae(DipVaeShape(size=config.size, latent=config.latent)).to(device)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    loss_fn = DipLoss(config.lambda_od, config.lambda_d, config.beta)
    history: list[dict] = []
    first_epoch = 0
    if resume and checkpoint.is_file():
        state = torch.load(checkpoint, map_location="cpu", weights_only=True)
        if state.get("architecture") != config.architecture():
            raise InputError(f"checkpoint {checkpoint} was written by a different training configuration; "
                             "delete it or pass --no-resume")
        model.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        first_epoch = int(state["epoch"]) + 1
        history = list(state["history"])
    images = equalized(data.images) if config.equalize and len(data.images) else data.images
    if len(images) < 2:
        raise InputError(f"training needs at least 2 images, got {len(images)}")
    check_calibration(data.sequences, config.calibration_step)
    steps = max(1, len(images) // config.batch_size)
    for epoch in range(first_epoch, config.epochs):
        # every epoch's shuffle and augmentation derive from (seed, epoch): a resumed run repeats them
        rng = np.random.default_rng([config.seed, epoch])
        generator = torch.Generator().manual_seed(config.seed * 100_003 + epoch)
        order = rng.permutation(len(images))
        model.train()
        sums = {"loss": 0.0, "recon": 0.0, "kl": 0.0, "dip": 0.0}
        for step in range(steps):
            rows = np.sort(order[step * config.batch_size:(step + 1) * config.batch_size])
            x = _augment(_to_tensor(images[rows]), generator).to(device)
            logits, mu, logvar = model(x)
            losses = loss_fn(x, logits, mu, logvar)
            optimiser.zero_grad(set_to_none=True)
            losses["loss"].backward()
            optimiser.step()
            for key in sums:
                sums[key] += float(losses["total" if key == "loss" else key])
            if on_step:
                on_step(epoch, step + 1, steps, {k: v / (step + 1) for k, v in sums.items()})
        history.append({"epoch": epoch, **{k: round(v / steps, 4) for k, v in sums.items()}})
        _save_torch({"architecture": config.architecture(), "epoch": epoch, "model": model.state_dict(),
                     "optimiser": optimiser.state_dict(), "history": history}, checkpoint)
    model.eval()
    descriptors = encode(model.encoder, images, device)
    t_nn = consecutive_t_nn([descriptors[seq] for seq in data.sequences], config.calibration_step)
    report = {"config": asdict(config), "sources": training_sources(config.images, [len(s) for s in data.sequences]),
              "epochs_done": len(history), "history": history, "t_nn": t_nn, "images": int(len(images))}
    _save_torch({"format": WEIGHTS_FORMAT, "shape": model.shape.as_dict(),
                 "encoder": {k: v.cpu() for k, v in model.encoder.state_dict().items()},
                 "t_nn": t_nn, "input": "equalized" if config.equalize else "raw", "recipe": json.dumps(report)}, out)
    atomic_write_text(out.with_suffix(".json"), json.dumps(report, indent=2) + "\n")
    return report
