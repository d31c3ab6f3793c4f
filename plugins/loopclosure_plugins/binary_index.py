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
from loopclosure.types import Features

from .binary_postings import Postings


class InvertedBinaryIndex:
    """Words (merged binary descriptors) in a brute-force faiss binary index, with postings and TF-IDF votes.

    Every add and search compares with every word of the location: exact, and linear in the
    location's size (``obindex-ivf`` is the sub-linear variant).
    """

    descriptor_kinds = ("binary",)

    def __init__(self, merge_distance: int = 40, max_distance: int = 80, threads: int | None = 1) -> None:
        if merge_distance < 0 or max_distance < 1:
            raise ValueError("merge_distance must be >= 0 and max_distance >= 1")
        set_faiss_threads(threads)
        self.merge_distance = merge_distance
        self.max_distance = max_distance
        self._words = None  # faiss.IndexBinaryFlat, built on the first add (descriptor size known then)
        self._images: list[int] = []
        self._postings = Postings()

    def __len__(self) -> int:
        return len(self._images)

    @property
    def words(self) -> int:
        return 0 if self._words is None else int(self._words.ntotal)

    @property
    def nbytes(self) -> int:
        """Approximate memory held: word codes and postings."""
        return self.words * (0 if self._words is None else self._words.code_size) + self._postings.nbytes

    def add(self, image: int, descriptors: np.ndarray) -> None:
        import faiss

        descriptors = np.ascontiguousarray(descriptors, dtype=np.uint8)
        if self._words is None:
            self._words = faiss.IndexBinaryFlat(descriptors.shape[1] * 8)
        self._images.append(image)
        word_ids = np.full(descriptors.shape[0], -1, dtype=np.int64)
        if self._words.ntotal and descriptors.shape[0]:
            dist, nearest = self._words.search(descriptors, 1)
            close = dist[:, 0] <= self.merge_distance
            word_ids[close] = nearest[close, 0]
        fresh = word_ids < 0
        if fresh.any():
            start = self._words.ntotal
            self._words.add(descriptors[fresh])
            word_ids[fresh] = np.arange(start, start + int(fresh.sum()))
            self._postings.new_words(int(fresh.sum()))
        self._postings.add_image(word_ids)

    def search(self, descriptors: np.ndarray, ratio: float) -> dict[int, float]:
        if self._words is None or self._words.ntotal == 0 or descriptors.shape[0] == 0:
            return {}
        descriptors = np.ascontiguousarray(descriptors, dtype=np.uint8)
        k = 2 if self._words.ntotal >= 2 else 1
        dist, nearest = self._words.search(descriptors, k)
        return scores_by_image(self._postings, self._images, dist, nearest, self.max_distance, ratio)


def set_faiss_threads(threads: int | None) -> None:
    """Set faiss's OpenMP thread count for the process (None: leave it as it is).

    One thread is the default: a frame's searches are small (a thousand descriptors), results do
    not depend on the count, and on a machine whose cores are busy with other work, OpenMP's
    waiting threads cost far more than they save.
    """
    if threads is None:
        return
    if threads < 1:
        raise ValueError("threads must be >= 1 (or None to leave faiss's setting)")
    import faiss

    faiss.omp_set_num_threads(int(threads))


def ratio_test(dist: np.ndarray, nearest: np.ndarray, max_distance: int, ratio: float) -> np.ndarray:
    """Rows whose nearest word is within ``max_distance`` and ``ratio`` times closer than the second.

    With a single neighbour (a one-word location, or an approximate search that found one) the
    ratio test cannot apply and the distance bound alone decides.
    """
    good = (nearest[:, 0] >= 0) & (dist[:, 0] <= max_distance)
    if dist.shape[1] >= 2:
        second = nearest[:, 1] >= 0
        good &= ~second | (dist[:, 0] < ratio * dist[:, 1])
    return good


def scores_by_image(postings: Postings, images: list[int], dist: np.ndarray, nearest: np.ndarray,
                    max_distance: int, ratio: float) -> dict[int, float]:
    """The TF-IDF score of every image that got a vote, keyed by the caller's image id."""
    good = ratio_test(dist, nearest, max_distance, ratio)
    if not good.any():
        return {}
    scores = postings.score(nearest[good, 0])
    hit = np.flatnonzero(scores > 0)
    return dict(zip(np.asarray(images)[hit].tolist(), scores[hit].tolist()))


class BruteForceMatcher:
    """Exact brute-force Hamming matching (faiss) with Lowe's ratio test on the two nearest neighbours.

    faiss returns the neighbours as arrays, where OpenCV's ``knnMatch`` builds a Python object
    per match: the same pairs (exact search either way) in a third of the time. ``mutual``
    (the default) also keeps a pair only when the query descriptor is the nearest of the train
    one: in corridors, windows and tiled facades many query corners share one nearest train
    corner, and those one-to-many pairs are what lets a wrong place fit an epipolar model (on the
    real indoor set the most inliers a wrong pair gets drop from 45 to 30).
    """

    name = "bruteforce"
    descriptor_kinds = ("binary",)

    def __init__(self, mutual: bool = True, threads: int | None = 1) -> None:
        set_faiss_threads(threads)
        self.mutual = mutual

    def match(self, query: Features, train: Features, ratio: float) -> np.ndarray:
        import faiss

        query, train = query.descriptors, train.descriptors
        if len(query) == 0 or len(train) < 2:
            return np.zeros((0, 2), dtype=np.int64)
        query = np.ascontiguousarray(query, dtype=np.uint8)
        train = np.ascontiguousarray(train, dtype=np.uint8)
        index = faiss.IndexBinaryFlat(train.shape[1] * 8)
        index.add(train)
        dist, nearest = index.search(query, 2)
        good = np.flatnonzero(dist[:, 0] < ratio * dist[:, 1])
        out = np.stack([good, nearest[good, 0]], axis=1).astype(np.int64)
        if self.mutual and len(out):
            # only the matched train descriptors are searched back: a few hundred, not all of them
            matched = np.unique(out[:, 1])
            back = faiss.IndexBinaryFlat(query.shape[1] * 8)
            back.add(query)
            _, nearest_query = back.search(np.ascontiguousarray(train[matched]), 1)
            owner = np.full(len(train), -1, dtype=np.int64)
            owner[matched] = nearest_query[:, 0]
            out = out[owner[out[:, 1]] == out[:, 0]]
        return out


@hookimpl
def register_indexes(register):
    register("obindex", InvertedBinaryIndex, "incremental inverted index of merged binary words, TF-IDF votes (faiss)")


@hookimpl
def register_matchers(register):
    register("bruteforce", BruteForceMatcher, "exact brute-force Hamming matcher (faiss) with the ratio test and "
             "mutual nearest neighbours")
