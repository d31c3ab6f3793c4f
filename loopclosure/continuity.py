"""The new-location threshold ``t_nn`` measured on the sequence's own frames.

Each descriptor's distances live on their own scale, and the scale moves with the place: PHOG's
step between consecutive RTAB-Map images (a sparse indoor set) is about 0.4, between consecutive
frames of a 5 Hz street drive about 0.02; NetVLAD's distances on RTAB-Map all lie between 1.2 and
1.45, so its fixed default (1.36) keeps that sequence in one location. A fixed ``t_nn`` fragments
one sequence and collapses another.

HTMap opens a location when a frame is further than ``t_nn`` from the active location's running
descriptor: the location breaks where the view changes abruptly. The calibrated threshold keeps
that rule and chooses where the breaks fall: the distances from each early image to the running
descriptor of the images before it are collected, and ``t_nn`` is the quantile that about one
image in ``location_images`` exceeds. Locations then hold about that many images, cut at the
largest changes of view, whatever the descriptor's units and the sampling density:
``location_images`` is 20 s of frames at a known frame rate, else 10 images (a sequence without
a frame rate is usually a sparse set of photographs).

The distances are collected over the first ``frames`` images (at least three locations' worth).
Until 20 are in, the descriptor's own default stands in; after ``frames``
images the threshold is fixed, so a long run's locations keep one meaning.
"""

from __future__ import annotations

import numpy as np

from .distances import distance
from .types import Metric

LOCATION_SECONDS = 20.0  # as long as the recent window: a revisit can be found once a location has passed
LOCATION_IMAGES_WITHOUT_RATE = 10
MIN_STEPS = 20


def location_images(fps: float | None) -> int:
    """How many images a calibrated location holds, about: 20 s of frames, or 10 images without a rate."""
    return max(2, int(round(LOCATION_SECONDS * fps))) if fps else LOCATION_IMAGES_WITHOUT_RATE


class ThresholdCalibration:
    """Steps from each early image to the running descriptor before it; ``value`` is the threshold."""

    def __init__(self, metric: Metric, location_images: int, frames: int | None = None) -> None:
        if location_images < 2:
            raise ValueError("location_images must be >= 2")
        self.metric = metric
        self.location_images = location_images
        self.frames = frames if frames is not None else max(100, 3 * location_images)
        if self.frames < 2:
            raise ValueError("frames must be >= 2")
        self.quantile = 100.0 * (1.0 - 1.0 / location_images)
        self._running: np.ndarray | None = None  # HTMap's pairwise running descriptor, never reset
        self._steps: list[float] = []
        self.observed = 0
        self.value: float | None = None

    @property
    def done(self) -> bool:
        return self.observed >= self.frames

    def observe(self, g: np.ndarray) -> None:
        """Take the next mapped image's descriptor (ignored once calibration is done)."""
        if self.done:
            return
        g = np.asarray(g, dtype=np.float64)
        if self._running is None:
            self._running = g.copy()
        else:
            self._steps.append(float(distance(self.metric, g, self._running[None, :])[0]))
            self._running = 0.5 * (self._running + g)
        self.observed += 1
        if len(self._steps) >= MIN_STEPS:
            self.value = float(np.percentile(self._steps, self.quantile))
        if self.done:
            self._steps.clear()  # the threshold is fixed now
            self._running = None
