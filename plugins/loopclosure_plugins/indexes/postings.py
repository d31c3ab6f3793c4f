"""Word -> image postings with TF-IDF voting and the ratio test on nearest words, shared by the index plugins.

Postings are singly linked lists in flat arrays (one ``next`` pointer per (word, image) pair,
one ``head`` per word), so adding an image is O(its words) and scoring touches only the
postings of the words a query voted for, never every pair of the location: the cost of a
search does not grow with the number of images a location holds, only with the votes cast.
"""

from __future__ import annotations

import numpy as np


class Growable:
    """An append-only 1-D array with amortised O(1) growth (by half its size: less idle capacity than doubling)."""

    def __init__(self, dtype=np.int32, fill: int = 0) -> None:
        self.data = np.full(1024, fill, dtype=dtype)
        self.fill = fill
        self.size = 0

    def extend(self, values: np.ndarray | int, count: int | None = None) -> None:
        n = int(np.size(values)) if count is None else count
        need = self.size + n
        if need > self.data.size:
            grown = np.full(max(need, self.data.size + self.data.size // 2), self.fill, dtype=self.data.dtype)
            grown[: self.size] = self.data[: self.size]
            self.data = grown
        self.data[self.size:need] = values
        self.size = need

    def shrink(self) -> None:
        """Drop the spare capacity (the next extend grows it again)."""
        if self.data.size > self.size:
            self.data = self.data[: self.size].copy()

    def widen(self, dtype) -> None:
        """Hold wider values from now on (the stored ones are kept)."""
        self.data = self.data.astype(dtype)

    @property
    def view(self) -> np.ndarray:
        return self.data[: self.size]

    @property
    def nbytes(self) -> int:
        return int(self.data.nbytes)


class Postings:
    """Which local images hold each word, and the TF-IDF score of a set of word votes."""

    def __init__(self) -> None:
        self.images = 0  # local images 0..images-1
        self.df = Growable(np.int32)  # images per word
        self.head = Growable(np.int32, fill=-1)  # newest pair of each word, -1 for none
        # the image of each pair: int16 while the location's images fit (500 by default, 200 in the
        # large-scale preset), 2 bytes per pair fewer; a larger one, as a flat search's, widens it
        self.pair_image = Growable(np.int16)
        self.pair_next = Growable(np.int32, fill=-1)  # the word's previous pair

    @property
    def words(self) -> int:
        return self.df.size

    def new_words(self, count: int) -> None:
        self.df.extend(0, count)
        self.head.extend(-1, count)

    def add_image(self, word_ids: np.ndarray) -> np.ndarray:
        """Record that the next local image holds ``word_ids`` (repeats are counted once); return its
        distinct words, ascending (what ``add_distinct`` takes to record the same again)."""
        unique = np.unique(word_ids)
        self.add_distinct(unique)
        return unique

    def add_distinct(self, unique: np.ndarray) -> None:
        """Record that the next local image holds the distinct, ascending words ``unique``."""
        local = self.images
        self.images += 1
        if local > np.iinfo(self.pair_image.data.dtype).max:
            self.pair_image.widen(np.int32)
        if unique.size == 0:
            return
        start = self.pair_image.size
        pairs = np.arange(start, start + unique.size, dtype=np.int32)
        self.pair_image.extend(local, unique.size)
        self.pair_next.extend(self.head.data[unique])
        self.head.data[unique] = pairs
        self.df.data[unique] += 1

    def shrink(self) -> None:
        for array in (self.df, self.head, self.pair_image, self.pair_next):
            array.shrink()

    def score(self, voted_words: np.ndarray) -> np.ndarray:
        """Score per local image: sum over the query's votes of the voted word's IDF, for every image holding it.

        The IDF is smoothed, log((1 + n) / df) over the n local images: the plain log(n / df) is
        zero for a word every image of the location holds, so a one-image location (common on a
        sparse sequence) could never be a candidate and a two-image one only by its unstable words.
        """
        words, votes = np.unique(voted_words, return_counts=True)
        weight = votes * np.log((1 + self.images) / np.maximum(self.df.data[words], 1))
        pair = self.head.data[words]
        nxt = self.pair_next.data
        img = self.pair_image.data
        hits, weights = [], []
        while pair.size:  # walk all voted words' lists at once; one step per posting depth
            hits.append(img[pair])
            weights.append(weight)
            pair = nxt[pair]
            keep = pair >= 0
            pair, weight = pair[keep], weight[keep]
        if not hits:
            return np.zeros(self.images, dtype=np.float64)
        # one bincount over every depth: it adds in the order np.add.at did per depth (the same
        # sums, bit for bit) at a fraction of the cost of one ufunc.at call per depth
        return np.bincount(np.concatenate(hits), np.concatenate(weights), minlength=self.images)

    @property
    def nbytes(self) -> int:
        return self.df.nbytes + self.head.nbytes + self.pair_image.nbytes + self.pair_next.nbytes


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
