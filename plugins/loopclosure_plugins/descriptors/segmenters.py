"""Semantic segmentation sources for LoST: each is a callable ``Frame -> label image (H x W integers)``."""

from __future__ import annotations

import numpy as np

from loopclosure.errors import InputError
from loopclosure.types import Frame


class FrameLabels:
    """The frame's own ground-truth labels (``Frame.labels``), as the synthetic world provides them."""

    name = "frame-labels"

    def __call__(self, frame: Frame) -> np.ndarray:
        labels = frame.labels
        if labels is None:
            raise InputError(
                f"frame {frame.name or frame.index}: segmenter 'frame-labels' needs frames that carry labels "
                "(Frame.labels, e.g. the synthetic world); for other images configure a segmentation model "
                "registered with the register_segmenters hook (descriptor.options.segmenter)"
            )
        return check_labels(np.asarray(labels), frame, self.name)


def check_labels(labels: np.ndarray, frame: Frame, source: str) -> np.ndarray:
    if labels.ndim != 2 or labels.size == 0 or not np.issubdtype(labels.dtype, np.integer):
        raise InputError(f"frame {frame.name or frame.index}: segmenter {source!r} gave labels of shape "
                         f"{labels.shape} dtype {labels.dtype}; expected a non-empty H x W integer image")
    return labels
