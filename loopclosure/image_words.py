"""The mapped images most like a frame by their fine words: an inverted file over every old-enough image.

A descriptor's fine word is the pair of its two nearest shared words (``WordIndex.shared_words``
with ``nearest=2``): with 1,024 coarse centroids that is a vocabulary of about a million words,
fine enough that a word shared by two images says they see the same thing, where one coarse word
is shared by a tenth of any place's features. An image scores the IDF of each fine word it shares
with the frame (each counted once), and a location is as similar as its best image. Where the
global descriptor ranks a revisit's location tenth or lower and the locations' bags of coarse
words (``loopclosure.words``) rank it no better, the image that shares the most fine words is
often still the right one: on the first 10,000 frames of two synthetic drives the best image's
location held a true match for about 98 % and 96 % of the loop queries, against about 93 % and
88 % for the best bag of coarse words (docs/scale.md).

Postings are kept in sorted runs (a log-structured merge: the images that become candidates in a
frame are one run, and two runs are merged whenever the newer holds at least half as many images
as the one before, up to ``RUN_IMAGES``), so a query looks its words up in one table per 6,765
images and a few small runs, and adding an image costs O(log n) amortised moves of its words.
About 2 bytes per (image, distinct fine word) are kept: some 2 KB per image of 1,000 ORB features.

With ``max_hamming`` each posting also keeps a 64-bit *signature* of its descriptor (``signatures``:
the first 64 bits of a binary descriptor, the signs of a float one's first 64 components), and a
shared fine word counts only where the frame's descriptor's signature is within ``max_hamming``
bits of the mapped one's: Hamming embedding (Jégou, Douze and Schmid, ECCV 2008). A fine word
says only that two descriptors fell between the same two centroids, which the descriptors of any
look-alike facade do as well; the same physical corner seen again also keeps most of its bits.
On seed 0's 21,815-frame drive, of the 124 loop queries that the flat search found and the
hierarchy missed, the two best locations by fine words held a true match for 9; with signatures
within 12 of 64 bits for 43, and for 398 of 400 queries the hierarchy found, against 395
(docs/scale.md). It costs 8 bytes per posting, and every descriptor is a posting (an image's
descriptors that share a fine word each keep their signature).

With ``detector.image_search = image_words`` the same scores also rank the images of the proposed
locations for the filter, in place of a search of each location's index of local features.

Where ``loopclosure._hamming`` is built (``loopclosure.hamming.kernels``), each run's postings are
gathered, compared and summed in one compiled pass, to the same scores bit for bit: 1.9 ms a frame
instead of 2.9 at 21,815 images of a synthetic drive (docs/scale.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import hamming

# Stop words: a fine word held by more than this share of the counted images (and by more than
# STOP_MINIMUM of them) is left out of a query. On the first 10,000 frames of two synthetic drives a
# query's words had 430,000 postings at the median, most of them in a few thousand common words;
# leaving out those above 2 % kept the best image's location right as often on one drive (98.3 %)
# and nearly as often on the other (96.2 % to 95.7 %) in 40 % of the time (docs/scale.md).
STOP_FRACTION = 0.02
STOP_MINIMUM = 20
# and a word held by more than this many counted images is always one: a query then gathers at most
# that many postings per word however large the map grows, where a share lets a word's postings
# grow with it. Above 25,000 images it makes the share smaller (1 % at 50,000, where a query of
# seed 0's drive took 3.1 ms instead of 5.8 and ranked the same two best locations for 89 % of 200
# frames; docs/scale.md); below that it leaves the share as it was.
STOP_MAXIMUM = 500
# a run of this many images or more keeps a table of where each word's postings start instead of
# a word per posting: a query's words are then found by indexing, not by binary search, and the
# run holds 2 bytes per posting (an image's offset in the run) instead of 8, plus 4 MB for the table
# (for 1,024 coarse words)
TABLE_IMAGES = 512
MERGE_BLOCK = 1 << 20  # postings placed at once when merging large runs
# no run grows past this many images: merging two runs of 10,000 images (20 million postings) held
# up a frame of a 21,815-frame drive for 0.3 s. With this cap runs stop at 6,765 images: on 30,000
# images of that drive's words the longest admit took 0.11 s instead of 0.36, a query 1.5 ms
# instead of 1.1 (one more table lookup per run) and the runs 85 MB instead of 73
RUN_IMAGES = 8192


@dataclass
class _Run:
    """Postings of the consecutive images [first, first + count), sorted by word and then image."""

    first: int
    count: int
    offsets: np.ndarray  # each posting's image, as its offset from ``first`` (uint16 where it fits)
    words: np.ndarray | None  # int32, each posting's word, ascending; None where the table says it
    starts: np.ndarray | None = None  # the table: where each word's postings start, and the end
    signatures: np.ndarray | None = None  # uint64, each posting's descriptor signature (max_hamming)

    def ranges(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where each query word's postings begin and end."""
        if self.starts is not None:
            return self.starts[query], self.starts[query + 1]
        return np.searchsorted(self.words, query, "left"), np.searchsorted(self.words, query, "right")

    def posting_words(self) -> np.ndarray:
        if self.words is not None:
            return self.words
        return np.repeat(np.arange(self.starts.size - 1, dtype=np.int32), np.diff(self.starts))

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.offsets, self.words, self.starts, self.signatures) if a is not None)


