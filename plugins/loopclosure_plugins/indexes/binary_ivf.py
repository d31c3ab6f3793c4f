"""A sub-linear variant of the inverted binary index: words in a faiss ``IndexBinaryIVF`` per location.

Every location's word index shares one coarse quantizer (fixed, shipped centroids; see
``binary_centroids``), so a query image's descriptors are assigned to their ``nprobe``
nearest centroids once per frame and that assignment is reused by every location searched
and by the merge step when the image is added (``search_preassigned``). A search then
compares each descriptor only with the words in its ``nprobe`` lists: about nprobe / nlist
of the location's words instead of all of them.

Semantics are those of ``obindex`` (merge within ``merge_distance`` bits, ratio test on the
two nearest words, TF-IDF votes) with the nearest words found among the probed lists: exact
with ``nprobe == nlist``, approximate otherwise. Everything is deterministic: the centroids
are fixed data, assignment and list scans do not depend on the thread count, and a map
rebuilt by re-adding its images in order gets the same lists bit for bit.

Adding an image reuses what the frame already computed: the descriptors' coarse assignment
places new words in their nearest list (``add_core``, no second quantisation), and when the
location was searched with the same descriptors (and has not changed since), the merge step
takes the nearest words from that search instead of scanning the lists again. Those search
results live on the shared quantizer only until it sees the next frame's descriptors, so the
reuse costs no memory per location. The merge step always asks for the same number of
neighbours as a search does, so a rebuild that never searched finds the same nearest words
as the run that did.
"""

from __future__ import annotations

import itertools
import threading

import numpy as np

from loopclosure import hamming
from loopclosure.errors import PluginError

from ..faiss_threads import set_faiss_threads
from .postings import Postings, scores_by_image


class SharedQuantizer:
    """A coarse quantizer over fixed centroids that remembers the assignment of the last array it saw.

    The detector hands the same descriptor array to every location it searches in a frame and
    then to the index it adds the image to; remembering one assignment (checked by content,
    not only identity) makes the quantizer's cost once per frame instead of once per location.
    ``searches`` holds the word searches made with that array (index token -> (words in the
    index then, distances, ids)); it is emptied when another array arrives.
    """

    def __init__(self, centroids: np.ndarray) -> None:
        import faiss

        self.centroids = centroids
        # binary centroids (uint8 codes) by Hamming distance, float ones (unit rows) by inner product
        self.nlist, self.code_size = centroids.shape
        self.index = (faiss.IndexBinaryFlat(self.code_size * 8) if centroids.dtype == np.uint8
                      else faiss.IndexFlatIP(self.code_size))
        self.index.add(centroids)
        self._lock = threading.Lock()
        self._last: tuple[np.ndarray, int, np.ndarray, np.ndarray] | None = None
        self.searches: dict[int, tuple[int, np.ndarray, np.ndarray]] = {}
        # whether an index searches or adds with this quantizer: until one does (with
        # detector.image_search=image_words none ever does), shared words need only their nearest
        self.probed = False

    def assign(self, descriptors: np.ndarray, nprobe: int) -> tuple[np.ndarray, np.ndarray]:
        """(distances, lists) of each descriptor's ``nprobe`` nearest centroids."""
        self.probed = True
        return self._assigned(descriptors, nprobe)

    def _assigned(self, descriptors: np.ndarray, nprobe: int) -> tuple[np.ndarray, np.ndarray]:
        with self._lock:
            last = self._last
            if (last is not None and last[1] == nprobe and last[0].shape == descriptors.shape
                    and np.array_equal(last[0], descriptors)):
                return last[2], last[3]
            dist, lists = self._search(descriptors, nprobe)
            self._last = (descriptors.copy(), nprobe, dist, lists)
            self.searches = {}
            return dist, lists

    def nearest_words(self, descriptors: np.ndarray, nprobe: int, nearest: int = 1) -> np.ndarray:
        """Each descriptor's nearest centroid (1-D), or its ``nearest`` nearest (rows x nearest), from
        the assignment of ``nprobe`` lists a search makes (a wider one where nprobe is smaller), or
        where no index searches, of only those (the search's cost grows with its width)."""
        lists = self._assigned(descriptors, max(nprobe, nearest) if self.probed else nearest)[1]
        return lists[:, 0].astype(np.int64) if nearest == 1 else lists[:, :nearest].astype(np.int64)

    def _search(self, descriptors: np.ndarray, nprobe: int) -> tuple[np.ndarray, np.ndarray]:
        if len(descriptors) == 0:
            return self.index.search(descriptors, nprobe)
        if self.centroids.dtype == np.uint8:  # self.index's neighbours, faster (benchmarks/hamming.py)
            return hamming.knn(descriptors, self.centroids, nprobe)
        # float centroids: one product and torch's top-k, a third of faiss's flat search (whose
        # per-query heap costs 16 ms of 1,000 XFeat descriptors against 1,024 centroids, this 6)
        import torch

        queries = torch.from_numpy(np.require(descriptors, np.float32, ["C", "W"]))  # a read-only map's rows copied
        similarity = queries @ torch.from_numpy(np.require(self.centroids, np.float32, ["C", "W"])).T
        dist, lists = torch.topk(similarity, nprobe, dim=1)
        return dist.numpy(), lists.numpy().astype(np.int64)


