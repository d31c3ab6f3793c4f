import numpy as np

from loopclosure import plugins
from loopclosure.types import Features

rng = np.random.default_rng(0)


def random_descriptors(n: int) -> np.ndarray:
    return rng.integers(0, 256, (n, 32), dtype=np.uint8)


def features(descriptors: np.ndarray) -> Features:
    """Descriptors with keypoints anywhere: what a matcher is given."""
    return Features(np.zeros((len(descriptors), 2), np.float32), descriptors)


def flip_bits(d: np.ndarray, bits: int) -> np.ndarray:
    """Each descriptor with ``bits`` random bits flipped: the same corner seen again."""
    out = np.unpackbits(d, axis=1)
    for row in out:
        row[rng.choice(256, bits, replace=False)] ^= 1
    return np.packbits(out, axis=1)


def test_index_votes_for_the_image_that_holds_the_descriptors():
    index = plugins.create("index", "obindex")
    images = {i: random_descriptors(300) for i in range(5)}
    for i, d in images.items():
        index.add(i, d)
    assert len(index) == 5
    scores = index.search(flip_bits(images[3], 8), ratio=0.8)
    assert max(scores, key=scores.get) == 3
    assert scores[3] > 5 * max((s for i, s in scores.items() if i != 3), default=0.0)


def test_near_duplicates_merge_into_one_word_and_still_pass_the_ratio_test():
    index = plugins.create("index", "obindex", merge_distance=40)
    base = random_descriptors(200)
    index.add(0, base)
    index.add(1, flip_bits(base, 6))  # the next frame sees the same corners
    index.add(2, random_descriptors(200))
    assert index.words == 400  # image 1 merged into image 0's words
    scores = index.search(flip_bits(base, 10), ratio=0.8)
    assert scores[0] > 0 and scores[1] > 0
    assert scores.get(2, 0.0) < 0.1 * scores[0]


def test_empty_index_and_empty_query():
    index = plugins.create("index", "obindex")
    assert index.search(random_descriptors(10), 0.8) == {}
    index.add(7, random_descriptors(10))
    assert index.search(np.zeros((0, 32), np.uint8), 0.8) == {}


def test_bruteforce_matcher_ratio_test():
    matcher = plugins.create("matcher", "bruteforce")
    train = random_descriptors(100)
    pairs = matcher.match(features(flip_bits(train[:50], 5)), features(train), ratio=0.8)
    assert len(pairs) >= 48
    assert np.all(pairs[:, 0] == pairs[:, 1])


def test_bruteforce_matcher_finds_the_pairs_opencv_finds():
    import cv2

    rng = np.random.default_rng(3)
    train = random_descriptors(300)
    query = np.vstack([flip_bits(train[rng.choice(300, 150, replace=False)], 30), random_descriptors(100)])
    pairs = plugins.create("matcher", "bruteforce", mutual=False).match(features(query), features(train), ratio=0.8)
    knn = cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(query, train, k=2)
    expected = [(m.queryIdx, m.trainIdx) for m, n in knn if m.distance < 0.8 * n.distance]
    assert len(expected) > 100 and sorted(map(tuple, pairs.tolist())) == sorted(expected)


def test_mutual_matching_drops_one_to_many_pairs():
    """A repeated corner: several query descriptors whose nearest train descriptor is the same one
    keep only the pair that is nearest both ways; distinct corners keep their pairs."""
    train = random_descriptors(200)
    repeated = np.vstack([flip_bits(train[:1], b) for b in (2, 20, 30)])  # three copies of corner 0
    query = np.vstack([repeated, flip_bits(train[1:60], 3)])
    plain = plugins.create("matcher", "bruteforce", mutual=False).match(features(query), features(train), ratio=0.95)
    mutual = plugins.create("matcher", "bruteforce").match(features(query), features(train), ratio=0.95)
    assert sum(1 for q, t in plain.tolist() if t == 0) == 3
    assert [q for q, t in mutual.tolist() if t == 0] == [0]  # the closest copy, 2 bits away
    assert {(q, t) for q, t in mutual.tolist() if t != 0} == {(q, t) for q, t in plain.tolist() if t != 0}