def _table(words: np.ndarray, vocabulary: int) -> np.ndarray:
    """Where each word's postings start in ``words`` (ascending), and the end."""
    starts = np.zeros(vocabulary ** 2 + 1, np.int32)
    np.cumsum(np.bincount(words, minlength=vocabulary ** 2), out=starts[1:])
    return starts


def _stable_order(words: np.ndarray) -> np.ndarray:
    """``np.argsort(words, kind="stable")`` for non-negative words, by one sort of each word with its
    position in the low bits: unique keys, so any sort is stable, and numpy's vectorised sort of
    int64 keys takes a third of the time of a stable argsort (a loaded map admits 8,192 images,
    some eight million words, at a time)."""
    bits = max(1, int(words.size - 1).bit_length())
    if not words.size or int(words.max()) >= 1 << (63 - bits):
        return np.argsort(words, kind="stable")
    keys = (words.astype(np.int64) << bits) | np.arange(words.size, dtype=np.int64)
    keys.sort()
    return keys & ((1 << bits) - 1)


def _offset_type(count: int):
    return np.uint16 if count <= 1 << 16 else np.int32


def _run(first: int, count: int, words: np.ndarray, images: np.ndarray, vocabulary: int,
         signed: np.ndarray | None = None) -> _Run:
    """A run of postings sorted by word then image (``images`` absolute; ``signed``: their signatures),
    stored as compactly as it allows."""
    offsets = (images - first).astype(_offset_type(count))
    if count < TABLE_IMAGES:
        return _Run(first, count, offsets, words.astype(np.int32), signatures=signed)
    return _Run(first, count, offsets, None, _table(words, vocabulary), signed)