_QUANTIZERS: dict[str, SharedQuantizer] = {}
_TOKENS = itertools.count()
_QUANTIZERS_LOCK = threading.Lock()


def shared_quantizer(name: str, load=None) -> SharedQuantizer:
    """One quantizer per centroid set and process, shared by every index built with it (``load``: the
    centroids' reader, the binary sets' by default, imported only here so that ``python -m`` runs the
    centroid modules as scripts)."""
    if load is None:
        from .binary_centroids import load_centroids as load
    with _QUANTIZERS_LOCK:
        if name not in _QUANTIZERS:
            _QUANTIZERS[name] = SharedQuantizer(load(name))
        return _QUANTIZERS[name]


def faiss_ivf(quantizer: SharedQuantizer):
    """An empty faiss binary IVF over the shared centroids (not owned: ``quantizer`` keeps them alive)."""
    import faiss

    words = faiss.IndexBinaryIVF(quantizer.index, quantizer.code_size * 8, quantizer.nlist)
    words.own_fields = False
    return words


class IVFBinaryIndex:
    """Merged binary words in inverted lists over shared coarse centroids, with postings and TF-IDF votes."""

    descriptor_kinds = ("binary",)

    def __init__(self, merge_distance: int = 40, max_distance: int = 80, nprobe: int = 8,
                 centroids: str = "orb1024", threads: int | None = 1) -> None:
        if merge_distance < 0 or max_distance < 1:
            raise ValueError("merge_distance must be >= 0 and max_distance >= 1")
        set_faiss_threads(threads)
        self.quantizer = shared_quantizer(centroids)
        if not 1 <= nprobe <= self.quantizer.nlist:
            raise ValueError(f"nprobe must be in [1, {self.quantizer.nlist}] (the number of centroids)")
        self.merge_distance = merge_distance
        self.max_distance = max_distance
        self.nprobe = nprobe
        self.centroids = centroids
        self._words = None  # faiss.IndexBinaryIVF, built on the first add
        self._images: list[int] = []
        self._postings = Postings()
        self._token = next(_TOKENS)  # this index's key in the quantizer's searches
        self._added: dict[str, np.ndarray] = {}
        self._shrunk_at = 0  # words when last shrunk

    def __len__(self) -> int:
        return len(self._images)

    @property
    def words(self) -> int:
        return 0 if self._words is None else int(self._words.ntotal)

    @property
    def nbytes(self) -> int:
        """Approximate memory held: word codes and ids in the lists, and postings."""
        return self.words * (self.quantizer.code_size + 8) + self._postings.nbytes

    @property
    def vocabulary_size(self) -> int:
        return self.quantizer.nlist

    def shared_words(self, descriptors: np.ndarray, nearest: int = 1) -> np.ndarray:
        """Each descriptor's nearest shared centroid (or its ``nearest`` nearest): the assignment a
        search of this frame makes anyway."""
        return self.quantizer.nearest_words(self._checked(descriptors), self.nprobe, nearest)

    def _checked(self, descriptors: np.ndarray) -> np.ndarray:
        descriptors = np.ascontiguousarray(descriptors, dtype=np.uint8)
        if descriptors.ndim != 2 or descriptors.shape[1] != self.quantizer.code_size:
            raise PluginError(
                f"index plugin 'obindex-ivf': descriptors of {descriptors.shape[-1]} bytes, but centroids "
                f"{self.centroids!r} are {self.quantizer.code_size} bytes; pass index.options.centroids "
                "trained for these features (python -m loopclosure_plugins.indexes.binary_centroids)")
        return descriptors

    def _nearest(self, descriptors: np.ndarray, centroid_dist: np.ndarray, lists: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """The two nearest words of each descriptor (one while the index holds a single word),
        from the descriptors' coarse assignment (``SharedQuantizer.assign``)."""
        ntotal = int(self._words.ntotal)
        done = self.quantizer.searches.get(self._token)
        if done is not None and done[0] == ntotal:
            return done[1], done[2]
        dist, nearest = self._words.search_preassigned(descriptors, 2 if ntotal >= 2 else 1, lists, centroid_dist)
        self.quantizer.searches[self._token] = (ntotal, dist, nearest)
        return dist, nearest

    def add(self, image: int, descriptors: np.ndarray) -> None:
        import faiss

        descriptors = self._checked(descriptors)
        self._new_words()
        self._images.append(image)
        centroid_dist, lists = self.quantizer.assign(descriptors, self.nprobe)  # other descriptors: searches emptied
        word_ids = np.full(descriptors.shape[0], -1, dtype=np.int64)
        if self._words.ntotal and descriptors.shape[0]:
            dist, nearest = self._nearest(descriptors, centroid_dist, lists)
            close = (nearest[:, 0] >= 0) & (dist[:, 0] <= self.merge_distance)
            word_ids[close] = nearest[close, 0]
        fresh = word_ids < 0
        ids = np.arange(self._words.ntotal, self._words.ntotal + int(fresh.sum()), dtype=np.int64)
        word_ids[fresh] = ids
        # each new word goes to its nearest centroid's list, from the assignment already made
        fresh_lists = np.ascontiguousarray(lists[fresh, 0], dtype=np.int64)
        if ids.size:
            codes = np.ascontiguousarray(descriptors[fresh])
            self._words.add_core(ids.size, faiss.swig_ptr(codes), faiss.swig_ptr(ids), faiss.swig_ptr(fresh_lists))
            self._postings.new_words(ids.size)
        distinct = self._postings.add_image(word_ids)
        self._added = {"words": distinct.astype(np.int32), "new_rows": np.flatnonzero(fresh).astype(np.int32),
                       "lists": fresh_lists.astype(np.int16)}

    def _new_words(self) -> None:
        if self._words is None:
            self._words = faiss_ivf(self.quantizer)
            self._words.nprobe = self.nprobe

    def shrink(self) -> None:
        """Rewrite every list at its exact size and drop the postings' spare capacity.

        faiss grows each list's vectors by doubling, so a location's lists hold about half again
        what they use (61 bytes per word instead of 40, measured); a location the map has left
        rarely grows again, and a list copied once is exactly its size. The lists' order, and so
        every search, is unchanged.
        """
        if self._words is None or self._shrunk_at == self._words.ntotal:
            return
        import faiss

        old = faiss.downcast_InvertedLists(self._words.invlists)
        packed = faiss.ArrayInvertedLists(old.nlist, old.code_size)
        for list_no in range(old.nlist):
            size = old.list_size(list_no)
            if size:
                packed.add_entries(list_no, size, old.get_ids(list_no), old.get_codes(list_no))
        self._words.replace_invlists(packed, True)
        packed.this.disown()  # the index owns the packed lists now
        self._postings.shrink()
        self._shrunk_at = self._words.ntotal

    def added_state(self) -> dict[str, np.ndarray]:
        """The last image added: its distinct words, the rows that became new words, and their lists."""
        return self._added

    def add_restored(self, images: list[int], descriptors: list[np.ndarray],
                     states: list[dict[str, np.ndarray]]) -> None:
        """Add images from their stored states (a map's load): no quantisation, no search, one faiss
        add for them all. A state is the image's distinct words, the rows of its descriptors that
        became new words (their ids follow the index's count, in row order) and their lists."""
        import faiss

        self._new_words()
        start = total = self._words.ntotal
        codes, lists = [], []
        for d, state in zip(descriptors, states):
            d = self._checked(d)
            rows = np.asarray(state["new_rows"], dtype=np.int64)
            words = state["words"]
            if rows.size != len(state["lists"]) or (rows.size and rows[-1] >= d.shape[0]) or (
                    len(words) and int(words[-1]) >= total + rows.size):
                raise ValueError("stored index state does not fit the image's descriptors")
            codes.append(d[rows])
            lists.append(np.asarray(state["lists"], dtype=np.int64))
            total += rows.size
        if total > start:
            ids = np.arange(start, total, dtype=np.int64)
            code_rows = np.ascontiguousarray(np.concatenate(codes))
            list_nos = np.ascontiguousarray(np.concatenate(lists))
            self._words.add_core(ids.size, faiss.swig_ptr(code_rows), faiss.swig_ptr(ids), faiss.swig_ptr(list_nos))
            self._postings.new_words(ids.size)
        for state in states:
            self._postings.add_distinct(np.asarray(state["words"], dtype=np.int64))
        self._images += list(images)

    def search(self, descriptors: np.ndarray, ratio: float) -> dict[int, float]:
        if self._words is None or self._words.ntotal == 0 or descriptors.shape[0] == 0:
            return {}
        descriptors = self._checked(descriptors)
        dist, nearest = self._nearest(descriptors, *self.quantizer.assign(descriptors, self.nprobe))
        return scores_by_image(self._postings, self._images, dist, nearest, self.max_distance, ratio)
