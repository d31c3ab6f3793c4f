"""A small convolutional DIP-VAE (Kumar et al. 2017): encoder, decoder and the DIP-VAE-I loss.

Sized for speed on a CPU: 4x4 stride-2 convolutions halve the image down to 4x4, so
``dipvae-r64`` costs about 10 M multiply-adds per image.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F

CHANNELS = (16, 32, 64, 64, 64)  # per stride-2 stage; a 64 px input uses the first 4, 128 px the first 5


@dataclass(frozen=True)
class DipVaeShape:
    """What fixes the architecture; saved with the weights so a file rebuilds its own model."""

    size: int = 64  # square input side, a power of two >= 32
    latent: int = 128
    hidden: int = 256

    @property
    def stages(self) -> int:
        return self.size.bit_length() - 1 - 2  # down to 4 x 4

    def channels(self) -> tuple[int, ...]:
        if self.size < 32 or self.size & (self.size - 1):
            raise ValueError(f"DIP-VAE input size must be a power of two >= 32, got {self.size}")
        return tuple(CHANNELS[min(i, len(CHANNELS) - 1)] for i in range(self.stages))

    def as_dict(self) -> dict:
        return asdict(self)


class Encoder(nn.Module):
    """Image (N x 3 x S x S, values in [0, 1]) -> posterior mean and log-variance (N x latent each)."""

    def __init__(self, shape: DipVaeShape) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = 3
        for c_out in shape.channels():
            layers += [nn.Conv2d(c_in, c_out, 4, stride=2, padding=1), nn.ReLU(inplace=True)]
            c_in = c_out
        self.features = nn.Sequential(*layers)
        self.fc = nn.Sequential(nn.Flatten(), nn.Linear(c_in * 16, shape.hidden), nn.ReLU(inplace=True))
        self.mu = nn.Linear(shape.hidden, shape.latent)
        self.logvar = nn.Linear(shape.hidden, shape.latent)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.fc(self.features(x * 2.0 - 1.0))
        return self.mu(h), self.logvar(h)

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """The posterior mean only: the descriptor."""
        return self.mu(self.fc(self.features(x * 2.0 - 1.0)))


class Decoder(nn.Module):
    """Latent -> reconstruction logits (N x 3 x S x S)."""

    def __init__(self, shape: DipVaeShape) -> None:
        super().__init__()
        channels = shape.channels()
        self.top = channels[-1]
        self.fc = nn.Sequential(nn.Linear(shape.latent, shape.hidden), nn.ReLU(inplace=True),
                                nn.Linear(shape.hidden, self.top * 16), nn.ReLU(inplace=True))
        layers: list[nn.Module] = []
        outs = list(reversed(channels[:-1])) + [3]
        c_in = self.top
        for i, c_out in enumerate(outs):
            layers.append(nn.ConvTranspose2d(c_in, c_out, 4, stride=2, padding=1))
            if i < len(outs) - 1:
                layers.append(nn.ReLU(inplace=True))
            c_in = c_out
        self.deconv = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.deconv(self.fc(z).view(-1, self.top, 4, 4))


class DipVae(nn.Module):
    def __init__(self, shape: DipVaeShape) -> None:
        super().__init__()
        self.shape = shape
        self.encoder = Encoder(shape)
        self.decoder = Decoder(shape)

    def forward(self, x: torch.Tensor):
        mu, logvar = self.encoder(x)
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar)
        return self.decoder(z), mu, logvar


@dataclass(frozen=True)
class DipLoss:
    """DIP-VAE-I: the VAE loss plus penalties pushing Cov[mu] towards the identity.

    ``lambda_od`` weighs the off-diagonal entries, ``lambda_d`` the diagonal ones (Kumar et
    al. use lambda_d = 10 * lambda_od). ``beta`` weighs the KL term.
    """

    lambda_od: float = 10.0
    lambda_d: float = 100.0
    beta: float = 1.0

    def __call__(self, x: torch.Tensor, logits: torch.Tensor, mu: torch.Tensor, logvar: torch.Tensor) -> dict:
        n = x.shape[0]
        recon = F.binary_cross_entropy_with_logits(logits, x, reduction="sum") / n
        kl = -0.5 * torch.sum(1 + logvar - mu.pow(2) - logvar.exp()) / n
        centred = mu - mu.mean(dim=0, keepdim=True)
        cov = centred.T @ centred / max(1, n - 1)
        diag = torch.diagonal(cov)
        off = cov - torch.diag(diag)
        dip = self.lambda_od * off.pow(2).sum() + self.lambda_d * (diag - 1).pow(2).sum()
        total = recon + self.beta * kl + dip
        return {"loss": total, "recon": recon.detach(), "kl": kl.detach(), "dip": dip.detach(), "total": total.detach()}
