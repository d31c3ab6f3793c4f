"""A tiny global descriptor: the image shrunk to 16x12 grey pixels, zero-mean, unit-norm."""

from __future__ import annotations

import cv2
import numpy as np

from loopclosure import Frame, hookimpl


class Thumbnail:
    name = "thumbnail"
    metric = "euclidean"
    default_t_nn = 0.6  # distances between unit vectors lie in [0, 2]

    def __init__(self, width: int = 16, height: int = 12) -> None:
        self.size = (width, height)
        self.dim = width * height

    def describe(self, frame: Frame) -> np.ndarray:
        img = frame.image if frame.image.ndim == 2 else cv2.cvtColor(frame.image, cv2.COLOR_BGR2GRAY)
        v = cv2.resize(img, self.size, interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
        v -= v.mean()
        norm = np.linalg.norm(v)
        return v / norm if norm > 0 else v

    def describe_batch(self, frames):
        return np.stack([self.describe(f) for f in frames])


@hookimpl
def register_descriptors(register):
    register("thumbnail", Thumbnail, "16x12 grey thumbnail, Euclidean (an example third-party plugin)")
