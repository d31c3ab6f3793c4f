"""Image word proposals: an inverted file of every old-enough image's fine words (pairs of nearest shared words)."""

import numpy as np
import pytest

from loopclosure import LoopDetector, hookimpl, plugins
from loopclosure.config import load_config
from loopclosure.errors import ConfigError
from loopclosure.io import to_gray
from loopclosure.locations import UnindexedImages
from loopclosure.image_words import ImageWords, fine_words, nearest_needed, query_words, signatures
from loopclosure.persistence import load_map, save_map

from test_detector import REVISITS, panorama_sequence, revisit_loops_with_an_uninformative_descriptor

V = 64  # a small vocabulary: 4,096 fine words


def brute_scores(images: list[np.ndarray], query: np.ndarray, counted: int, stop: float = 1.0) -> np.ndarray:
    """Each of the first ``counted`` images' summed IDF of the fine words it shares with ``query``, but
    for those in more than ``stop`` of them."""
    words = [fine_words(x, V) for x in images[:counted]]
    df = {}
    for w in words:
        for word in w.tolist():
            df[word] = df.get(word, 0) + 1
    q = fine_words(query, V)
    return np.array([sum(np.log((counted + 1) / df[w]) for w in np.intersect1d(x, q).tolist()
                         if df[w] <= stop * counted) for x in words])


