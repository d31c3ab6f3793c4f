"""The few types passed between the detector, its plugins and the tools around it."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, Protocol, Sequence, runtime_checkable

import numpy as np

Metric = Literal["chi2", "euclidean", "cosine"]


@dataclass
class Frame:
    """One input image and what is known about it.

    ``image`` is uint8 (grey HxW or BGR HxWx3, as OpenCV reads it). ``labels`` is an
    optional per-pixel semantic label image for descriptors that use one (LoST). ``camera`` is
    the 3x3 pinhole intrinsics matrix when the source knows it (verification then uses it).
    """

    index: int
    image: np.ndarray
    name: str = ""
    timestamp: float | None = None
    labels: np.ndarray | None = None
    camera: np.ndarray | None = None


@dataclass
class Features:
    """Local keypoints (N x 2 pixel coordinates) and their binary descriptors (N x bytes, uint8)."""

    points: np.ndarray
    descriptors: np.ndarray

    def __len__(self) -> int:
        return int(self.descriptors.shape[0])


@dataclass
class LoopClosure:
    """A verified loop: image ``query`` closes a loop with the earlier image ``match``."""

    query: int
    match: int
    inliers: int
    score: float
    query_points: np.ndarray  # inlier keypoints in the query image (K x 2)
    match_points: np.ndarray  # the corresponding keypoints in the matched image (K x 2)


@dataclass
class FrameResult:
    """What ``LoopDetector.process`` reports for one frame."""

    index: int
    location: int | None
    loop: LoopClosure | None = None
    candidate: int | None = None  # the image the filter proposed, verified or not
    candidate_inliers: int = 0
    candidate_locations: list[int] = field(default_factory=list)
    new_location: bool = False
    skipped: str | None = None  # reason, when the frame could not be used
    timings_ms: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class GlobalDescriptor(Protocol):
    """A whole-image descriptor; plugins return one of these from their factory."""

    name: str
    dim: int
    metric: Metric
    default_t_nn: float  # a good new-location threshold for this descriptor and metric

    def describe(self, frame: Frame) -> np.ndarray:
        """Return the descriptor of one frame, a float vector of length ``dim``."""
        ...

    def describe_batch(self, frames: Sequence[Frame]) -> np.ndarray:
        """Return the descriptors of several frames, an array of shape (len(frames), dim)."""
        ...


@runtime_checkable
class LocalFeatures(Protocol):
    """Keypoints and binary descriptors of one grey image."""

    name: str

    def extract(self, gray: np.ndarray) -> Features:
        """Return the keypoints and binary descriptors of a uint8 grey image."""
        ...


@runtime_checkable
class BinaryIndex(Protocol):
    """An incremental index of the binary descriptors of the images of one location."""

    def add(self, image: int, descriptors: np.ndarray) -> None:
        """Add the descriptors of one image."""
        ...

    def search(self, descriptors: np.ndarray, ratio: float) -> dict[int, float]:
        """Return a score per indexed image for a query image's descriptors."""
        ...

    def __len__(self) -> int:
        """Return the number of indexed images."""
        ...


@runtime_checkable
class Matcher(Protocol):
    """Pairwise descriptor matching used by geometric verification."""

    name: str

    def match(self, query: np.ndarray, train: np.ndarray, ratio: float) -> np.ndarray:
        """Return (M x 2) index pairs (query row, train row) that pass the ratio test."""
        ...
