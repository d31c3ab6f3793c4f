"""The DIP-VAE global descriptor: the posterior mean of a small convolutional DIP-VAE, Euclidean distance."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from loopclosure.errors import InputError
from loopclosure.types import Frame

from ...torch_runtime import batch_tensor, describe_in_batches, torch_device
from .weights import load_torch, resolve

WEIGHTS_FORMAT = "loopclosure-dipvae-1"


def default_filename(size: int) -> str:
    return f"dipvae_r{size}.pt"


def load_encoder(path: Path):
    """The encoder and the metadata of a weights file written by ``loopclosure train dipvae``."""
    from .dipvae_model import DipVaeShape, Encoder

    data = load_torch(path, "dipvae")
    if data.get("format") != WEIGHTS_FORMAT:
        raise InputError(f"dipvae weights {path}: not a {WEIGHTS_FORMAT} file (format {data.get('format')!r})")
    shape = DipVaeShape(**data["shape"])
    encoder = Encoder(shape)
    try:
        encoder.load_state_dict(data["encoder"])
    except RuntimeError as exc:
        raise InputError(f"dipvae weights {path}: do not fit the model: {str(exc).splitlines()[0]}") from None
    return encoder, shape, data


class DipVaeDescriptor:
    """Posterior mean of the DIP-VAE encoder for a size x size RGB image (any input is resized)."""

    metric = "euclidean"

    def __init__(self, size: int = 64, weights: str | None = None, device: str | None = None,
                 batch_size: int = 256, threads: int | None = 1, name: str | None = None) -> None:
        import torch

        self.path = resolve(weights, default_filename(size), "dipvae")
        encoder, shape, data = load_encoder(self.path)
        if shape.size != size:
            raise InputError(f"dipvae weights {self.path} are for {shape.size} px images, not size={size}")
        self.size = size
        self.name = name or f"dipvae-r{size}"
        self.dim = shape.latent
        # the median consecutive-frame distance on the training sequences, measured when training
        self.default_t_nn = float(data["t_nn"])
        # what the encoder was trained on: luminance-equalised images, or raw ones (older weights)
        self.equalize = data.get("input", "raw") == "equalized"
        # one thread: ~10 M multiply-adds per image gain nothing from splitting, and lose on a busy CPU
        self.device = torch_device(device, threads)
        self.batch_size = batch_size
        self.encoder = encoder.to(self.device).eval().to(memory_format=torch.channels_last)

    def describe(self, frame: Frame) -> np.ndarray:
        return self.describe_batch([frame])[0]

    def describe_batch(self, frames: Sequence[Frame]) -> np.ndarray:
        import torch

        def mean(chunk: Sequence[Frame]):
            x = batch_tensor(chunk, self.size, self.size, equalize=self.equalize).to(self.device)
            return self.encoder.mean(x.contiguous(memory_format=torch.channels_last))

        return describe_in_batches(frames, self.batch_size, self.dim, mean)