@pytest.mark.parametrize("table_images, merge_block", [(512, 1 << 20), (16, 1 << 20), (16, 7)])
def test_scores_are_the_idf_of_the_shared_fine_words_whatever_the_runs_merged(monkeypatch, table_images, merge_block):
    import loopclosure.image_words as image_words

    monkeypatch.setattr(image_words, "TABLE_IMAGES", table_images)  # 16: the larger runs keep word tables
    monkeypatch.setattr(image_words, "MERGE_BLOCK", merge_block)  # 7: those are merged in many blocks
    monkeypatch.setattr(image_words, "RUN_IMAGES", 40)  # runs stop growing at 40 images
    rng = np.random.default_rng(0)
    images = [rng.integers(0, V, (rng.integers(0, 60), 2)) for _ in range(150)]
    iw = ImageWords(V, stop_fraction=1.0, stop_minimum=0)
    query = np.vstack([images[90][:30], rng.integers(0, V, (20, 2))])
    for k, nearest in enumerate(images):
        iw.add(k // 10, nearest)
        iw.admit(max(0, k - 7))  # images become candidates seven frames late, one or more at a time
        if k % 37 == 0:
            assert np.allclose(iw.scores(query), brute_scores(images, query, iw.counted))
    assert iw.counted == 142 and len(iw.pending) == 8 and len(iw.runs) < 12
    assert np.allclose(iw.scores(query), brute_scores(images, query, 142))
    assert sum(run.count for run in iw.runs) == 142 and max(run.count for run in iw.runs) <= 40
    for run in iw.runs:  # sorted by word, then image, each posting an image of the run
        words = run.posting_words()
        assert np.all(np.diff(words) >= 0) and words.size == run.offsets.size
        same = words[1:] == words[:-1]
        assert np.all(np.diff(run.offsets.astype(int))[same] > 0) and run.offsets.max(initial=0) < run.count
    assert any(run.starts is not None for run in iw.runs) == (table_images == 16)


def brute_signed_scores(images, query, counted: int, max_hamming: int) -> np.ndarray:
    """As brute_scores, with ``images`` and ``query`` (nearest words, descriptors) pairs: a fine word
    counts where a descriptor of the image on it is within ``max_hamming`` bits of one of the query's."""
    df = {}
    for nearest, _ in images[:counted]:
        for word in fine_words(nearest, V).tolist():
            df[word] = df.get(word, 0) + 1
    q_words = query[0][:, 0] * V + query[0][:, 1]
    q_sigs = signatures(query[1])
    out = []
    for nearest, descriptors in images[:counted]:
        words, sigs = nearest[:, 0] * V + nearest[:, 1], signatures(descriptors)
        shared = {int(w) for w, s in zip(q_words, q_sigs)
                  if any(int(s ^ t).bit_count() <= max_hamming for t in sigs[words == w])}
        out.append(sum(np.log((counted + 1) / df[w]) for w in shared))
    return np.array(out)


def test_signatures_are_a_binary_descriptors_first_64_bits_and_a_float_ones_signs():
    binary = np.arange(64, dtype=np.uint8).reshape(2, 32)
    assert signatures(binary).tolist() == [int.from_bytes(bytes(range(8)), "little"),
                                           int.from_bytes(bytes(range(32, 40)), "little")]
    floats = np.zeros((1, 128), np.float32)
    floats[0, [0, 9, 63, 64]] = 1.0  # the 65th component is beyond the signature
    assert signatures(floats).tolist() == [int.from_bytes(np.packbits(floats[0, :64] > 0).tobytes(), "little")]
    assert signatures(np.ones((1, 3), np.float32)).tolist() == [0b11100000]  # a short descriptor: zero-filled


@pytest.mark.parametrize("table_images", [512, 16])
def test_with_signatures_a_word_is_shared_only_through_close_descriptors(monkeypatch, table_images):
    import loopclosure.image_words as image_words

    monkeypatch.setattr(image_words, "TABLE_IMAGES", table_images)
    monkeypatch.setattr(image_words, "MERGE_BLOCK", 7)
    monkeypatch.setattr(image_words, "RUN_IMAGES", 40)
    rng = np.random.default_rng(3)
    images = []
    for _ in range(120):
        n = int(rng.integers(0, 40))
        images.append((rng.integers(0, 8, (n, 2)), rng.integers(0, 256, (n, 32), dtype=np.uint8)))
    source_words, source = images[70]
    noisy = source[:20].copy()
    noisy[:10, :8] ^= np.uint8(1)  # 8 bits off: within 12; the other ten stay exact
    query = (np.vstack([source_words[:20], rng.integers(0, 8, (15, 2))]),
             np.vstack([noisy, rng.integers(0, 256, (15, 32), dtype=np.uint8)]))
    iw = ImageWords(V, stop_fraction=1.0, stop_minimum=0, max_hamming=12)
    for k, (nearest, descriptors) in enumerate(images):
        iw.add(k // 10, nearest, descriptors)
        iw.admit(max(0, k - 5))
        if k % 29 == 0:
            assert np.allclose(iw.scores(*query), brute_signed_scores(images, query, iw.counted, 12))
    iw.admit(120)
    scores = iw.scores(*query)
    assert np.allclose(scores, brute_signed_scores(images, query, 120, 12))
    # random descriptors share no word through close signatures: only the source image scores
    assert np.argmax(scores) == 70 and np.count_nonzero(scores) <= 3
    unsigned = ImageWords(V, stop_fraction=1.0, stop_minimum=0)
    for k, (nearest, _) in enumerate(images):
        unsigned.add(k // 10, nearest)
    unsigned.admit(120)
    assert np.count_nonzero(unsigned.scores(query[0])) > 100  # 8 x 8 words: every image shares some
    with pytest.raises(ValueError, match="descriptors"):
        iw.scores(query[0])


def test_a_look_alike_sharing_the_fine_words_scores_nothing_with_signatures():
    rng = np.random.default_rng(4)
    nearest = rng.integers(0, V, (50, 2))
    place = rng.integers(0, 256, (50, 32), dtype=np.uint8)
    look_alike = place.copy()
    look_alike[:, :8] = rng.integers(0, 256, (50, 8), dtype=np.uint8)  # the same words, other corners
    iw = ImageWords(V, max_hamming=12)
    for k, descriptors in enumerate([look_alike, place] + [rng.integers(0, 256, (50, 32), dtype=np.uint8)] * 30):
        iw.add(k, nearest if k < 2 else rng.integers(0, V, (50, 2)), descriptors)
    iw.admit(32)
    scores = iw.scores(nearest, place)
    assert scores[1] > 0 and scores[0] == 0
    assert iw.most_similar(query_words(nearest, 1), 1, descriptors=place) == [1]


def test_words_in_more_than_the_stop_share_of_the_images_are_left_out():
    rng = np.random.default_rng(2)
    common = rng.integers(0, V, (5, 2))  # in every image
    images = [np.vstack([common, rng.integers(0, V, (30, 2))]) for _ in range(100)]
    iw = ImageWords(V, stop_fraction=0.1, stop_minimum=5)
    for k, nearest in enumerate(images):
        iw.add(k, nearest)
    iw.admit(100)
    assert np.allclose(iw.scores(images[7]), brute_scores(images, images[7], 100, stop=0.1))
    assert iw.most_similar(images[7], 1) == [7]


def test_words_in_more_than_the_stop_count_of_images_are_left_out_whatever_the_share():
    rng = np.random.default_rng(4)
    common = rng.integers(0, V, (5, 2))  # in every image
    images = [np.vstack([common, rng.integers(0, V, (30, 2))]) for _ in range(100)]

    def mapped(stop_maximum: int | None) -> ImageWords:
        iw = ImageWords(V, stop_fraction=1.0, stop_minimum=5, stop_maximum=stop_maximum)
        for k, nearest in enumerate(images):
            iw.add(k, nearest)
        iw.admit(100)
        return iw

    iw = mapped(30)
    assert iw.stop_images() == 30
    assert np.allclose(iw.scores(images[7]), brute_scores(images, images[7], 100, stop=0.3))
    unbounded = mapped(None)
    assert unbounded.stop_images() == 100  # the share alone: the common words count
    assert np.allclose(unbounded.scores(images[7]), brute_scores(images, images[7], 100))


def test_the_location_of_the_image_sharing_the_most_fine_words_ranks_first():
    rng = np.random.default_rng(1)
    images = [rng.integers(0, V, (40, 2)) for _ in range(60)]
    iw = ImageWords(V, stop_fraction=1.0, stop_minimum=0)
    for k, nearest in enumerate(images):
        iw.add(k // 20, nearest)  # three locations of twenty images
    iw.admit(60)
    query = images[45].copy()  # location 2's image, a quarter of its words replaced
    query[:10] = rng.integers(0, V, (10, 2))
    assert iw.most_similar(query, 1) == [2]
    assert sorted(iw.most_similar(query, 3)) == [0, 1, 2]
    iw2 = ImageWords(V, stop_fraction=1.0, stop_minimum=0)
    for k, nearest in enumerate(images):
        iw2.add(k // 20, nearest)
    iw2.admit(40)  # image 45 is not yet a candidate: its location's other images only
    assert iw2.scores(query).shape == (40,)
    assert ImageWords(V).most_similar(query, 2) == []


def test_an_island_of_consecutive_images_outranks_one_image_sharing_more_words():
    rng = np.random.default_rng(3)
    V2 = 1024  # enough fine words that random images share next to none
    query = rng.integers(0, V2, (60, 2))
    images = [rng.integers(0, V2, (60, 2)) for _ in range(40)]
    images[5] = np.vstack([query[:20], images[5][20:]])  # location 0: one image shares 20 of the words
    for k in range(25, 30):  # location 1: five consecutive views share 12 each, a run of the place
        images[k] = np.vstack([query[(k - 25) * 8:(k - 25) * 8 + 12], images[k][12:]])
    iw = ImageWords(V2, stop_fraction=1.0, stop_minimum=0)
    for k, nearest in enumerate(images):
        iw.add(k // 20, nearest)
    iw.admit(40)
    assert iw.best_images(query, 1)[0] == 5 and iw.most_similar(query, 1) == [0]
    best = iw.best_images(query, 1, island=2)
    assert best[0] == 27 and iw.locations_of(best, 2) == [1, 0]  # the island's centre first
    one = ImageWords(V2, stop_fraction=1.0, stop_minimum=0)
    one.add(0, images[5])
    one.admit(1)
    assert one.best_images(query, 1, island=2).tolist() == [0]  # fewer images than an island


def test_a_fine_word_is_the_ordered_pair_of_nearest_shared_words():
    nearest = np.array([[3, 5], [5, 3], [3, 5], [0, 0]])
    assert fine_words(nearest, 10).tolist() == [0, 35, 53]
    with pytest.raises(ValueError, match="vocabulary_size"):
        ImageWords(50_000)


def test_more_assignments_look_up_the_pair_reversed_and_the_nearest_with_the_third():
    nearest = np.array([[3, 5, 7], [1, 2, 4]])
    assert [nearest_needed(n) for n in (1, 2, 3)] == [2, 2, 3]
    assert query_words(nearest[:, :2], 1).tolist() == [[3, 5], [1, 2]]
    assert query_words(nearest, 3).tolist() == [[3, 5], [1, 2], [5, 3], [2, 1], [3, 7], [1, 4]]
    with pytest.raises(ValueError, match="assignments"):
        query_words(nearest, 4)


def test_a_revisit_whose_descriptors_swapped_their_words_is_found_with_more_assignments():
    rng = np.random.default_rng(5)
    V2 = 1024  # enough fine words that random images share next to none
    images = [rng.integers(0, V2, (65, 3)) for _ in range(40)]
    place = images[30]
    query = np.vstack([place[:20][:, [1, 0, 2]],  # the revisit: 20 descriptors swapped their two nearest words,
                       place[20:40][:, [0, 2, 1]],  # 20 their second and third nearest,
                       rng.integers(0, V2, (25, 3))])  # and 25 match nothing of the place
    images[9][:25] = query[40:]  # a look-alike that holds those 25 of the frame's own fine words
    iw = ImageWords(V2, stop_fraction=1.0, stop_minimum=0)
    for k, nearest in enumerate(images):
        iw.add(k // 20, nearest[:, :2])
    iw.admit(40)
    shared = [iw.scores(query_words(query if n == 3 else query[:, :2], n))[30] for n in (1, 2, 3)]
    assert shared[0] == 0 < shared[1] < shared[2]
    assert iw.best_images(query_words(query[:, :2], 2), 1)[0] == 9
    assert iw.best_images(query_words(query, 3), 1)[0] == 30 and iw.most_similar(query_words(query, 3), 1) == [1]


@pytest.mark.parametrize("island, assignments", [(0, 1), (2, 1), (1, 3)])
def test_image_word_proposals_find_the_revisit_the_descriptor_does_not_propose(island, assignments):
    alone = revisit_loops_with_an_uninformative_descriptor(consistency="false")
    by_images = revisit_loops_with_an_uninformative_descriptor(consistency="false", image_word_proposals=1,
                                                               image_word_island=island,
                                                               image_word_assignments=assignments)
    assert by_images >= 0.8 * REVISITS and by_images >= 2 * alone, (alone, by_images)


class BlindIndex:
    """obindex-ivf whose search scores no image: only the image words can point at the revisit."""

    @hookimpl
    def register_indexes(self, register):
        from loopclosure_plugins.indexes.binary_ivf import IVFBinaryIndex

        class Blind(IVFBinaryIndex):
            def search(self, descriptors, ratio):
                return {}

        register("blind", Blind)


@pytest.fixture
def blind_index():
    plugin = BlindIndex()
    plugins.register(plugin)
    yield {"index.name": "blind"}
    plugins.unregister(plugin)


@pytest.mark.parametrize("max_hamming", ["null", "12"])
def test_the_images_sharing_the_most_fine_words_are_verified_when_no_search_scores_them(blind_index, max_hamming):
    unscored = revisit_loops_with_an_uninformative_descriptor(consistency="false", image_word_proposals=1,
                                                              image_word_max_hamming=max_hamming, **blind_index)
    verified = revisit_loops_with_an_uninformative_descriptor(consistency="false", image_word_proposals=1,
                                                              image_word_max_hamming=max_hamming,
                                                              verify_image_words=1, **blind_index)
    assert unscored == 0 and verified >= 0.8 * REVISITS, (unscored, verified)


@pytest.mark.parametrize("max_hamming", ["null", "12"])
def test_images_scored_by_their_fine_words_find_the_revisit_without_an_index_per_location(max_hamming):
    by_index = revisit_loops_with_an_uninformative_descriptor(consistency="false", image_word_proposals=1,
                                                              image_word_max_hamming=max_hamming)
    by_words = revisit_loops_with_an_uninformative_descriptor(consistency="false", image_word_proposals=1,
                                                              image_word_max_hamming=max_hamming,
                                                              image_search="image_words")
    assert by_words >= 0.8 * REVISITS and by_words >= by_index - 2, (by_index, by_words)


def test_the_filter_sees_the_fine_word_scores_of_the_proposed_locations_images():
    frames, _ = panorama_sequence(n_out=24)
    det = LoopDetector(config("image_search=image_words", "image_word_max_hamming=12"))
    seen = []
    update = det.filter.update
    det.filter.update = lambda likelihood: (seen.append(likelihood.copy()), update(likelihood))[1]
    for img in frames[:20]:
        det.process(img)
    assert all(isinstance(loc.index, UnindexedImages) for loc in det.map.locations)
    frame = det.features.extract(to_gray(frames[20]))
    result = det.process(frames[20])
    words = det._word_source.shared_words(frame.descriptors, nearest=2)
    expected = det.image_words.scores(words, frame.descriptors)
    proposed = [i for loc in result.candidate_locations for i in det.map.locations[loc].images if i < expected.size]
    scores = det._word_scores(result.candidate_locations, expected)
    assert scores and set(scores) <= set(proposed)
    assert all(scores[i] == expected[i] > 0 for i in scores)
    assert all(expected[i] == 0 for i in proposed if i not in scores)
    assert not np.all(seen[-1] == 1.0)  # the likelihood the filter took came from those scores


def test_scoring_images_by_fine_words_needs_their_proposals():
    with pytest.raises(ConfigError, match="image_search=image_words needs detector.image_word_proposals"):
        LoopDetector(load_config(None, ["image_search=image_words"]))


@pytest.mark.parametrize("search", ["index", "image_words"])
def test_a_map_scored_by_fine_words_loads_and_continues_as_the_run_did(tmp_path, search):
    """A map made without location indexes loads without reading its features for them, and goes
    on as the uninterrupted run; loaded with another image_search, its indexes are rebuilt."""
    frames, _ = panorama_sequence(n_out=24)
    det = LoopDetector(config("image_search=image_words"))
    for img in frames[:20]:
        det.process(img)
    save_map(det, tmp_path / "m.lcmap")
    restored, _ = load_map(tmp_path / "m.lcmap", config(f"image_search={search}"))
    if search == "image_words":
        def outcome(r):
            return r.candidate_locations, r.candidate, r.candidate_inliers, r.loop is not None

        for img in frames[20:]:
            assert outcome(restored.process(img)) == outcome(det.process(img))
    else:
        assert sum(len(loc.index) for loc in restored.map.locations) == 20
        assert all(not isinstance(loc.index, UnindexedImages) for loc in restored.map.locations)
        assert restored.process(frames[21]).candidate_locations


def test_verifying_image_words_needs_their_proposals():
    with pytest.raises(ConfigError, match="verify_image_words needs detector.image_word_proposals"):
        LoopDetector(load_config(None, ["verify_image_words=1"]))
    LoopDetector(load_config("large-scale", ["verify_image_words=1", "flat=true", "image_word_proposals=0"]))


def test_image_word_proposals_need_an_index_with_shared_words():
    with pytest.raises(ConfigError, match="image_word_proposals.*'obindex'"):
        LoopDetector(load_config(None, ["index.name=obindex", "image_word_proposals=1", "word_proposals=0"]))
    assert LoopDetector(load_config(None, [])).image_words is None  # off by default


def config(*extra):
    # with the bags of coarse words as well: both are rebuilt from the words stored per descriptor
    return load_config("large-scale", ["recent_window=8", "t_inliers=30", "image_word_proposals=2", "word_proposals=2",
                                       *extra])


@pytest.mark.parametrize("max_hamming", ["null", "12"])
def test_a_loaded_map_has_the_same_fine_words_and_proposals(tmp_path, max_hamming):
    frames, _ = panorama_sequence(n_out=24)
    det = LoopDetector(config(f"image_word_max_hamming={max_hamming}"))
    for img in frames[:20]:
        det.process(img)
    assert det.image_features.words(0).shape[1] == 2  # both nearest shared words are stored
    save_map(det, tmp_path / "m.lcmap")
    restored, _ = load_map(tmp_path / "m.lcmap")
    assert restored.image_words.max_hamming == det.image_words.max_hamming
    for img in frames[20:]:
        assert restored.process(img).candidate_locations == det.process(img).candidate_locations
    assert restored.image_words.counted == det.image_words.counted > 0
    descriptors = det.image_features[3].descriptors
    query = det._word_source.shared_words(descriptors, nearest=2)
    assert np.array_equal(restored.image_words.scores(query, descriptors), det.image_words.scores(query, descriptors))


def test_a_map_saved_without_image_words_has_them_assigned_on_load(tmp_path):
    frames, _ = panorama_sequence(n_out=24)
    det = LoopDetector(config("image_word_proposals=0", "image_search=index"))
    for img in frames[:20]:
        det.process(img)
    assert det.image_features.words(0).ndim == 1
    save_map(det, tmp_path / "m.lcmap")
    restored, _ = load_map(tmp_path / "m.lcmap", config())
    restored.image_words.admit(20)
    expected = ImageWords(restored.image_words.vocabulary_size, max_hamming=restored.image_words.max_hamming)
    for image, location in enumerate(det.map.image_location):
        descriptors = det.image_features[image].descriptors
        expected.add(location, restored._word_source.shared_words(descriptors, nearest=2), descriptors)
    expected.admit(20)
    descriptors = det.image_features[5].descriptors  # a frame like image 5
    query = restored._word_source.shared_words(descriptors, nearest=2)
    scores = restored.image_words.scores(query, descriptors)
    assert np.array_equal(scores, expected.scores(query, descriptors))
    assert scores[5] == scores.max() > 0


def test_chunks_with_one_word_and_with_two_per_descriptor_compact_into_a_map_that_loads(tmp_path):
    """A map written without image words and continued with them: its checkpoints' words differ in
    width; the chunk they are merged into keeps none, and a load assigns them again."""
    frames, _ = panorama_sequence(n_out=24)
    path = tmp_path / "m.lcmap"
    det = LoopDetector(config("image_word_proposals=0", "image_search=index"))
    for img in frames[:4]:
        det.process(img)
        save_map(det, path)
    det, _ = load_map(path, config())
    compacted = False
    for img in frames[4:16]:
        det.process(img)
        compacted |= save_map(det, path).compacted
    assert compacted
    for extra in ([], ["image_word_proposals=0", "image_search=index"]):  # the stored words read as one per descriptor, then as two
        restored, _ = load_map(path, config(*extra))
        restored.words.admit(16)
        det.words.admit(16)
        n = len(det.map.locations)
        assert restored.words.counts[:n].tolist() == det.words.counts[:n].tolist()
    restored, _ = load_map(path)
    assert restored.image_words.images == det.image_words.images == 16
    restored.image_words.admit(16)
    det.image_words.admit(16)
    descriptors = det.image_features[2].descriptors
    query = det._word_source.shared_words(descriptors, nearest=2)
    assert np.array_equal(restored.image_words.scores(query, descriptors), det.image_words.scores(query, descriptors))
    for img in frames[16:]:
        assert restored.process(img).candidate_locations == det.process(img).candidate_locations


def test_admitting_orders_postings_as_a_stable_sort_of_their_words():
    """The packed-key sort that admits images is a stable argsort, also where words need the high bits."""
    from loopclosure.image_words import _stable_order

    rng = np.random.default_rng(3)
    for n in (0, 1, 2, 1000, 50_000):
        words = rng.integers(0, 300, n).astype(np.int32)
        np.testing.assert_array_equal(_stable_order(words), np.argsort(words, kind="stable"))
    wide = np.array([2**31 - 1, 7, 7, 2**31 - 1, 0], np.int64)  # the largest int32 words still pack
    np.testing.assert_array_equal(_stable_order(wide), np.argsort(wide, kind="stable"))
    large = np.array([2**62, 7, 7, 2**62, 0], np.int64)  # too wide for the packed keys: argsort
    np.testing.assert_array_equal(_stable_order(large), np.argsort(large, kind="stable"))
