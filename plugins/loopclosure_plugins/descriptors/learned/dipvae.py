"""The DIP-VAE global descriptor: the posterior mean of a small convolutional DIP-VAE, Euclidean distance."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from loopclosure.errors import InputError, PluginError
from loopclosure.types import Frame

from ...blas_threads import blas_threads
from ...torch_runtime import batch_array, batch_tensor, describe_in_batches, torch_device
from .weights import load_torch, resolve

WEIGHTS_FORMAT = "loopclosure-dipvae-1"
RUNTIMES = ("auto", "numpy", "torch")


def default_filename(size: int) -> str:
    return f"dipvae_r{size}.pt"


def read_weights(path: Path) -> dict:
    """A weights file written by ``loopclosure train dipvae``, its tensors as numpy arrays, read without torch."""
    from .torch_file import TorchFileError, read_torch_file

    try:
        data = read_torch_file(path)
    except TorchFileError as exc:
        raise InputError(f"dipvae weights {path}: not a readable torch file ({exc})") from None
    _check_format(path, data)
    return data


def load_encoder(path: Path):
    """The torch encoder and the metadata of a weights file written by ``loopclosure train dipvae``."""
    from .dipvae_model import DipVaeShape, Encoder

    data = load_torch(path, "dipvae")
    _check_format(path, data)
    shape = DipVaeShape(**data["shape"])
    encoder = Encoder(shape)
    try:
        encoder.load_state_dict(data["encoder"])
    except RuntimeError as exc:
        raise InputError(f"dipvae weights {path}: do not fit the model: {str(exc).splitlines()[0]}") from None
    return encoder, shape, data


def _check_format(path: Path, data) -> None:
    if not isinstance(data, dict) or data.get("format") != WEIGHTS_FORMAT:
        found = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise InputError(f"dipvae weights {path}: not a {WEIGHTS_FORMAT} file (format {found!r})")


class DipVaeDescriptor:
    """Posterior mean of the DIP-VAE encoder for a size x size RGB image (any input is resized).

    ``runtime``: ``numpy`` runs the encoder with numpy on the CPU, without loading torch (about
    180 MB less memory; about as fast one image at a time, slower in large batches, as measured in
    docs/descriptors.md); ``torch`` runs it with torch on ``device``
    (CUDA when present if no device is given). ``auto``, the default, is torch when a ``device``
    is named and numpy otherwise. Both give the same descriptors to float32 rounding.
    """

    metric = "euclidean"

    def __init__(self, size: int = 64, weights: str | None = None, runtime: str = "auto", device: str | None = None,
                 batch_size: int = 256, threads: int | None = 1, name: str | None = None) -> None:
        if runtime not in RUNTIMES:
            raise PluginError(f"dipvae: unknown runtime {runtime!r} (choose from {', '.join(RUNTIMES)})")
        if runtime == "numpy" and device not in (None, "cpu"):
            raise PluginError(f"dipvae: device {device!r} needs runtime=torch; the numpy runtime runs on the CPU")
        self.path = resolve(weights, default_filename(size), "dipvae")
        self.runtime = runtime if runtime != "auto" else ("torch" if device else "numpy")
        data = read_weights(self.path)
        if data["shape"]["size"] != size:
            raise InputError(f"dipvae weights {self.path} are for {data['shape']['size']} px images, not size={size}")
        self.size = size
        self.name = name or f"dipvae-r{size}"
        self.dim = int(data["shape"]["latent"])
        # the median consecutive-frame distance on the training sequences, measured when training
        self.default_t_nn = float(data["t_nn"])
        # what the encoder was trained on: luminance-equalised images, or raw ones (older weights)
        self.equalize = data.get("input", "raw") == "equalized"
        # one thread: ~10 M multiply-adds per image gain nothing from splitting, and lose on a busy CPU
        self.threads = threads
        self.batch_size = batch_size
        if self.runtime == "numpy":
            from .dipvae_numpy import NumpyEncoder

            try:
                self._numpy = NumpyEncoder(data["encoder"], data["shape"])
            except ValueError as exc:
                raise InputError(f"dipvae weights {self.path}: do not fit the model: {exc}") from None
        else:
            import torch

            encoder, _, _ = load_encoder(self.path)
            self.device = torch_device(device, threads)
            self.encoder = encoder.to(self.device).eval().to(memory_format=torch.channels_last)

    def describe(self, frame: Frame) -> np.ndarray:
        return self.describe_batch([frame])[0]

    def describe_batch(self, frames: Sequence[Frame]) -> np.ndarray:
        if self.runtime == "numpy":
            out = np.zeros((len(frames), self.dim), dtype=np.float32)
            with blas_threads(self.threads):
                for start in range(0, len(frames), self.batch_size):
                    chunk = frames[start:start + self.batch_size]
                    out[start:start + len(chunk)] = self._numpy.mean(
                        batch_array(chunk, self.size, self.size, equalize=self.equalize))
            return out
        import torch

        def mean(chunk: Sequence[Frame]):
            x = batch_tensor(chunk, self.size, self.size, equalize=self.equalize).to(self.device)
            return self.encoder.mean(x.contiguous(memory_format=torch.channels_last))

        return describe_in_batches(frames, self.batch_size, self.dim, mean)
