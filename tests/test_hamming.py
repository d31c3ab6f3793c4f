"""The compiled Hamming searches give faiss's neighbours, and the compiled fine-word scores numpy's sums."""

import numpy as np
import pytest

from loopclosure import hamming
from loopclosure.image_words import ImageWords

needs_compiled = pytest.mark.skipif(not hamming.compiled(), reason="loopclosure._hamming is not built here "
                                    "(no C compiler when the package was installed)")


def codes_near(rng, centres: np.ndarray, rows: int, flip: float) -> np.ndarray:
    """Codes near random ones of ``centres``: many equal distances, as real descriptors have."""
    picked = centres[rng.integers(0, len(centres), rows)].copy()
    return picked ^ np.packbits(rng.random((rows, centres.shape[1] * 8)) < flip, axis=1)


@needs_compiled
@pytest.mark.parametrize("bytes_", [32, 61, 8])  # ORB's 32, AKAZE's 61 (no whole 64-bit words), BRIEF-64's 8
@pytest.mark.parametrize("k", [1, 2, 4, 7])
def test_the_k_nearest_codes_are_faiss_s_ties_included(bytes_, k):
    rng = np.random.default_rng(k * 100 + bytes_)
    centres = rng.integers(0, 256, (40, bytes_), dtype=np.uint8)
    codes = codes_near(rng, centres, 300, 0.1)
    queries = codes_near(rng, centres, 203, 0.1)  # not a multiple of four: the rows after the blocks too
    dist, idx = hamming.knn(queries, codes, k)
    want_dist, want_idx = hamming.faiss_knn(queries, codes, k)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(dist, want_dist)


@needs_compiled
def test_fewer_codes_than_asked_for_leave_the_rest_unfound():
    rng = np.random.default_rng(1)
    codes = rng.integers(0, 256, (3, 32), dtype=np.uint8)
    dist, idx = hamming.knn(rng.integers(0, 256, (5, 32), dtype=np.uint8), codes, 5)
    assert (idx[:, 3:] == -1).all() and (np.sort(idx[:, :3], axis=1) == [0, 1, 2]).all()
    assert (np.diff(dist[:, :3], axis=1) >= 0).all()


@pytest.mark.parametrize("compiled", [True, False])
@pytest.mark.parametrize("bytes_", [32, 61])
def test_mutual_search_gives_each_code_its_nearest_query(monkeypatch, compiled, bytes_):
    if compiled and not hamming.compiled():
        pytest.skip("loopclosure._hamming is not built here")
    if not compiled:
        monkeypatch.setattr(hamming, "kernels", None)  # faiss's two searches
    rng = np.random.default_rng(bytes_)
    centres = rng.integers(0, 256, (30, bytes_), dtype=np.uint8)
    queries, codes = codes_near(rng, centres, 150, 0.08), codes_near(rng, centres, 170, 0.08)
    dist, idx, nearest_query = hamming.mutual_knn(queries, codes)
    want_dist, want_idx = hamming.faiss_knn(queries, codes, 2)
    _, back = hamming.faiss_knn(codes, queries, 1)
    np.testing.assert_array_equal(idx, want_idx)
    np.testing.assert_array_equal(dist, want_dist)
    np.testing.assert_array_equal(nearest_query, back[:, 0])


def test_codes_of_different_sizes_are_refused():
    with pytest.raises(ValueError, match="32 bytes against codes of 16"):
        hamming.knn(np.zeros((2, 32), np.uint8), np.zeros((2, 16), np.uint8), 1)
    with pytest.raises(ValueError, match="rows x bytes"):
        hamming.mutual_knn(np.zeros(32, np.uint8), np.zeros((2, 32), np.uint8))
    with pytest.raises(ValueError, match="k must be"):
        hamming.knn(np.zeros((2, 32), np.uint8), np.zeros((2, 32), np.uint8), 0)


@needs_compiled
@pytest.mark.parametrize("max_hamming", [None, 12])
@pytest.mark.parametrize("table_images", [512, 16])  # 16: the larger runs keep word tables
def test_compiled_fine_word_scores_are_numpy_s_to_the_bit(monkeypatch, max_hamming, table_images):
    import loopclosure.image_words as image_words

    monkeypatch.setattr(image_words, "TABLE_IMAGES", table_images)
    monkeypatch.setattr(image_words, "RUN_IMAGES", 64)
    rng = np.random.default_rng(3)
    vocabulary = 24  # few fine words: each is shared by many images and by several of a frame's descriptors
    centres = rng.integers(0, 256, (12, 32), dtype=np.uint8)
    iw = ImageWords(vocabulary, stop_fraction=0.5, stop_minimum=3, max_hamming=max_hamming)
    for image in range(300):
        rows = int(rng.integers(0, 40))
        iw.add(image // 7, rng.integers(0, vocabulary, (rows, 2)), codes_near(rng, centres, rows, 0.05))
    iw.admit(300)
    assert len(iw.runs) > 1
    for frame in range(10):
        descriptors = codes_near(rng, centres, 60, 0.05)
        nearest = rng.integers(0, vocabulary, (60, 2))
        query = np.concatenate([nearest, nearest[:, ::-1]]) if max_hamming else nearest
        compiled = iw.scores(query, descriptors)
        with monkeypatch.context() as numpy_only:
            numpy_only.setattr(hamming, "kernels", None)
            summed_by_numpy = iw.scores(query, descriptors)
        assert compiled.any()
        np.testing.assert_array_equal(compiled, summed_by_numpy)


@needs_compiled
def test_the_compiled_searches_refuse_arrays_of_the_wrong_size():
    queries, codes = np.zeros((2, 32), np.uint8), np.zeros((3, 32), np.uint8)
    with pytest.raises(ValueError, match="distances holds 4 bytes, expected 8"):
        hamming.kernels.knn(queries, 2, codes, 3, 32, 1, np.empty(1, np.int32), np.empty(2, np.int64))
    with pytest.raises(ValueError, match="code nearest holds"):
        hamming.kernels.mutual(queries, 2, codes, 3, 32, np.empty(4, np.int32), np.empty(4, np.int64),
                               np.empty(3, np.int32), np.empty(2, np.int64))
    offsets = np.array([0, 1, 5], np.uint16)  # the last names image 5 of a run of 2
    one = np.zeros(1, np.int64)
    with pytest.raises(ValueError, match="posting 2 names an image outside the run"):
        hamming.kernels.score_postings(offsets, False, 3, one, np.array([3]), 1, one, one, 1, np.ones(1), 1,
                                       None, None, 0, np.full(2, -1, np.int64), np.zeros(2), 2)
    with pytest.raises(ValueError, match="posting range"):
        hamming.kernels.score_postings(offsets, False, 3, one, np.array([4]), 1, one, one, 1, np.ones(1), 1,
                                       None, None, 0, np.full(2, -1, np.int64), np.zeros(2), 2)
