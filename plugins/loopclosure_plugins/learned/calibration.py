"""The default new-location threshold of a learned descriptor, measured on its training sequences."""

from __future__ import annotations

from typing import Sequence

import numpy as np


def consecutive_distances(descriptors: np.ndarray) -> np.ndarray:
    """Euclidean distance between each image's descriptor and the next one's in the sequence."""
    d = np.asarray(descriptors, dtype=np.float64)
    return np.linalg.norm(np.diff(d, axis=0), axis=1) if len(d) > 1 else np.zeros(0)


def consecutive_t_nn(sequences: Sequence[np.ndarray]) -> float:
    """The median consecutive-frame distance, averaged over sequences (each weighs the same).

    A new location then opens when the view changes more than a typical step between
    frames; PHOG's default (0.35) sits at about the same point of its own distribution on
    the RTAB-Map samples (median 0.40).
    """
    medians = [float(np.median(d)) for d in (consecutive_distances(s) for s in sequences) if d.size]
    if not medians:
        raise ValueError("calibration needs at least one sequence of two or more images")
    return round(float(np.mean(medians)), 4)