def _merged(older: _Run, newer: _Run, vocabulary: int) -> _Run:
    """One run of two sorted ones, in linear time; within a word the older run's images come first.

    Each posting moves by the number of the other run's postings before it: the newer run's with a
    smaller word for an older posting, the older run's with a word up to its own for a newer one.
    Only those shifts are made per posting (4 bytes each), so merging the two largest runs of a long
    map does not hold a copy of both runs' words."""
    count = older.count + newer.count
    kind = _offset_type(count)
    signed = np.empty(older.offsets.size + newer.offsets.size, np.uint64) if older.signatures is not None else None
    if count < TABLE_IMAGES:  # small runs: placed by their words (a table would cost more than them)
        at = np.searchsorted(older.words, newer.words, "right") + np.arange(newer.words.size)
        words = np.empty(older.words.size + newer.words.size, np.int32)
        offsets = np.empty(words.size, kind)
        old = np.ones(words.size, bool)
        old[at] = False
        words[at], offsets[at] = newer.words, newer.offsets.astype(kind) + (newer.first - older.first)
        words[old], offsets[old] = older.words, older.offsets
        if signed is not None:
            signed[at], signed[old] = newer.signatures, older.signatures
        return _Run(older.first, count, offsets, words, signatures=signed)
    older_starts = older.starts if older.starts is not None else _table(older.words, vocabulary)
    newer_starts = newer.starts if newer.starts is not None else _table(newer.words, vocabulary)
    offsets = np.empty(older.offsets.size + newer.offsets.size, kind)
    for run, own, other, after in ((older, older_starts, newer_starts, 0), (newer, newer_starts, older_starts, 1)):
        before = other[after:other.size - 1 + after]  # the other run's postings before each word's (older first)
        moved = run.offsets.astype(kind) + (run.first - older.first) if run is newer else run.offsets
        # a block of words at a time, about MERGE_BLOCK postings each: what is held beside the runs stays small
        bounds = np.unique(np.searchsorted(own, np.arange(0, own[-1], MERGE_BLOCK), "right") - 1)
        for lo, hi in zip(bounds, np.append(bounds[1:], own.size - 1)):
            at = np.repeat(before[lo:hi], np.diff(own[lo:hi + 1]))
            at += np.arange(own[lo], own[hi], dtype=np.int32)
            offsets[at] = moved[own[lo]:own[hi]]
            if signed is not None:
                signed[at] = run.signatures[own[lo]:own[hi]]
    return _Run(older.first, count, offsets, None, older_starts + newer_starts, signed)


def fine_words(nearest: np.ndarray, vocabulary_size: int) -> np.ndarray:
    """Each descriptor's fine word from its two nearest shared words (rows x 2), distinct and ascending."""
    nearest = np.asarray(nearest, dtype=np.int32).reshape(-1, 2)
    words = np.sort(nearest[:, 0] * vocabulary_size + nearest[:, 1])
    if words.size < 2:
        return words
    keep = np.empty(words.size, bool)
    keep[0] = True
    np.not_equal(words[1:], words[:-1], out=keep[1:])
    return words[keep]


def signatures(descriptors: np.ndarray) -> np.ndarray:
    """Each descriptor's 64-bit signature: its first 64 bits where it is binary (uint8 rows), the signs
    of its first 64 components where it is float (fewer bits, zero-filled, for shorter descriptors)."""
    d = np.asarray(descriptors)
    if d.ndim != 2:
        raise ValueError(f"descriptors must be rows x D, got shape {d.shape}")
    bits = d[:, :8] if d.dtype == np.uint8 else np.packbits(d[:, :64] > 0, axis=1)
    out = np.zeros((len(d), 8), np.uint8)
    out[:, :bits.shape[1]] = bits
    return out.view("<u8").ravel()


# the (nearest, second nearest) pairs of a frame's descriptor's nearest shared words that each
# number of assignments looks up: its own fine word, that pair reversed, its nearest with its third
QUERY_PAIRS = ((0, 1), (1, 0), (0, 2))


def query_words(nearest: np.ndarray, assignments: int) -> np.ndarray:
    """The word pairs (rows x 2) a frame's descriptors look up, from their nearest shared words
    (rows x 2, or rows x 3 for three assignments): each descriptor's own fine word, and with
    ``assignments`` 2 or 3 also the pairs of ``QUERY_PAIRS`` after it. A revisit's descriptor that
    lies near the boundary of its words swaps its two nearest, or its second and third, and so
    has another fine word than the mapped one."""
    if not 1 <= assignments <= len(QUERY_PAIRS):
        raise ValueError(f"assignments must be in [1, {len(QUERY_PAIRS)}], got {assignments}")
    nearest = np.asarray(nearest)
    return np.concatenate([nearest[:, list(pair)] for pair in QUERY_PAIRS[:assignments]])


def nearest_needed(assignments: int) -> int:
    """How many nearest shared words per descriptor ``query_words`` takes for ``assignments``."""
    return 1 + max(max(pair) for pair in QUERY_PAIRS[:assignments])


