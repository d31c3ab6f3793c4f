"""The new-location threshold ``t_nn`` measured on the sequence's own frames.

Each descriptor's distances live on their own scale, and that scale moves with the place: PHOG's
distance between unrelated views is about 0.6 indoors (RTAB-Map) and 0.2 on the synthetic
streets; NetVLAD's lies between 1.2 and 1.45 on RTAB-Map, where its fixed default (1.36) keeps
the whole sequence in one location. A fixed ``t_nn`` therefore fragments one sequence and
collapses another.

The calibrated threshold is where different places begin: the 10th percentile of the distances
between mapped images at least ``gap`` images apart (different places, apart from the few
revisits), measured over the first ``frames`` images. It depends neither on how densely the
sequence is sampled (consecutive-frame distances do) nor on the descriptor's units. Until enough
pairs exist there is no threshold (every image joins the first location); after ``frames``
images it is fixed, so a long run's locations do not change their meaning as it goes.
"""

from __future__ import annotations

import numpy as np

from .distances import distance
from .types import Metric

PERCENTILE = 10.0
MIN_PAIRS = 20


def calibration_gap(fps: float | None) -> int:
    """Images apart that count as different places: 2 s of frames at a known rate, else 2 images
    (a sequence without a rate is usually a sparse set of photographs)."""
    return max(2, int(round(2.0 * fps))) if fps else 2


class ThresholdCalibration:
    """Collects the distances between early images ``gap`` or more apart; ``value`` is the threshold."""

    def __init__(self, metric: Metric, gap: int, frames: int = 100) -> None:
        if gap < 1 or frames < 2:
            raise ValueError("gap must be >= 1 and frames >= 2")
        self.metric = metric
        self.gap = gap
        self.frames = frames
        self._seen: list[np.ndarray] = []
        self._distances: list[np.ndarray] = []
        self.observed = 0
        self.value: float | None = None

    @property
    def done(self) -> bool:
        return self.observed >= self.frames

    def observe(self, g: np.ndarray) -> None:
        """Take the next mapped image's descriptor (ignored once calibration is done)."""
        if self.done:
            return
        earlier = len(self._seen) - self.gap + 1  # images [0, earlier) are gap or more before this one
        if earlier > 0:
            self._distances.append(distance(self.metric, g, np.stack(self._seen[:earlier])))
        self._seen.append(np.asarray(g, dtype=np.float64))
        self.observed += 1
        pairs = sum(d.size for d in self._distances)
        if pairs >= MIN_PAIRS:
            self.value = float(np.percentile(np.concatenate(self._distances), PERCENTILE))
        if self.done:
            self._seen.clear()  # the threshold is fixed now; the descriptors are not needed
            self._distances.clear()
