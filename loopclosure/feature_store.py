"""Every mapped image's local features, and what its location's index derived from them, in flat arrays.

Verification reads one image's keypoints and descriptors; a map of 50,000 images holds 50
million descriptors. Keeping them as one ``Features`` object per image costs a Python object
and three small arrays each; here they live in segments of consecutive images, each a set of
flat arrays with per-image offsets. Segments are *sealed* once a map store has written them:
their per-keypoint arrays are then read from its files an image at a time (``mapstore.StoredRows``),
while the images added since stay in memory as the *tail* until the next checkpoint seals them.

Beside the features, each image may carry its index's state (``RestorableIndex.added_state``:
e.g. the word each descriptor became), so that a loaded map rebuilds its indexes without
searching them again, and the shared word of each descriptor (``WordIndex.shared_words``; its two
nearest with image word proposals), so that it rebuilds its locations' bags of words
(``words.LocationWords``) and its images' fine words (``image_words.ImageWords``) without assigning
them again.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from .types import Features

# the arrays of a segment; "index.<key>" arrays hold the index state, each with its own offsets
POINTS, DESCRIPTORS, SCORES, WORDS, OFFSETS, SIZES = ("feature_points", "feature_descriptors", "feature_scores",
                                                      "feature_words", "feature_offsets", "image_sizes")
INDEX_PREFIX = "index."


def compact_words(words: np.ndarray) -> np.ndarray:
    """Shared words (one per descriptor, or a row of its nearest ones) as the smallest integer type
    that holds them (int16 for a 1,024-word vocabulary)."""
    words = np.asarray(words)
    words = words.reshape(-1) if words.ndim < 2 else words.reshape(len(words), -1)
    small = not words.size or int(words.max()) <= np.iinfo(np.int16).max
    return words.astype(np.int16 if small else np.int32)


@dataclass
class Segment:
    """Consecutive images [first, first + n) as flat arrays (offsets are local: ``offsets[0] == 0``);
    ``name`` says where they are stored (a map store's chunk), if anywhere."""

    first: int
    arrays: dict[str, np.ndarray]
    name: str = ""

    @property
    def n(self) -> int:
        return len(self.arrays[OFFSETS]) - 1

    def _rows(self, local: int) -> slice:
        """Where one image's rows lie in the per-keypoint arrays."""
        offsets = self.arrays[OFFSETS]
        return slice(int(offsets[local]), int(offsets[local + 1]))

    def features(self, local: int) -> Features:
        a, part = self.arrays, self._rows(local)
        w, h = (int(v) for v in a[SIZES][local])
        return Features(np.asarray(a[POINTS][part]), np.asarray(a[DESCRIPTORS][part]),
                        np.asarray(a[SCORES][part]) if SCORES in a else None, (w, h) if w > 0 else None)

    def descriptors(self, local: int) -> np.ndarray:
        """One image's descriptors alone (a load that needs no keypoints reads only these rows)."""
        return np.asarray(self.arrays[DESCRIPTORS][self._rows(local)])

    def words(self, local: int) -> np.ndarray | None:
        if WORDS not in self.arrays:
            return None
        return np.asarray(self.arrays[WORDS][self._rows(local)], dtype=np.int64)

    def index_state(self, local: int) -> dict[str, np.ndarray] | None:
        state = {}
        for name, values in self.arrays.items():
            if name.startswith(INDEX_PREFIX) and not name.endswith(".offsets"):
                offsets = self.arrays[name + ".offsets"]
                state[name[len(INDEX_PREFIX):]] = np.asarray(values[int(offsets[local]):int(offsets[local + 1])])
        return state or None


def segment_arrays(features: list[Features], states: list[dict[str, np.ndarray] | None],
                   descriptor_dtype: np.dtype, words: list[np.ndarray | None] | None = None) -> dict[str, np.ndarray]:
    """The flat arrays of a run of images' features, shared words and index states (what a map store writes)."""
    n = len(features)
    offsets = np.zeros(n + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(f) for f in features]) if n else []
    width = next((f.descriptors.shape[1] for f in features if len(f)), 32)
    arrays = {
        OFFSETS: offsets,
        POINTS: np.concatenate([f.points for f in features]).astype(np.float32) if n else np.zeros((0, 2), np.float32),
        DESCRIPTORS: (np.concatenate([f.descriptors for f in features]).astype(descriptor_dtype) if n
                      else np.zeros((0, width), descriptor_dtype)),
        SIZES: np.asarray([f.size or (0, 0) for f in features], dtype=np.int64).reshape(n, 2),
    }
    if n and all(f.scores is not None for f in features):
        arrays[SCORES] = np.concatenate([f.scores for f in features]).astype(np.float32)
    if n and words is not None and all(w is not None for w in words):
        arrays[WORDS] = compact_words(np.concatenate(words))  # one per descriptor, under the features' offsets
    if n and all(s is not None for s in states):
        for key in states[0]:
            parts = [np.asarray(s[key]) for s in states]
            off = np.zeros(n + 1, dtype=np.int64)
            off[1:] = np.cumsum([p.size for p in parts])
            arrays[INDEX_PREFIX + key] = np.concatenate(parts)
            arrays[INDEX_PREFIX + key + ".offsets"] = off
    return arrays


