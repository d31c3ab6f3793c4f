"""Nearest-image proposals through an HNSW graph: the exact search's locations, the eligible prefix
only, the same graph after a load, and the settings it needs."""

import cv2
import numpy as np
import pytest

from loopclosure import LoopDetector
from loopclosure.config import load_config
from loopclosure.errors import ConfigError
from loopclosure.locations import ImageDescriptors
from loopclosure.persistence import load_map, save_map

from test_detector import panorama_sequence


def drive_descriptors(rng, streets=12, per_street=150, passes=3, per_location=50, dim=32):
    """A drive over streets, each driven several times: a street's descriptors change slowly along
    it (a random walk from its own origin) and each pass sees them with new noise; every 50
    consecutive images are a location."""
    origins = rng.normal(0, 1.0, (streets, 1, dim))
    walk = origins + np.cumsum(rng.normal(0, 0.04, (streets, per_street, dim)), axis=1)
    order = [s for _ in range(passes) for s in rng.permutation(streets)]
    rows = np.concatenate([walk[s] + rng.normal(0, 0.02, walk[s].shape) for s in order]).astype(np.float32)
    return rows, np.arange(len(rows)) // per_location


def filled(search, rows, location, metric="euclidean"):
    images = ImageDescriptors(metric, search)
    for g, loc in zip(rows, location):
        images.append(g, int(loc))
    return images


@pytest.mark.parametrize("metric", ["euclidean", "cosine"])
def test_the_graph_proposes_the_exact_search_s_locations(metric):
    """Approximate, so measured: the nearest location always, the three nearest nearly always (on
    the real drives of docs/scale.md, 400 of 400 at 50,000 images)."""
    rng = np.random.default_rng(3)
    rows, location = drive_descriptors(rng)
    exact, graph = filled("exact", rows, location, metric), filled("hnsw", rows, location, metric)
    locations, same, queries = int(location.max()) + 1, 0, rng.integers(len(rows) // 3, len(rows), 150)
    for q in queries:  # a frame of a later pass, the 100 images before it too recent to be candidates
        want = exact.nearest_locations(rows[q], q - 100, locations, 3)
        got = graph.nearest_locations(rows[q], q - 100, locations, 3)
        assert len(got) == 3 and got[0] == want[0]
        same += got == want
    assert same >= 0.97 * len(queries)


def test_the_graph_keeps_to_the_images_old_enough_to_be_candidates():
    rng = np.random.default_rng(4)
    rows, location = drive_descriptors(rng)
    graph, exact = filled("hnsw", rows, location), filled("exact", rows, location)
    locations, eligible = int(location.max()) + 1, 600  # the first twelve locations
    for q in range(len(rows) - 300, len(rows), 7):  # the last pass: its own images are nearest, and too recent
        found = graph.nearest_locations(rows[q], eligible, locations, 3)
        assert len(found) == 3 and max(found) < 12
        assert found[0] == exact.nearest_locations(rows[q], eligible, locations, 3)[0]
    assert graph.nearest_locations(rows[0], 0, locations, 3) == []


def test_few_locations_near_the_query_widen_the_search():
    """The 64 nearest images lie in one location: the search looks further for the other two."""
    rng = np.random.default_rng(5)
    rows, location = drive_descriptors(rng, streets=1, per_street=1600, passes=1, per_location=400)
    graph = filled("hnsw", rows, location)
    assert graph.nearest_locations(rows[200], len(rows), 4, 3) == \
        filled("exact", rows, location).nearest_locations(rows[200], len(rows), 4, 3)
    assert len(graph.nearest_locations(rows[200], len(rows), 4, 3)) == 3


class Thumbnail:
    """A tiny euclidean descriptor: the grey image at 8 x 6, zero mean, unit norm."""

    name, dim, metric, default_t_nn = "thumbnail", 48, "euclidean", 0.5

    def describe(self, frame):
        small = cv2.resize(np.asarray(frame.image, np.float32), (8, 6), interpolation=cv2.INTER_AREA).ravel()
        small -= small.mean()
        return small / max(float(np.linalg.norm(small)), 1e-9)

    def describe_batch(self, frames):
        return np.stack([self.describe(f) for f in frames])


def graph_config(extra=()):
    return load_config("large-scale", ["recent_window=8", "t_inliers=30", "nearest_image_search=hnsw", *extra])


def outcomes(results):
    return [(r.location, r.loop.match if r.loop else None, r.candidate, r.candidate_inliers) for r in results]


def test_a_loaded_map_rebuilds_the_graph_and_continues_as_an_uninterrupted_run(tmp_path):
    frames, _ = panorama_sequence(n_out=24)
    whole = LoopDetector(graph_config(), descriptor=Thumbnail())
    assert whole.map.search == "hnsw"
    expected = outcomes([whole.process(img) for img in frames])
    first = LoopDetector(graph_config(), descriptor=Thumbnail())
    head = [first.process(img) for img in frames[:15]]
    save_map(first, tmp_path / "m.lcmap")
    restored, _ = load_map(tmp_path / "m.lcmap", descriptor=Thumbnail())
    assert restored.map.search == "hnsw" and len(restored.map.images._graph) == 15
    tail = [restored.process(img) for img in frames[15:]]
    assert outcomes(head + tail) == expected


def test_the_graph_s_settings_are_checked_and_auto_takes_it_where_it_fits():
    with pytest.raises(ConfigError, match="'phog' compares by chi2"):
        LoopDetector(graph_config())  # the default descriptor, PHOG
    with pytest.raises(ConfigError, match="max_proposals"):
        LoopDetector(graph_config(["max_proposals=null"]), descriptor=Thumbnail())
    with pytest.raises(ConfigError, match="location_distance=nearest_image"):
        LoopDetector(graph_config(["location_distance=descriptor"]), descriptor=Thumbnail())
    auto = ["nearest_image_search=auto"]
    assert LoopDetector(graph_config(auto), descriptor=Thumbnail()).map.search == "hnsw"
    assert LoopDetector(graph_config(auto)).map.search == "exact"  # PHOG's chi2
    # a flat search searches its one location whatever is near: no graph to keep up
    assert LoopDetector(graph_config(["flat=true"]), descriptor=Thumbnail()).map.search == "exact"
