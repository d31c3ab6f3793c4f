"""LoST: per-class pooling of backbone features with a pluggable segmentation source."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("torch")

from conftest import textured_image  # noqa: E402
from loopclosure import hookimpl, plugins  # noqa: E402
from loopclosure.errors import InputError, LoopClosureError  # noqa: E402
from loopclosure.types import Frame  # noqa: E402


def frame(seed: int, labels: np.ndarray | None, name: str = "") -> Frame:
    image = np.dstack([textured_image(seed + k, (64, 96)) for k in range(3)])
    return Frame(seed, image, name=name, labels=labels)


def halves(top: int, bottom: int) -> np.ndarray:
    labels = np.full((64, 96), bottom, np.int64)
    labels[:32] = top
    return labels


def test_needs_a_segmenter_and_says_what_to_configure():
    with pytest.raises(LoopClosureError, match="descriptor.options.segmenter.*frame-labels"):
        plugins.create("descriptor", "lost")


def test_frame_labels_shapes_blocks_and_determinism():
    d = plugins.create("descriptor", "lost", segmenter="frame-labels", num_classes=4, width=96, height=64)
    assert (d.dim, d.metric) == (4 * 112, "euclidean")
    frames = [frame(1, halves(0, 2)), frame(1, halves(0, 2)[::-1].copy()), frame(5, halves(1, 3))]
    g = d.describe_batch(frames)
    assert g.shape == (3, 4 * 112)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, rtol=1e-4)
    blocks = g.reshape(3, 4, 112)
    assert np.all(blocks[0, [1, 3]] == 0) and np.all(np.linalg.norm(blocks[0, [0, 2]], axis=1) > 0)
    np.testing.assert_allclose(d.describe(frames[0]), g[0], atol=1e-5)
    # same image, labels swapped between the halves: another descriptor; another class set: far away
    assert 0 < np.linalg.norm(g[0] - g[1]) < np.linalg.norm(g[0] - g[2])


def test_frame_labels_missing_or_bad():
    d = plugins.create("descriptor", "lost", segmenter="frame-labels", width=64, height=64)
    with pytest.raises(InputError, match="frame a.png.*Frame.labels"):
        d.describe(frame(0, None, "a.png"))
    with pytest.raises(InputError, match="frame b.png"):
        d.describe(frame(0, np.zeros((4, 4, 3), np.uint8), "b.png"))


class ThresholdSegmenter:
    """A segmenter plugin of the kind a user registers: bright pixels are class 1."""

    @hookimpl
    def register_segmenters(self, register):
        register("bright", lambda level=128: (lambda f: (f.image.mean(axis=-1) > level).astype(np.int32)))


def test_user_segmenter_plugin():
    plugin = ThresholdSegmenter()
    plugins.register(plugin)
    try:
        d = plugins.create("descriptor", "lost", segmenter="bright", segmenter_options={"level": 100},
                           num_classes=2, width=64, height=64)
        g = d.describe(frame(3, None))
        assert g.shape == (224,) and np.isclose(np.linalg.norm(g), 1.0, rtol=1e-4)
    finally:
        plugins.unregister(plugin)
