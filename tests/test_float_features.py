"""Float local descriptors through the whole detector: index, matcher, verification, maps, resume, batches."""

import numpy as np
import pytest

from loopclosure import Features, LoopDetector, hookimpl, plugins
from loopclosure.config import load_config
from loopclosure.errors import PluginError
from loopclosure.persistence import load_map, save_map

from test_detector import is_true_loop, panorama_sequence


class ProjectedORB:
    """ORB's keypoints with their 256 bits projected to 64 unit floats: a float features plugin
    with no model to load, whose descriptors of the same corner stay alike."""

    name = "projected-orb"
    descriptor_kind = "float"
    default_t_inliers = 30
    default_t_inliers_weak = 15
    default_inlier_ratio = None
    default_t_inliers_ratio = 30

    def __init__(self) -> None:
        self.orb = plugins.create("features", "orb")
        self.projection = np.random.default_rng(0).normal(size=(256, 64)).astype(np.float32)

    def extract(self, gray):
        f = self.orb.extract(gray)
        signs = np.unpackbits(f.descriptors, axis=1).astype(np.float32) * 2 - 1
        d = signs @ self.projection
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        return Features(f.points, np.ascontiguousarray(d, dtype=np.float32))

    def extract_batch(self, grays):
        return [self.extract(g) for g in grays]


class FloatPlugin:
    @hookimpl
    def register_features(self, register):
        register("projected-orb", ProjectedORB, "ORB bits projected to 64 floats (tests)")


@pytest.fixture
def float_plugin():
    plugin = FloatPlugin()
    plugins.register(plugin, name="float-test")
    yield plugin
    plugins.unregister(plugin)


def config(*overrides):
    return load_config(None, ["features.name=projected-orb", "recent_window=10", *overrides])


def test_float_features_find_the_revisits_through_the_float_index_and_matcher(float_plugin):
    frames, positions = panorama_sequence()
    det = LoopDetector(config())
    assert det._index_spec.name == "float-index" and det.matcher.name == "mutual-nn"  # auto, by the kind
    loops = {r.index: r.loop.match for r in (det.process(f) for f in frames) if r.loop}
    assert len(loops) >= 15 and all(is_true_loop(positions, q, m) for q, m in loops.items())
    assert det.image_features[0].descriptors.dtype == np.float32


def test_float_maps_save_load_and_continue_like_an_uninterrupted_run(float_plugin, tmp_path):
    frames, _ = panorama_sequence()

    def outcome(results):
        return [(r.location, r.loop.match if r.loop else None, r.candidate, r.candidate_inliers) for r in results]

    expected = outcome(_run_all(LoopDetector(config()), frames))
    first = LoopDetector(config())
    head = _run_all(first, frames[:30])
    save_map(first, tmp_path / "float.lcmap")
    restored, manifest = load_map(tmp_path / "float.lcmap")
    assert manifest["plugins"]["index"]["name"] == "float-index"
    assert restored.image_features[3].descriptors.dtype == np.float32
    assert outcome(head + _run_all(restored, frames[30:])) == expected


def _run_all(det, frames):
    return [det.process(f) for f in frames]


def test_a_binary_index_refuses_float_features_in_one_line(float_plugin):
    with pytest.raises(PluginError, match="index plugin 'obindex-ivf' takes binary descriptors but features plugin "
                                          "'projected-orb' gives float ones"):
        LoopDetector(config("index.name=obindex-ivf"))
    with pytest.raises(PluginError, match="matcher plugin 'bruteforce' takes binary"):
        LoopDetector(config("matcher.name=bruteforce"))


def test_mutual_nearest_neighbours_keep_one_pair_per_corner():
    rng = np.random.default_rng(1)
    train = rng.normal(size=(50, 64)).astype(np.float32)
    train /= np.linalg.norm(train, axis=1, keepdims=True)
    near = train[:10] + 0.05 * rng.normal(size=(10, 64)).astype(np.float32)
    query = np.vstack([near, near[:1] + 0.2 * rng.normal(size=(1, 64)).astype(np.float32)])  # a second copy of 0
    query /= np.linalg.norm(query, axis=1, keepdims=True)
    matcher = plugins.create("matcher", "mutual-nn")
    pairs = matcher.match(Features(np.zeros((11, 2), np.float32), query),
                          Features(np.zeros((50, 2), np.float32), train), ratio=0.8)
    assert sorted(map(tuple, pairs.tolist())) == [(k, k) for k in range(10)]  # the farther copy is dropped


@pytest.mark.parametrize("options", [{}, {"ratio_test": True}, {"min_similarity": 0.3}, {"threads": None}])
def test_mutual_nearest_neighbours_are_those_of_the_definition(options):
    rng = np.random.default_rng(4)
    query, train = (rng.normal(size=(n, 16)).astype(np.float32) for n in (300, 200))
    query /= np.linalg.norm(query, axis=1, keepdims=True)
    train /= np.linalg.norm(train, axis=1, keepdims=True)
    s = query.astype(np.float64) @ train.T.astype(np.float64)
    expected = []
    for i in range(len(query)):
        j = int(s[i].argmax())
        second = np.sort(s[i])[-2]
        d = lambda x: np.sqrt(2 - 2 * x)
        if int(s[:, j].argmax()) == i and s[i, j] >= options.get("min_similarity", 0.0) and \
                (not options.get("ratio_test") or d(s[i, j]) < 0.8 * d(second)):
            expected.append((i, j))
    pairs = plugins.create("matcher", "mutual-nn", **options).match(
        Features(np.zeros((300, 2), np.float32), query), Features(np.zeros((200, 2), np.float32), train), ratio=0.8)
    assert pairs.dtype == np.int64 and list(map(tuple, pairs.tolist())) == expected and len(expected) >= 5


@pytest.mark.parametrize("index", ["float-index", "float-index-flat"])
def test_float_index_scores_the_image_that_holds_the_query(index):
    rng = np.random.default_rng(2)
    images = [rng.normal(size=(200, 64)).astype(np.float32) for _ in range(5)]
    images = [d / np.linalg.norm(d, axis=1, keepdims=True) for d in images]
    idx = plugins.create("index", index, nprobe=1024) if index == "float-index" else plugins.create("index", index)
    for k, d in enumerate(images):
        idx.add(10 + k, d)
    seen = images[3] + 0.05 * rng.normal(size=images[3].shape).astype(np.float32)
    scores = idx.search(seen / np.linalg.norm(seen, axis=1, keepdims=True), 0.8)
    assert max(scores, key=scores.get) == 13 and len(idx) == 5


def test_batches_give_the_results_of_one_frame_at_a_time(float_plugin):
    from loopclosure.runner import run

    from loopclosure import Frame

    images, _ = panorama_sequence(n_out=24)
    frames = [Frame(k, image) for k, image in enumerate(images)]
    one = run(frames, config())
    batched = run(frames, config(), batch=5)
    ahead = run(frames, config(), ahead=True)
    ahead_batched = run(frames, config(), batch=5, ahead=True)
    def outcome(result):
        return [(r.location, r.loop and r.loop.match, r.candidate_inliers) for r in result.frames]

    assert outcome(one) == outcome(batched) == outcome(ahead) == outcome(ahead_batched)
