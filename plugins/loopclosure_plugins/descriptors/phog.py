"""PHOG, the Pyramid Histogram of Oriented Gradients global descriptor used by HTMap."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from loopclosure.types import Frame

BINS = 60  # over 360 degrees
LEVELS = 3  # pyramid levels 0..2: 1 + 4 + 16 = 21 cells


class PHOG:
    """Canny edge pixels vote with their Sobel gradient magnitude into orientation bins, per pyramid cell."""

    name = "phog"
    metric = "chi2"
    default_t_nn = 0.35  # chi-squared between L1-normalised histograms lies in [0, 2]

    def __init__(self, bins: int = BINS, levels: int = LEVELS, max_side: int = 640) -> None:
        if bins < 1 or levels < 1:
            raise ValueError("bins and levels must be positive")
        self.bins = bins
        self.levels = levels
        self.max_side = max_side
        self.cells = sum(4**level for level in range(levels))
        self.dim = bins * self.cells

    def describe(self, frame: Frame) -> np.ndarray:
        import cv2

        gray = frame.image if frame.image.ndim == 2 else cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY)
        h, w = gray.shape
        scale = self.max_side / max(h, w)
        if scale < 1:  # edges of a very large image say nothing more about the place
            gray = cv2.resize(gray, (max(1, round(w * scale)), max(1, round(h * scale))), interpolation=cv2.INTER_AREA)
            h, w = gray.shape
        median = float(np.median(gray))
        edges = cv2.Canny(gray, max(0.0, 0.66 * median), max(10.0, min(255.0, 1.33 * median)))
        ys, xs = np.nonzero(edges)
        out = np.zeros(self.dim, dtype=np.float32)
        if ys.size == 0:
            return out  # a blank image: an all-zero histogram (the chi-squared distance handles it)
        gx = cv2.Sobel(gray, cv2.CV_32F, 1, 0, ksize=3)[ys, xs]
        gy = cv2.Sobel(gray, cv2.CV_32F, 0, 1, ksize=3)[ys, xs]
        magnitude = np.hypot(gx, gy)
        angle = np.mod(np.degrees(np.arctan2(gy, gx)), 360.0)
        orientation = np.minimum((angle * (self.bins / 360.0)).astype(np.int64), self.bins - 1)
        offset = 0
        for level in range(self.levels):
            n = 2**level
            cell = (ys * n // h) * n + (xs * n // w)
            hist = np.bincount(cell * self.bins + orientation, weights=magnitude, minlength=n * n * self.bins)
            out[offset * self.bins:(offset + n * n) * self.bins] = hist
            offset += n * n
        total = out.sum()
        return out / total if total > 0 else out

    def describe_batch(self, frames: Sequence[Frame]) -> np.ndarray:
        return np.stack([self.describe(f) for f in frames]) if frames else np.zeros((0, self.dim), np.float32)
