"""An incremental inverted index of binary descriptors (in the spirit of OBIndex), and a brute-force matcher.

Descriptors of a new image that lie within ``merge_distance`` bits of an existing word join
that word, so the words of a location are the distinct appearances seen in it; each word
lists the images that hold it. A query descriptor that passes the ratio test against the
words votes, with the word's inverse document frequency, for every image holding that word.
Merging matters: without it, the same corner seen in consecutive images makes two nearly
equal nearest neighbours and the ratio test rejects exactly the stable features.
"""

from __future__ import annotations

import numpy as np

from loopclosure import hookimpl


class _Growable:
    """An append-only int array with amortised O(1) growth."""

    def __init__(self, dtype=np.int64) -> None:
        self.data = np.zeros(1024, dtype=dtype)
        self.size = 0

    def extend(self, values: np.ndarray) -> None:
        need = self.size + values.size
        if need > self.data.size:
            grown = np.zeros(max(need, 2 * self.data.size), dtype=self.data.dtype)
            grown[: self.size] = self.data[: self.size]
            self.data = grown
        self.data[self.size:need] = values
        self.size = need

    @property
    def view(self) -> np.ndarray:
        return self.data[: self.size]


class InvertedBinaryIndex:
    """Words (merged binary descriptors) in a faiss binary index, with (word, image) postings and TF-IDF votes."""

    def __init__(self, merge_distance: int = 40, max_distance: int = 80) -> None:
        if merge_distance < 0 or max_distance < 1:
            raise ValueError("merge_distance must be >= 0 and max_distance >= 1")
        self.merge_distance = merge_distance
        self.max_distance = max_distance
        self._words = None  # faiss.IndexBinaryFlat, built on the first add (descriptor size known then)
        self._images: list[int] = []
        self._pair_word = _Growable()
        self._pair_image = _Growable()  # local image position, 0..len(images)-1
        self._df = np.zeros(0, dtype=np.int64)  # images per word

    def __len__(self) -> int:
        return len(self._images)

    @property
    def words(self) -> int:
        return 0 if self._words is None else int(self._words.ntotal)

    def add(self, image: int, descriptors: np.ndarray) -> None:
        import faiss

        descriptors = np.ascontiguousarray(descriptors, dtype=np.uint8)
        if self._words is None:
            self._words = faiss.IndexBinaryFlat(descriptors.shape[1] * 8)
        local = len(self._images)
        self._images.append(image)
        if descriptors.shape[0] == 0:
            return
        word_ids = np.full(descriptors.shape[0], -1, dtype=np.int64)
        if self._words.ntotal:
            dist, nearest = self._words.search(descriptors, 1)
            close = dist[:, 0] <= self.merge_distance
            word_ids[close] = nearest[close, 0]
        fresh = word_ids < 0
        if fresh.any():
            start = self._words.ntotal
            self._words.add(descriptors[fresh])
            word_ids[fresh] = np.arange(start, start + int(fresh.sum()))
            self._df = np.concatenate([self._df, np.zeros(int(fresh.sum()), np.int64)])
        unique = np.unique(word_ids)
        self._df[unique] += 1
        self._pair_word.extend(unique)
        self._pair_image.extend(np.full(unique.size, local, dtype=np.int64))

    def search(self, descriptors: np.ndarray, ratio: float) -> dict[int, float]:
        if self._words is None or self._words.ntotal == 0 or descriptors.shape[0] == 0:
            return {}
        descriptors = np.ascontiguousarray(descriptors, dtype=np.uint8)
        k = 2 if self._words.ntotal >= 2 else 1
        dist, nearest = self._words.search(descriptors, k)
        good = dist[:, 0] <= self.max_distance
        if k == 2:
            good &= dist[:, 0] < ratio * dist[:, 1]
        if not good.any():
            return {}
        votes = np.bincount(nearest[good, 0], minlength=self._df.size).astype(np.float64)
        idf = np.log(len(self._images) / np.maximum(self._df, 1))
        pair_word = self._pair_word.view
        weights = votes[pair_word] * idf[pair_word]
        scores = np.bincount(self._pair_image.view, weights=weights, minlength=len(self._images))
        hit = np.flatnonzero(scores > 0)
        return {self._images[i]: float(scores[i]) for i in hit}


class BruteForceMatcher:
    """OpenCV brute-force Hamming matching with Lowe's ratio test on the two nearest neighbours."""

    name = "bruteforce"

    def __init__(self, cross_check: bool = False) -> None:
        import cv2

        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.cross_check = cross_check

    def match(self, query: np.ndarray, train: np.ndarray, ratio: float) -> np.ndarray:
        if len(query) == 0 or len(train) < 2:
            return np.zeros((0, 2), dtype=np.int64)
        knn = self._bf.knnMatch(query, train, k=2)
        pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2 and m[0].distance < ratio * m[1].distance]
        out = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        if self.cross_check and len(out):
            # keep one query per train descriptor (the first): a repeated train point is a bad RANSAC vote
            _, first = np.unique(out[:, 1], return_index=True)
            out = out[np.sort(first)]
        return out


@hookimpl
def register_indexes(register):
    register("obindex", InvertedBinaryIndex, "incremental inverted index of merged binary words, TF-IDF votes (faiss)")


@hookimpl
def register_matchers(register):
    register("bruteforce", BruteForceMatcher, "OpenCV brute-force Hamming matcher with the ratio test")
