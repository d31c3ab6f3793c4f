"""The discrete Bayes filter over the previously processed images, with the 2023 study's corrections."""

from __future__ import annotations

import math

import numpy as np


def gaussian_kernel(sigma: float, mass: float = 1.0) -> np.ndarray:
    """A discrete Gaussian of radius ceil(3 sigma), scaled to sum to ``mass``."""
    radius = max(1, int(math.ceil(3 * sigma)))
    x = np.arange(-radius, radius + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / sigma) ** 2)
    return k * (mass / k.sum())


class BayesFilter:
    """Belief over the images of the map, one entry per image in the order they were added.

    ``corrected=True`` is the 2023 study's filter: the prediction diffuses ``diffusion`` (90%)
    of each belief with a Gaussian kernel and reflect padding at the sequence ends, spreads the
    remaining mass uniformly over all poses, and a new pose enters with belief 1/n.
    ``corrected=False`` is the original HTMap filter (full-mass kernel, zero padding, new poses
    at 0), kept to show the bias it has towards the first poses.
    """

    def __init__(self, sigma: float = 1.0, diffusion: float = 0.9, corrected: bool = True) -> None:
        self.corrected = corrected
        self.diffusion = diffusion if corrected else 1.0
        self.kernel = gaussian_kernel(sigma, self.diffusion)
        self.belief = np.zeros(0, dtype=np.float64)

    def __len__(self) -> int:
        return int(self.belief.size)

    def add_pose(self) -> None:
        """Append a pose for a newly mapped image and renormalise."""
        n = self.belief.size
        if n == 0:
            self.belief = np.ones(1)
            return
        entry = 1.0 / n if self.corrected else 0.0
        self.belief = np.append(self.belief, entry)
        self.belief /= self.belief.sum()

    def predict(self) -> None:
        """Motion model: Gaussian diffusion of the belief, plus the uniform share when corrected."""
        n = self.belief.size
        if n == 0:
            return
        r = self.kernel.size // 2
        if self.corrected:
            # reflect about the sequence ends (scipy.ndimage's "reflect", numpy's "symmetric"):
            # mass pushed past an end comes back in, so the diffusion conserves it exactly
            padded = np.pad(self.belief, r, mode="symmetric")
            spread = np.convolve(padded, self.kernel, mode="valid")
            spread += (1.0 - self.diffusion) * self.belief.sum() / n
        else:
            spread = np.convolve(np.pad(self.belief, r), self.kernel, mode="valid")  # zero padding: mass leaks
        total = spread.sum()
        self.belief = spread / total if total > 0 else np.full(n, 1.0 / n)

    def update(self, likelihood: np.ndarray) -> None:
        """Measurement update with one likelihood per pose (1 where nothing was measured)."""
        if likelihood.shape != self.belief.shape:
            raise ValueError(f"likelihood has {likelihood.shape[0]} entries, the filter {self.belief.size}")
        posterior = self.belief * likelihood
        total = posterior.sum()
        if total > 0 and np.isfinite(total):
            self.belief = posterior / total

    def state(self) -> dict:
        return {"belief": self.belief.copy(), "corrected": self.corrected}


def likelihood_from_scores(n: int, scores: dict[int, float]) -> np.ndarray:
    """HTMap's likelihood: (s - sigma) / mu for scores above mu + sigma of the searched images, 1 otherwise."""
    like = np.ones(n, dtype=np.float64)
    if not scores:
        return like
    ids = np.fromiter(scores.keys(), dtype=np.int64, count=len(scores))
    s = np.fromiter(scores.values(), dtype=np.float64, count=len(scores))
    mu, sd = s.mean(), s.std()
    if mu <= 0:
        return like
    strong = s >= mu + sd
    like[ids[strong]] = np.maximum((s[strong] - sd) / mu, 1.0)
    return like
