"""Word proposals: each location's bag of the index's shared words, ranked against a frame's."""

import numpy as np
import pytest

from loopclosure import LoopDetector
from loopclosure.config import load_config
from loopclosure.errors import ConfigError
from loopclosure.persistence import load_map, save_map
from loopclosure.types import WordIndex
from loopclosure.words import LocationWords

from test_detector import panorama_sequence


def test_the_location_sharing_the_most_distinctive_words_ranks_first():
    bags = LocationWords(16)
    bags.add(0, [0, 1, 2, 3, 3])  # word 3 is in every location: it weighs nothing
    bags.add(1, [3, 4, 5, 6])
    bags.add(2, [3, 7, 8, 9, 9])
    bags.admit(3)
    assert bags.most_similar([3, 7, 9], 3) == [2]  # the others share only word 3
    assert bags.most_similar([0, 4, 5, 6], 3) == [1, 0]
    assert bags.most_similar([4, 5, 6], 1) == [1]
    assert bags.most_similar([10, 11], 3) == []  # nothing shared
    assert bags.most_similar([4], 0) == []


def test_only_the_images_old_enough_to_be_candidates_count():
    bags = LocationWords(8)
    bags.add(0, [1, 2])
    bags.add(1, [5, 6])  # recent: not a candidate yet
    assert bags.most_similar([5, 6], 2) == []  # nothing admitted yet
    bags.admit(1)
    assert bags.counted == 1 and len(bags.pending) == 1
    assert bags.most_similar([5, 6], 2) == []
    bags.admit(2)
    assert bags.most_similar([5, 6], 2) == [1]
    assert bags.counts[1].tolist() == [0, 0, 0, 0, 0, 1, 1, 0] and bags.image_frequency.tolist()[5] == 1
    bags.admit(1)  # an earlier prefix changes nothing
    assert bags.counted == 2


def test_words_outside_the_vocabulary_are_refused():
    with pytest.raises(ValueError):
        LocationWords(0)
    with pytest.raises(ValueError, match=r"\[0, 4\)"):
        LocationWords(4).add(0, [1, 4])


@pytest.fixture(scope="module")
def sequence():
    frames, _ = panorama_sequence(n_out=24)
    return frames


def word_config(*extra):
    return load_config("large-scale", ["recent_window=8", "t_inliers=30", "word_proposals=2", "image_word_proposals=0",
                                       "image_search=index",
                                       *extra])


def test_the_ivf_index_shares_its_coarse_centroids_as_words(sequence):
    det = LoopDetector(word_config())
    assert det.params.word_proposals == 2 and isinstance(det._word_source, WordIndex)
    results = [det.process(img) for img in sequence[:16]]
    first = det.image_features[0]
    words = det.image_features.words(0)
    assert len(words) == len(first) and 0 <= words.min() and words.max() < det._word_source.vocabulary_size
    # eligible images are counted, each descriptor once
    assert det.words.counted > 0
    assert det.words.counts.sum() == sum(len(det.image_features[i]) for i in range(det.words.counted))
    assert all(r.candidate_locations for r in results[det.recent_window + 1:])


def test_an_index_without_shared_words_is_refused_by_name():
    with pytest.raises(ConfigError, match="word_proposals.*'obindex'"):
        LoopDetector(load_config(None, ["index.name=obindex", "word_proposals=1"]))


def test_by_default_one_location_is_proposed_by_words_where_the_index_has_them():
    assert LoopDetector(load_config(None, [])).word_proposals == 1  # auto: obindex-ivf
    without = LoopDetector(load_config(None, ["index.name=obindex"]))
    assert without.word_proposals == 0 and without.words is None
    assert LoopDetector(load_config("htmap", [])).word_proposals == 0
    assert LoopDetector(load_config(None, ["flat=true"])).words is None


def _bags(det):
    n = len(det.map.locations)
    return det.words.counted, det.words.counts[:n].tolist(), det.words.image_frequency.tolist()


def test_a_loaded_map_has_the_same_bags_and_proposals(sequence, tmp_path, monkeypatch):
    import loopclosure.mapstore as mapstore

    monkeypatch.setattr(mapstore, "ROWS_MIN_BYTES", 0)  # the words read from their file, as a large map's are
    det = LoopDetector(word_config())
    for img in sequence[:20]:
        det.process(img)
    save_map(det, tmp_path / "m.lcmap")
    restored, _ = load_map(tmp_path / "m.lcmap")
    assert isinstance(restored.image_features.sealed[0].arrays["feature_words"], mapstore.StoredRows)
    assert len(restored.words.pending) == 20  # every image waits for the first frame's eligible count
    for img in sequence[20:]:
        assert restored.process(img).candidate_locations == det.process(img).candidate_locations
    assert _bags(restored) == _bags(det)


def test_a_map_saved_without_words_has_them_assigned_on_load(sequence, tmp_path):
    det = LoopDetector(word_config("word_proposals=0"))
    for img in sequence[:20]:
        det.process(img)
    assert det.image_features.words(0) is None
    save_map(det, tmp_path / "m.lcmap")
    restored, _ = load_map(tmp_path / "m.lcmap", word_config())
    expected = LocationWords(restored.words.vocabulary_size)
    for image, location in enumerate(det.map.image_location):
        expected.add(location, restored._word_source.shared_words(det.image_features[image].descriptors))
    restored.words.admit(20)
    expected.admit(20)
    n = len(det.map.locations)
    assert restored.words.counts[:n].tolist() == expected.counts[:n].tolist() and restored.words.counts[:n].sum() > 0
    assert restored.words.image_frequency.tolist() == expected.image_frequency.tolist()


def test_the_float_index_shares_its_centroids_as_words():
    from loopclosure import plugins

    index = plugins.create("index", "float-index")
    rng = np.random.default_rng(0)
    d = rng.normal(size=(50, 64)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    words = index.shared_words(d)
    assert isinstance(index, WordIndex) and words.shape == (50,) and words.max() < index.vocabulary_size
    assert np.array_equal(words, np.argmax(d @ index.quantizer.centroids.T, axis=1))
