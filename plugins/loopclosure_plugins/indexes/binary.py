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
        self._added: dict[str, np.ndarray] = {}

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
            word_ids[fresh] = np.arange(self._words.ntotal, self._words.ntotal + int(fresh.sum()))
            self._words.add(np.ascontiguousarray(descriptors[fresh]))
            self._postings.new_words(int(fresh.sum()))
        distinct = self._postings.add_image(word_ids)
        self._added = {"words": distinct.astype(np.int32), "new_rows": np.flatnonzero(fresh).astype(np.int32)}

    def shrink(self) -> None:
        """Drop the postings' spare capacity (the flat word array is faiss's own)."""
        self._postings.shrink()

    def added_state(self) -> dict[str, np.ndarray]:
        """The last image added: its distinct words and the rows that became new words."""
        return self._added

    def add_restored(self, images: list[int], descriptors: list[np.ndarray],
                     states: list[dict[str, np.ndarray]]) -> None:
        """Add images from their stored states (a map's load): no search, one add for them all
        (a state: the image's distinct words, and the rows of its descriptors that became new words)."""
        import faiss

        start = total = self.words
        codes = []
        for d, state in zip(descriptors, states):
            d = np.ascontiguousarray(d, dtype=np.uint8)
            if self._words is None:
                self._words = faiss.IndexBinaryFlat(d.shape[1] * 8)
            rows = np.asarray(state["new_rows"], dtype=np.int64)
            words = state["words"]
            if (rows.size and rows[-1] >= d.shape[0]) or (len(words) and int(words[-1]) >= total + rows.size):
                raise ValueError("stored index state does not fit the image's descriptors")
            codes.append(d[rows])
            total += rows.size
        if total > start:
            self._words.add(np.ascontiguousarray(np.concatenate(codes)))
            self._postings.new_words(total - start)
        for state in states:
            self._postings.add_distinct(np.asarray(state["words"], dtype=np.int64))
        self._images += list(images)

    def search(self, descriptors: np.ndarray, ratio: float) -> dict[int, float]:
        if self._words is None or self._words.ntotal == 0 or descriptors.shape[0] == 0:
            return {}
        descriptors = np.ascontiguousarray(descriptors, dtype=np.uint8)
        k = 2 if self._words.ntotal >= 2 else 1
        dist, nearest = self._words.search(descriptors, k)
        return scores_by_image(self._postings, self._images, dist, nearest, self.max_distance, ratio)
