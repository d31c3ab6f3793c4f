"""An incremental inverted index of binary descriptors (in the spirit of OBIndex).

Descriptors of a new image that lie within ``merge_distance`` bits of an existing word join
that word, so the words of a location are the distinct appearances seen in it; each word
lists the images that hold it. A query descriptor that passes the ratio test against the
words votes, with the word's inverse document frequency, for every image holding that word.
Merging matters: without it, the same corner seen in consecutive images makes two nearly
equal nearest neighbours and the ratio test rejects exactly the stable features.
"""

from __future__ import annotations

import numpy as np

from ..faiss_threads import set_faiss_threads
from .postings import Postings, scores_by_image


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
