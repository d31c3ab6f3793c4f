"""The default new-location threshold of a learned descriptor, measured on its training sequences."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from loopclosure.errors import InputError


def consecutive_distances(descriptors: np.ndarray, step: int = 1) -> np.ndarray:
    """Euclidean distance between each image's descriptor and that of the image ``step`` later in the sequence."""
    d = np.asarray(descriptors, dtype=np.float64)
    return np.linalg.norm(d[step:] - d[:-step], axis=1) if len(d) > step else np.zeros(0)


def consecutive_t_nn(sequences: Sequence[np.ndarray], step: int = 1) -> float:
    """The median distance between images ``step`` apart, averaged over sequences (each weighs the same).

    A new location then opens when the view changes more than a typical step of that many
    frames; PHOG's default (0.35) sits at about the same point of its own distribution on
    the RTAB-Map samples (median 0.40 between consecutive images). A sequence shorter than
    ``step + 1`` images does not count.
    """
    if step < 1:
        raise ValueError(f"the calibration step must be at least 1, got {step}")
    medians = [float(np.median(d)) for d in (consecutive_distances(s, step) for s in sequences) if d.size]
    if not medians:
        raise ValueError(f"calibration needs at least one sequence of {step + 1} or more images")
    return round(float(np.mean(medians)), 4)


def check_calibration(sequences: Sequence[np.ndarray], step: int) -> None:
    """An InputError before any training when no folder holds two images ``step`` apart."""
    if step < 1:
        raise InputError(f"the calibration step must be at least 1, got {step}")
    if not any(len(s) > step for s in sequences):
        raise InputError(f"t_nn calibration at step {step} needs a folder of at least {step + 1} images; "
                         f"the largest has {max((len(s) for s in sequences), default=0)}")
