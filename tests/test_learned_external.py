"""Descriptors from a user function named package.module:function, per image or per batch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from loopclosure import plugins
from loopclosure.errors import LoopClosureError
from loopclosure.types import Frame

USER_MODULE = '''
import numpy as np

def per_image(image, scale=1.0):
    return np.array([image.mean(), image.std()]) * scale

def per_batch(images):
    return np.stack([[im.mean(), im.std()] for im in images])

def wrong(image):
    return np.zeros(5)
'''


@pytest.fixture
def user_module(tmp_path: Path, monkeypatch) -> str:
    (tmp_path / "my_descriptors.py").write_text(USER_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "my_descriptors"


def frames():
    rng = np.random.default_rng(0)
    return [Frame(i, rng.integers(0, 255, (8, 8, 3), dtype=np.uint8), name=f"{i}.png") for i in range(3)]


def test_per_image_and_per_batch_agree(user_module: str):
    a = plugins.create("descriptor", "external", function=f"{user_module}:per_image", dim=2, t_nn=1.0,
                       kwargs={"scale": 2.0})
    b = plugins.create("descriptor", "external", function=f"{user_module}:per_batch", dim=2, t_nn=1.0, mode="batch")
    fs = frames()
    np.testing.assert_allclose(a.describe_batch(fs), 2.0 * b.describe_batch(fs))
    np.testing.assert_allclose(b.describe(fs[1]), b.describe_batch(fs)[1])
    assert (a.dim, a.metric, a.default_t_nn) == (2, "euclidean", 1.0)


@pytest.mark.parametrize("spec,message", [
    ("no_colon", "package.module:function"),
    ("not_a_module_xyz:f", "cannot import"),
    ("my_descriptors:missing", "has no 'missing'"),
])
def test_bad_function_specs(user_module: str, spec: str, message: str):
    with pytest.raises(LoopClosureError, match=message):
        plugins.create("descriptor", "external", function=spec, dim=2, t_nn=1.0)


def test_wrong_output_shape_names_the_image(user_module: str):
    d = plugins.create("descriptor", "external", function=f"{user_module}:wrong", dim=2, t_nn=1.0)
    with pytest.raises(LoopClosureError, match="shape \\(5,\\) for image 0.png"):
        d.describe(frames()[0])


def test_bad_mode_and_metric(user_module: str):
    with pytest.raises(LoopClosureError, match="mode"):
        plugins.create("descriptor", "external", function=f"{user_module}:per_image", dim=2, t_nn=1.0, mode="x")
    with pytest.raises(LoopClosureError, match="metric"):
        plugins.create("descriptor", "external", function=f"{user_module}:per_image", dim=2, t_nn=1.0, metric="l1")
