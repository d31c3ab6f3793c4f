"""The oracle mode: propose the locations that hold the query's ground-truth matches instead of the
descriptor's proposals, to measure what the hierarchy loses (the study's upper bound)."""

from __future__ import annotations

import numpy as np

from ..types import Frame
from ..groundtruth.loops import GroundTruth


class OracleProposer:
    """A ``LoopDetector(proposer=...)`` callable: the locations of the query's ground-truth matches."""

    def __init__(self, gt: GroundTruth) -> None:
        self.gt = gt

    def __call__(self, detector, frame: Frame, g: np.ndarray) -> list[int]:
        mapped = detector.image_to_location()  # caller's frame index -> location, for mapped images
        return sorted({mapped[j] for j in self.gt.matches(frame.index).tolist() if j in mapped})