@dataclass
class FeatureStore:
    """Sealed segments, then the tail of images added since; indexed by image like a list."""

    sealed: list[Segment] = field(default_factory=list)
    tail: list[Features] = field(default_factory=list)
    tail_states: list[dict[str, np.ndarray] | None] = field(default_factory=list)
    tail_words: list[np.ndarray | None] = field(default_factory=list)

    @property
    def sealed_images(self) -> int:
        return self.sealed[-1].first + self.sealed[-1].n if self.sealed else 0

    def __len__(self) -> int:
        return self.sealed_images + len(self.tail)

    def append(self, features: Features, index_state: dict[str, np.ndarray] | None = None,
               words: np.ndarray | None = None) -> None:
        if words is not None and len(words) != len(features):
            raise ValueError(f"{len(words)} shared words for {len(features)} descriptors")
        self.tail.append(features)
        self.tail_states.append(index_state)
        self.tail_words.append(None if words is None else compact_words(words))

    def _locate(self, image: int) -> tuple[Segment | None, int]:
        if image < 0:
            image += len(self)
        if not 0 <= image < len(self):
            raise IndexError(image)
        if image >= self.sealed_images:
            return None, image - self.sealed_images
        k = bisect.bisect_right([s.first for s in self.sealed], image) - 1
        return self.sealed[k], image - self.sealed[k].first

    def __getitem__(self, image: int) -> Features:
        segment, local = self._locate(image)
        return self.tail[local] if segment is None else segment.features(local)

    def index_state(self, image: int) -> dict[str, np.ndarray] | None:
        segment, local = self._locate(image)
        return self.tail_states[local] if segment is None else segment.index_state(local)

    def words(self, image: int) -> np.ndarray | None:
        """The shared word of each of the image's descriptors (or a row of its nearest ones), where they were stored."""
        segment, local = self._locate(image)
        return self.tail_words[local] if segment is None else segment.words(local)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def arrays(self, start: int, stop: int, descriptor_dtype: np.dtype) -> dict[str, np.ndarray]:
        """The flat arrays of images [start, stop) (copied out of the segments they lie in)."""
        images = range(start, stop)
        return segment_arrays([self[i] for i in images], [self.index_state(i) for i in images], descriptor_dtype,
                              [self.words(i) for i in images])

    def seal(self, segments: list[Segment]) -> None:
        """Replace the sealed part by ``segments`` (consecutive from image 0, e.g. a store's chunks,
        mapped); the tail images they now cover leave memory."""
        end = segments[-1].first + segments[-1].n if segments else 0
        if end < self.sealed_images or end > len(self):
            raise ValueError(f"segments end at image {end}; the store holds {len(self)}, "
                             f"{self.sealed_images} sealed")
        drop = end - self.sealed_images
        self.sealed = list(segments)
        del self.tail[:drop], self.tail_states[:drop], self.tail_words[:drop]
