"""The DIP-VAE encoder's posterior mean in numpy: the same network as ``dipvae_model.Encoder.mean``,
run on a CPU without torch.

The encoder is four or five 4x4 stride-2 convolutions and two small fully connected layers, about
10 M multiply-adds per 64 px image: each convolution is one matrix product over the image's 4x4
patches. On one thread and one image at a time that is about as fast as torch (which wins in
large batches), without torch's memory (about 180 MB). Results equal torch's to float32 rounding.
"""

from __future__ import annotations

from typing import Mapping

import numpy as np


def _patches(x: np.ndarray) -> np.ndarray:
    """N x H x W x C -> (N * H/2 * W/2) x (16 C): the 4x4 windows of a stride-2 convolution with padding 1."""
    n, h, w, c = x.shape
    padded = np.zeros((n, h + 2, w + 2, c), dtype=x.dtype)
    padded[:, 1:-1, 1:-1] = x
    sn, sh, sw, sc = padded.strides
    windows = np.lib.stride_tricks.as_strided(padded, shape=(n, h // 2, w // 2, 4, 4, c),
                                              strides=(sn, 2 * sh, 2 * sw, sh, sw, sc))
    return windows.reshape(n * (h // 2) * (w // 2), 16 * c)


class NumpyEncoder:
    """Image batch (N x S x S x 3 float32 in [0, 1], channels last) -> posterior mean (N x latent)."""

    def __init__(self, state: Mapping[str, np.ndarray], shape: Mapping[str, int]) -> None:
        """``state``: the torch encoder's state dict as numpy arrays; ``shape``: its size, latent and hidden.

        Raises ValueError naming the first array that does not fit the architecture.
        """
        size, latent, hidden = int(shape["size"]), int(shape["latent"]), int(shape["hidden"])
        stages = size.bit_length() - 1 - 2  # stride-2 stages down to 4 x 4
        self.convs: list[tuple[np.ndarray, np.ndarray]] = []
        c_in = 3
        for stage in range(stages):
            key = f"features.{2 * stage}"  # each convolution is followed by a ReLU in the torch Sequential
            weight = _array(state, f"{key}.weight", None)
            if weight.ndim != 4 or weight.shape[1:] != (c_in, 4, 4):
                raise ValueError(f"{key}.weight has shape {weight.shape}, expected (C, {c_in}, 4, 4)")
            c_out = weight.shape[0]
            # rows in the patches' order (ky, kx, Cin)
            self.convs.append((np.ascontiguousarray(weight.transpose(2, 3, 1, 0).reshape(-1, c_out)),
                               _array(state, f"{key}.bias", (c_out,))))
            c_in = c_out
        if f"features.{2 * stages}.weight" in state:
            raise ValueError(f"more convolutions than the {stages} of a {size} px input")
        self.fc = (np.ascontiguousarray(_array(state, "fc.1.weight", (hidden, c_in * 16)).T),
                   _array(state, "fc.1.bias", (hidden,)))
        self.mu = (np.ascontiguousarray(_array(state, "mu.weight", (latent, hidden)).T),
                   _array(state, "mu.bias", (latent,)))

    def mean(self, x: np.ndarray) -> np.ndarray:
        h = x * np.float32(2.0) - np.float32(1.0)
        for weight, bias in self.convs:
            n, rows, cols, _ = h.shape
            h = _patches(h) @ weight
            h += bias
            np.maximum(h, 0, out=h)
            h = h.reshape(n, rows // 2, cols // 2, -1)
        # torch flattens channels first
        flat = np.ascontiguousarray(h.transpose(0, 3, 1, 2)).reshape(len(h), -1)
        hidden = flat @ self.fc[0]
        hidden += self.fc[1]
        np.maximum(hidden, 0, out=hidden)
        out = hidden @ self.mu[0]
        out += self.mu[1]
        return out


def _array(state: Mapping[str, np.ndarray], key: str, shape: tuple | None) -> np.ndarray:
    if key not in state:
        raise ValueError(f"no {key} in the encoder's state")
    array = np.asarray(state[key], dtype=np.float32)
    if shape is not None and array.shape != shape:
        raise ValueError(f"{key} has shape {array.shape}, expected {shape}")
    return array