class ImageWords:
    """Fine words of every mapped image, and the images (and their locations) most like a frame."""

    def __init__(self, vocabulary_size: int, stop_fraction: float = STOP_FRACTION,
                 stop_minimum: int = STOP_MINIMUM, max_hamming: int | None = None,
                 stop_maximum: int | None = STOP_MAXIMUM) -> None:
        if not 1 <= vocabulary_size <= 46340:  # vocabulary_size ** 2 fine words fit in int32
            raise ValueError(f"vocabulary_size must be in [1, 46340], got {vocabulary_size}")
        if max_hamming is not None and not 0 <= max_hamming <= 64:
            raise ValueError(f"max_hamming must be in [0, 64] bits of a signature, got {max_hamming}")
        self.vocabulary_size = vocabulary_size
        self.max_hamming = max_hamming  # None: every shared fine word counts, and no signature is kept
        self.stop_fraction, self.stop_minimum, self.stop_maximum = stop_fraction, stop_minimum, stop_maximum
        self.runs: list[_Run] = []
        self.frequency = np.zeros(0, np.int32)  # counted images holding each fine word (grown on demand)
        self.counted = 0  # images [0, counted) are in the runs
        # fine words of the images after them: each distinct word once, ascending, and None; with
        # max_hamming every descriptor's word in the descriptors' order, and their signatures
        self.pending: list[tuple[np.ndarray, np.ndarray | None]] = []
        # each mapped image's location, as the map's image_location list but an array: converting
        # that list every frame would cost more than the query
        self.locations = np.zeros(1024, np.int32)
        self.images = 0

    def add(self, location: int, nearest: np.ndarray, descriptors: np.ndarray | None = None) -> None:
        """The next mapped image: its location, each of its descriptors' two nearest shared words (rows
        x 2) and, with ``max_hamming``, the descriptors themselves (for their signatures)."""
        if self.max_hamming is None:
            entry = (fine_words(nearest, self.vocabulary_size), None)
        else:  # left in the descriptors' order: admitting sorts them all at once
            entry = self._signed_words(nearest, descriptors)
        if self.images == self.locations.size:
            self.locations = np.concatenate([self.locations, np.zeros_like(self.locations)])
        self.locations[self.images] = location
        self.images += 1
        self.pending.append(entry)

    def _signed_words(self, nearest: np.ndarray, descriptors: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Each row's fine word (not made distinct) and the signature of the descriptor it belongs to:
        ``nearest`` holds one row per descriptor, or a block of rows per assignment (``query_words``)."""
        nearest = np.asarray(nearest, dtype=np.int32).reshape(-1, 2)
        if descriptors is None:
            raise ValueError("image words with max_hamming need each image's descriptors for their signatures")
        signed = signatures(descriptors)
        if not len(nearest):
            return np.zeros(0, np.int32), np.zeros(0, np.uint64)
        if not len(signed) or len(nearest) % len(signed):
            raise ValueError(f"{len(nearest)} word rows for {len(signed)} descriptors")
        return nearest[:, 0] * self.vocabulary_size + nearest[:, 1], np.tile(signed, len(nearest) // len(signed))

    def admit(self, eligible: int) -> None:
        """Count the images up to ``eligible`` (the map's images old enough to be candidates)."""
        # at most RUN_IMAGES at a time: a loaded map admits all its images at once
        while (take := min(eligible - self.counted, len(self.pending), RUN_IMAGES)) > 0:
            self._admit(take)

    def _admit(self, take: int) -> None:
        entries = self.pending[:take]
        del self.pending[:take]
        sizes = np.array([w.size for w, _ in entries])
        flat = np.concatenate([w for w, _ in entries])
        images = np.repeat(np.arange(self.counted, self.counted + take, dtype=np.int32), sizes)
        order = _stable_order(flat)  # images ascending within a word
        words, images = flat[order], images[order]
        signed = None if self.max_hamming is None else np.concatenate([s for _, s in entries])[order]
        self.runs.append(_run(self.counted, take, words, images, self.vocabulary_size, signed))
        self.counted += take
        if words.size:
            top = int(words[-1]) + 1
            if top > self.frequency.size:
                grown = np.zeros(max(top, 2 * self.frequency.size), np.int32)
                grown[: self.frequency.size] = self.frequency
                self.frequency = grown
            # a word's frequency counts images: an image's repeated postings of a word (signatures) once
            new = np.concatenate([[True], (words[1:] != words[:-1]) | (images[1:] != images[:-1])])
            distinct = words[new]
            first = np.flatnonzero(np.concatenate([[True], distinct[1:] != distinct[:-1]]))
            self.frequency[distinct[first]] += np.diff(np.append(first, distinct.size)).astype(np.int32)
        while len(self.runs) >= 2 and 2 * self.runs[-1].count >= self.runs[-2].count and \
                self.runs[-1].count + self.runs[-2].count <= RUN_IMAGES:
            newer = self.runs.pop()
            self.runs.append(_merged(self.runs.pop(), newer, self.vocabulary_size))

    def scores(self, nearest: np.ndarray, descriptors: np.ndarray | None = None) -> np.ndarray:
        """Each counted image's score: the IDF of the fine words it shares with the frame (stop words left
        out). With ``max_hamming`` a word is shared where one of the image's descriptors on it has a
        signature within that many bits of the frame's descriptor's; ``descriptors`` are the frame's,
        whose rows ``nearest`` holds (a block of rows per assignment, as ``query_words`` gives)."""
        signed = None
        if self.max_hamming is None:
            query = fine_words(nearest, self.vocabulary_size)
        else:
            query, signed = self._signed_words(nearest, descriptors)
        scores = np.zeros(self.counted, np.float64)
        if not self.counted or not query.size:
            return scores
        inside = query < self.frequency.size
        df = np.zeros(query.size, np.int32)
        df[inside] = self.frequency[query[inside]]
        keep = (df > 0) & (df <= self.stop_images())
        query, df = query[keep], df[keep]
        idf = np.log((self.counted + 1.0) / df)
        if signed is not None:
            # each distinct word counts once per image, however many of the frame's descriptors fell on it:
            # the rows in word order, each with its word's number among the distinct ones
            order = np.argsort(query, kind="stable")
            query, idf, signed = query[order], idf[order], signed[keep][order]
            fresh = np.concatenate([[True], query[1:] != query[:-1]])
            word_of = np.cumsum(fresh) - 1
            word_idf = idf[fresh]
            distinct = int(word_of[-1]) + 1 if word_of.size else 0
            repeated = np.bincount(word_of)[word_of] > 1  # rows whose word another of the frame's descriptors has
        if hamming.kernels is not None:
            if signed is None:
                self._add_compiled(scores, query, np.arange(query.size), np.arange(query.size), idf, None)
            else:  # the words only one descriptor has first, as the loop below sums them
                rows = np.concatenate([np.flatnonzero(~repeated), np.flatnonzero(repeated)])
                self._add_compiled(scores, query, rows, word_of, word_idf, signed)
            return scores
        for run in self.runs:
            lo, hi = run.ranges(query)
            counts = hi - lo
            total = int(counts.sum())
            if not total:
                continue
            # the postings of every query word in one gather: positions lo .. hi - 1 of each
            starts = np.repeat(lo - np.cumsum(counts) + counts, counts)
            rows = np.arange(total) + starts
            if signed is None:
                scores[run.first:run.first + run.count] += np.bincount(run.offsets[rows], np.repeat(idf, counts),
                                                                        minlength=run.count)
                continue
            asked = np.repeat(np.arange(query.size), counts)
            close = np.flatnonzero(np.bitwise_count(run.signatures[rows] ^ signed[asked]) <= self.max_hamming)
            asked = asked[close]
            images, words = run.offsets[rows[close]].astype(np.int64), word_of[asked]
            # a word only one of the frame's descriptors has: its postings are sorted by image, so an
            # image's several descriptors on it are neighbours; the others are made distinct by sorting
            alone = ~repeated[asked]
            alone[1:] &= (images[1:] != images[:-1]) | (words[1:] != words[:-1])
            pairs = np.unique(images[repeated[asked]] * distinct + words[repeated[asked]])
            images = np.concatenate([images[alone], pairs // max(distinct, 1)])
            words = np.concatenate([words[alone], pairs % max(distinct, 1)])
            scores[run.first:run.first + run.count] += np.bincount(images, word_idf[words], minlength=run.count)
        return scores

    def _add_compiled(self, scores: np.ndarray, query: np.ndarray, rows: np.ndarray, row_word: np.ndarray,
                      word_idf: np.ndarray, signed: np.ndarray | None) -> None:
        """``scores``' sums in one compiled pass per run: each of the query's ``rows`` in turn adds its
        word's IDF to the images of its postings (within ``max_hamming`` of its signature where
        ``signed``), each image once per word; the same sums, in the same order, as the numpy loop."""
        rows, row_word = rows.astype(np.int64), row_word.astype(np.int64)
        word_idf = np.ascontiguousarray(word_idf, np.float64)
        for run in self.runs:
            lo, hi = run.ranges(query)
            last_word = np.full(run.count, -1, np.int64)
            hamming.kernels.score_postings(
                run.offsets, run.offsets.dtype == np.int32, run.offsets.size, lo.astype(np.int64),
                hi.astype(np.int64), query.size, rows, row_word, word_idf.size, word_idf, rows.size,
                signed, run.signatures if signed is not None else None, self.max_hamming or 0,
                last_word, scores[run.first:run.first + run.count], run.count)

    def stop_images(self) -> float:
        """The most counted images a word may be held by and still count in a query."""
        share = self.stop_fraction * self.counted
        if self.stop_maximum is not None:
            share = min(share, self.stop_maximum)
        return max(self.stop_minimum, share)

    def best_images(self, nearest: np.ndarray, limit: int, island: int = 0,
                    descriptors: np.ndarray | None = None) -> np.ndarray:
        """The best counted images that score above zero, best first (ties: the older image): enough
        of them to hold ``limit`` locations, where that many locations scored. An image scores the IDF
        of the fine words it shares with the frame (``scores``), or with ``island`` the sum of that
        over itself and the ``island`` images either side."""
        if limit <= 0 or not self.counted:
            return np.zeros(0, np.int64)
        return self.best_scored(self.scores(nearest, descriptors), limit, island)

    def best_scored(self, scores: np.ndarray, limit: int, island: int = 0) -> np.ndarray:
        """``best_images`` from the frame's ``scores`` (one per counted image) already computed."""
        if limit <= 0 or not self.counted:
            return np.zeros(0, np.int64)
        if island:  # consecutive views of a place each share some of its words
            scores = np.convolve(scores, np.ones(2 * island + 1))[island:island + scores.size]
        locations = self.locations[: self.counted]
        take = 64
        while True:  # widened until they hold ``limit`` locations or all that scored
            top = np.flatnonzero(scores > 0) if take >= scores.size else \
                np.argpartition(-scores, take)[:take]
            top = top[scores[top] > 0]
            top = top[np.lexsort((top, -scores[top]))]  # best first; ties: the older image
            if np.unique(locations[top]).size >= limit or take >= scores.size:
                return top
            take *= 4

    def locations_of(self, images: np.ndarray, limit: int) -> list[int]:
        """The first ``limit`` distinct locations of ``images``, in their order."""
        return list(dict.fromkeys(self.locations[images].tolist()))[:limit]

    def most_similar(self, nearest: np.ndarray, limit: int, island: int = 0,
                     descriptors: np.ndarray | None = None) -> list[int]:
        """Up to ``limit`` locations, most similar first, by the score of their best counted image
        (ties: the older image; ``island`` and ``descriptors`` as in ``best_images``); only locations
        with an image that shares a word."""
        return self.locations_of(self.best_images(nearest, limit, island, descriptors), limit)

    @property
    def nbytes(self) -> int:
        return sum(r.nbytes for r in self.runs) + self.frequency.nbytes + self.locations.nbytes + \
            sum(w.nbytes + (0 if s is None else s.nbytes) for w, s in self.pending)
