"""NetVLAD and GeM global descriptors on the ImageNet-pretrained EfficientNet-Lite0 trunk."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from loopclosure.errors import InputError
from loopclosure.types import Frame

from .backbone import Backbone
from ...torch_runtime import IMAGENET_MEAN, IMAGENET_STD, batch_tensor, describe_in_batches, torch_device

WEIGHTS_FORMAT = "loopclosure-netvlad-1"
DEFAULT_FILE = "netvlad_lite0.npz"
VLAD_BLOCK = 10  # 112 channels at stride 16
GEM_BLOCK = 15  # 320 channels at stride 32


def load_fit(path: str | None) -> tuple[Path, dict]:
    """The arrays of a file written by ``loopclosure train netvlad`` (or the shipped default)."""
    from .weights import resolve

    chosen = resolve(path, DEFAULT_FILE, "netvlad")
    try:
        with np.load(chosen, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"netvlad weights {chosen}: not a readable .npz file ({exc})") from None
    if str(arrays.get("format", "")) != WEIGHTS_FORMAT:
        raise InputError(f"netvlad weights {chosen}: not a {WEIGHTS_FORMAT} file")
    return chosen, arrays


def threshold_for(arrays: dict, length: int) -> float:
    """The calibrated t_nn of the stored length closest above ``length`` (the full length otherwise)."""
    lengths, values = arrays["t_nn_lengths"], arrays["t_nn_values"]
    above = np.nonzero(lengths >= length)[0]
    return float(values[above[0]] if above.size else values[-1])


class _Batched:
    """``describe`` via ``describe_batch``, in chunks, under inference mode."""

    dim: int
    batch_size: int

    def describe(self, frame: Frame) -> np.ndarray:
        return self.describe_batch([frame])[0]

    def describe_batch(self, frames: Sequence[Frame]) -> np.ndarray:
        return describe_in_batches(frames, self.batch_size, self.dim, self._describe)


class NetVladDescriptor(_Batched):
    """NetVLAD (K clusters, soft assignment, intra-normalisation, L2) then PCA-whitening and L2.

    ``crop`` keeps the first ``crop`` whitened dimensions and L2-normalises again (the study's
    netvlad-128). ``torchscript`` replaces the whole pipeline by a user's exported model
    (N x 3 x H x W ImageNet-normalised RGB in, N x D out), e.g. an original Pittsburgh-trained
    NetVLAD; ``t_nn`` must then be given.
    """

    metric = "euclidean"

    def __init__(self, weights: str | None = None, crop: int | None = None, width: int = 320, height: int = 240,
                 backbone_weights: str | None = None, torchscript: str | None = None, t_nn: float | None = None,
                 device: str | None = None, batch_size: int = 16, name: str = "netvlad") -> None:
        self.name = name
        self.batch_size = batch_size
        self.width, self.height = width, height
        if torchscript:
            self._init_torchscript(torchscript, t_nn, device)
            return
        from .pooling import NetVlad, PcaWhitening

        self.path, arrays = load_fit(weights)
        full = int(arrays["pca_projection"].shape[0])
        if crop is not None and not 1 <= crop <= full:
            raise InputError(f"netvlad crop={crop}: the weights {self.path} hold {full} dimensions")
        self.dim = crop or full
        self.default_t_nn = float(t_nn) if t_nn else threshold_for(arrays, self.dim)
        self.backbone = Backbone((VLAD_BLOCK,), width, height, device, backbone_weights)
        self.vlad = NetVlad(arrays["centres"], float(arrays["alpha"])).to(self.backbone.device).eval()
        self.whiten = PcaWhitening(arrays["pca_mean"], arrays["pca_projection"], keep=self.dim).to(self.backbone.device)

    def _init_torchscript(self, path: str, t_nn: float | None, device: str | None) -> None:
        import torch

        chosen = Path(path).expanduser()
        if not chosen.is_file():
            raise InputError(f"netvlad torchscript {chosen}: no such file")
        if not t_nn:
            raise InputError("netvlad with torchscript needs descriptor.options.t_nn (its distance scale is unknown)")
        self.device = torch_device(device)
        try:
            self.model = torch.jit.load(str(chosen), map_location=self.device).eval()
        except (RuntimeError, ValueError) as exc:
            raise InputError(f"netvlad torchscript {chosen}: cannot load ({exc})") from None
        with torch.inference_mode():
            probe = self.model(torch.zeros(1, 3, self.height, self.width, device=self.device))
        self.dim = int(probe.shape[-1])
        self.default_t_nn = float(t_nn)
        self.backbone = None

    def _describe(self, frames: Sequence[Frame]):
        if self.backbone is None:
            x = batch_tensor(frames, self.width, self.height, IMAGENET_MEAN, IMAGENET_STD).to(self.device)
            return self.model(x).reshape(len(frames), -1)
        (features,) = self.backbone(frames)
        return self.whiten(self.vlad(features))


class GemDescriptor(_Batched):
    """Generalised-mean pooling (p) of the last EfficientNet-Lite0 block, L2-normalised, 320-d."""

    metric = "euclidean"

    def __init__(self, p: float = 3.0, weights: str | None = None, width: int = 320, height: int = 240,
                 backbone_weights: str | None = None, device: str | None = None, batch_size: int = 16,
                 t_nn: float | None = None) -> None:
        if p <= 0:
            raise InputError(f"gem p must be positive, got {p}")
        self.name = "gem"
        self.p = float(p)
        self.batch_size = batch_size
        self.backbone = Backbone((GEM_BLOCK,), width, height, device, backbone_weights)
        self.dim = self.backbone.channels[0]
        if t_nn:
            self.default_t_nn = float(t_nn)
        else:  # measured for p = 3 by `loopclosure train netvlad`, which fits the same backbone
            self.default_t_nn = float(load_fit(weights)[1]["gem_t_nn"])

    def _describe(self, frames: Sequence[Frame]):
        from .pooling import gem

        (features,) = self.backbone(frames)
        return gem(features, self.p)
