"""Pooling of dense CNN features into one global vector: NetVLAD (Arandjelovic et al. 2016) and GeM."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F


class NetVlad(nn.Module):
    """Soft-assignment VLAD: residuals to K centres, weighted by a softmax over -alpha * squared distance.

    Built from k-means centres as in the paper's initialisation: the 1x1 assignment
    convolution has weights 2 * alpha * c_k and biases -alpha * |c_k|^2.
    """

    def __init__(self, centres: np.ndarray, alpha: float) -> None:
        super().__init__()
        c = torch.as_tensor(np.asarray(centres, dtype=np.float32))
        self.clusters, self.channels = c.shape
        self.centres = nn.Parameter(c)
        self.assign = nn.Conv2d(self.channels, self.clusters, 1, bias=True)
        self.assign.weight.data = (2.0 * alpha * c)[:, :, None, None]
        self.assign.bias.data = -alpha * (c * c).sum(dim=1)

    @property
    def dim(self) -> int:
        return self.clusters * self.channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.normalize(x, dim=1)  # descriptor-wise L2, as NetVLAD does before assignment
        a = F.softmax(self.assign(x).flatten(2), dim=1)  # N x K x HW
        x = x.flatten(2)  # N x D x HW
        vlad = torch.einsum("nkp,ndp->nkd", a, x) - a.sum(dim=2).unsqueeze(2) * self.centres.unsqueeze(0)
        vlad = F.normalize(vlad, dim=2)  # intra-normalisation
        return F.normalize(vlad.flatten(1), dim=1)


def gem(x: torch.Tensor, p: float = 3.0, eps: float = 1e-6) -> torch.Tensor:
    """Generalised-mean pooling over the spatial positions, then L2 (Radenovic et al. 2018)."""
    pooled = x.clamp(min=eps).pow(p).mean(dim=(2, 3)).pow(1.0 / p)
    return F.normalize(pooled, dim=1)


class PcaWhitening(nn.Module):
    """y = W (v - mean), W's rows the principal directions scaled by 1/sqrt(variance); then L2."""

    def __init__(self, mean: np.ndarray, projection: np.ndarray, keep: int | None = None) -> None:
        super().__init__()
        proj = np.asarray(projection, dtype=np.float32)
        if keep is not None:
            proj = proj[:keep]
        self.register_buffer("mean", torch.as_tensor(np.asarray(mean, dtype=np.float32)))
        self.register_buffer("projection", torch.as_tensor(proj))

    @property
    def dim(self) -> int:
        return int(self.projection.shape[0])

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        return F.normalize((v - self.mean) @ self.projection.T, dim=1)
