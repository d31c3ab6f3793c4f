"""The IVF word index: same semantics as obindex, exact at nprobe = nlist, deterministic, incremental."""

import faiss
import numpy as np
import pytest

from loopclosure import plugins
from loopclosure.errors import PluginError
from loopclosure_plugins.indexes.postings import Postings
from loopclosure_plugins.indexes.binary_ivf import shared_quantizer

NLIST = shared_quantizer("orb1024").nlist


def random_descriptors(rng, n: int) -> np.ndarray:
    return rng.integers(0, 256, (n, 32), dtype=np.uint8)


def flip_bits(rng, d: np.ndarray, bits: int) -> np.ndarray:
    """Each descriptor with ``bits`` random bits flipped: the same corner seen again."""
    out = np.unpackbits(d, axis=1)
    for row in out:
        row[rng.choice(256, bits, replace=False)] ^= 1
    return np.packbits(out, axis=1)


def sequence(seed: int, images: int = 12, per_image: int = 150):
    """Images that re-observe the previous image's corners (with noise) and see some new ones."""
    rng = np.random.default_rng(seed)
    out, current = [], random_descriptors(rng, per_image)
    for _ in range(images):
        out.append(current)
        keep = flip_bits(rng, current[: per_image // 2], 6)
        current = np.concatenate([keep, random_descriptors(rng, per_image - keep.shape[0])])
    return out, rng


def build(name: str, images, **options):
    index = plugins.create("index", name, **options)
    for i, d in enumerate(images):
        index.add(100 + i, d)
    return index


def test_exact_when_every_list_is_probed_equals_the_flat_index():
    images, rng = sequence(1)
    flat = build("obindex", images)
    ivf = build("obindex-ivf", images, nprobe=NLIST)
    assert ivf.words == flat.words  # the same merges
    for q in [flip_bits(rng, images[3], 10), flip_bits(rng, images[9][:80], 4), random_descriptors(rng, 100)]:
        a, b = flat.search(q, 0.8), ivf.search(q, 0.8)
        assert a.keys() == b.keys()
        assert all(a[k] == pytest.approx(b[k], rel=1e-12) for k in a)


def test_approximate_search_finds_the_revisited_image():
    images, rng = sequence(2, images=20)
    ivf = build("obindex-ivf", images, nprobe=16)
    scores = ivf.search(flip_bits(rng, images[7], 8), 0.8)
    best = max(scores, key=scores.get)
    assert best in (106, 107, 108)  # image 7, or a neighbour sharing half its corners
    assert scores[107] > 3 * max(s for i, s in scores.items() if abs(i - 107) > 1)


def test_ratio_test_rejects_ambiguous_words():
    rng = np.random.default_rng(3)
    base = random_descriptors(rng, 50)
    index = plugins.create("index", "obindex-ivf", nprobe=NLIST, merge_distance=0)
    index.add(0, base)
    index.add(1, flip_bits(rng, base, 2))  # two near-equal words per corner (no merging)
    assert index.words == 100
    query = flip_bits(rng, base, 10)  # 10 bits from one word, 8 to 12 from its twin: d1 / d2 >= 0.8
    assert index.search(query, 0.8) == {}
    lone = plugins.create("index", "obindex-ivf", nprobe=NLIST)
    lone.add(0, base)
    lone.add(1, random_descriptors(rng, 50))  # an unrelated image, so that base's words have IDF > 0
    assert set(lone.search(query, 0.8)) == {0}


def test_incremental_adds_equal_a_rebuild_and_votes_only_for_searched_words():
    images, rng = sequence(4)
    grown = plugins.create("index", "obindex-ivf")
    query = flip_bits(rng, images[2], 8)
    for i, d in enumerate(images):
        grown.add(i, d)
        if i == 5:
            early = grown.search(query, 0.8)
            assert set(early) <= set(range(6))
    rebuilt = build("obindex-ivf", images)
    late = grown.search(query, 0.8)
    assert late == {k - 100: v for k, v in rebuilt.search(query, 0.8).items()}
    assert len(grown) == len(images) and grown.words == rebuilt.words


@pytest.mark.parametrize("threads", [1, 2])
def test_deterministic_whatever_the_thread_count(threads):
    images, rng = sequence(5)
    query = flip_bits(rng, images[6], 9)
    before = faiss.omp_get_max_threads()
    try:
        reference = build("obindex-ivf", images, threads=1).search(query, 0.8)
        again = build("obindex-ivf", images, threads=threads).search(query, 0.8)
        assert faiss.omp_get_max_threads() == threads
    finally:
        faiss.omp_set_num_threads(before)
    assert again == reference and reference


def test_shared_quantizer_assignment_is_reused_only_for_equal_arrays():
    q = shared_quantizer("orb1024")
    rng = np.random.default_rng(6)
    a = random_descriptors(rng, 20)
    d1, l1 = q.assign(a, 4)
    b = a.copy()
    b[0, 0] ^= 0xFF
    d2, l2 = q.assign(b, 4)
    ref_d, ref_l = q.index.search(b, 4)
    assert np.array_equal(l2, ref_l) and np.array_equal(d2, ref_d)
    assert np.array_equal(q.assign(a, 4)[1], l1)


def test_wrong_descriptor_size_and_bad_options_are_clear_errors():
    index = plugins.create("index", "obindex-ivf")
    with pytest.raises(PluginError, match="centroids"):
        index.add(0, np.zeros((5, 64), np.uint8))
    with pytest.raises(PluginError, match="nprobe"):
        plugins.create("index", "obindex-ivf", nprobe=NLIST + 1)
    with pytest.raises(PluginError, match="cannot read centroids"):
        plugins.create("index", "obindex-ivf", centroids="/nonexistent/centroids.npz")


def test_postings_score_equals_tf_idf_over_all_pairs():
    rng = np.random.default_rng(7)
    p = Postings()
    holdings = []
    for _ in range(30):
        p.new_words(5) if p.words < 60 else None
        words = rng.integers(0, p.words, 12)
        holdings.append(np.unique(words))
        p.add_image(words)
    votes = rng.integers(0, p.words, 40)
    df = np.array([sum(w in h for h in holdings) for w in range(p.words)])
    counts = np.bincount(votes, minlength=p.words)
    idf = np.log((1 + len(holdings)) / np.maximum(df, 1))  # smoothed: a word every image holds still counts
    expected = np.array([sum(counts[w] * idf[w] for w in h) for h in holdings])
    assert np.allclose(p.score(votes), expected)


def test_postings_hold_images_past_the_narrow_range():
    """A flat search's one location outgrows 16-bit image numbers: they widen, the scores stay exact."""
    p = Postings()
    p.new_words(3)
    n = 40_000
    for i in range(n):
        p.add_distinct(np.array([0, 1 + i % 2]))
    assert p.pair_image.data.dtype == np.int32
    scores = p.score(np.array([2]))
    idf = np.log((1 + n) / (n // 2))
    assert scores[n - 1] == pytest.approx(idf) and scores[n - 2] == 0 and np.count_nonzero(scores) == n // 2


def test_add_after_a_search_equals_an_add_without_one():
    """The merge step reuses the frame's search when it can; a rebuild that never searched agrees."""
    images, rng = sequence(8, images=15)
    searched = plugins.create("index", "obindex-ivf")
    plain = plugins.create("index", "obindex-ivf")
    for i, d in enumerate(images):
        searched.search(d, 0.8)
        searched.search(flip_bits(rng, d, 3), 0.8)  # a different array: not reused for the add
        searched.search(d, 0.8)
        searched.add(i, d)
        plain.add(i, d)
    assert searched.words == plain.words
    for name in ("df", "head", "pair_image", "pair_next"):
        assert np.array_equal(getattr(searched._postings, name).view, getattr(plain._postings, name).view)
    query = flip_bits(rng, images[4], 8)
    assert searched.search(query, 0.8) == plain.search(query, 0.8)


def test_new_words_go_to_the_list_of_their_nearest_centroid():
    rng = np.random.default_rng(9)
    d = random_descriptors(rng, 300)
    index = plugins.create("index", "obindex-ivf", merge_distance=0)
    index.add(0, d)
    nearest = shared_quantizer("orb1024").assign(d, index.nprobe)[1][:, 0]
    invlists = index._words.invlists
    listed = np.full(d.shape[0], -1)
    for lst in range(NLIST):
        n = invlists.list_size(lst)
        if n:
            ids = faiss.rev_swig_ptr(invlists.get_ids(lst), n)
            listed[ids] = lst
    assert index.words == d.shape[0] and np.array_equal(listed, nearest)


def test_threads_option_sets_faiss_threads():
    before = faiss.omp_get_max_threads()
    try:
        plugins.create("index", "obindex-ivf", threads=2)
        assert faiss.omp_get_max_threads() == 2
        plugins.create("index", "obindex", threads=1)
        assert faiss.omp_get_max_threads() == 1
        faiss.omp_set_num_threads(2)
        plugins.create("index", "obindex-ivf", threads=None)  # leaves the setting alone
        assert faiss.omp_get_max_threads() == 2
        with pytest.raises(PluginError, match="threads"):
            plugins.create("index", "obindex-ivf", threads=0)
    finally:
        faiss.omp_set_num_threads(before)


@pytest.mark.parametrize("name", ["obindex-ivf", "obindex"])
def test_shrinking_keeps_every_search_and_later_add(name):
    images, rng = sequence(5, images=10)
    grown, shrunk = build(name, images[:8]), build(name, images[:8])
    shrunk.shrink()
    assert shrunk._postings.nbytes < grown._postings.nbytes
    queries = [flip_bits(rng, images[k], 5) for k in (1, 6, 9)]
    assert [shrunk.search(q, 0.8) for q in queries] == [grown.search(q, 0.8) for q in queries]
    for i in (8, 9):  # a shrunk location that grows again
        grown.add(i, images[i])
        shrunk.add(i, images[i])
    assert [shrunk.search(q, 0.8) for q in queries] == [grown.search(q, 0.8) for q in queries]


@pytest.mark.parametrize("name", ["obindex-ivf", "obindex"])
def test_an_index_restored_from_its_added_states_equals_the_one_that_searched(name):
    images, rng = sequence(6, images=10)
    original = plugins.create("index", name)
    states = []
    for i, d in enumerate(images):
        original.add(i, d)
        states.append({k: v.copy() for k, v in original.added_state().items()})
    restored = plugins.create("index", name)
    restored.add_restored([0, 1, 2], images[:3], states[:3])  # in batches, as a map's chunks give them
    restored.add_restored(list(range(3, 10)), images[3:], states[3:])
    for array in ("df", "head", "pair_image", "pair_next"):
        assert np.array_equal(getattr(restored._postings, array).view, getattr(original._postings, array).view)
    queries = [flip_bits(rng, images[k], 5) for k in (0, 4, 9)]
    assert [restored.search(q, 0.8) for q in queries] == [original.search(q, 0.8) for q in queries]
    with pytest.raises(ValueError, match="does not fit"):
        restored.add_restored([10], [images[0][:10]], [states[3]])
