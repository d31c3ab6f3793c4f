"""Descriptors from files: matrix keyed by index or name, one file per image, clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from loopclosure import plugins
from loopclosure.errors import LoopClosureError
from loopclosure.types import Frame

IMAGE = np.zeros((4, 4), np.uint8)


def test_npy_matrix_by_index(tmp_path: Path):
    m = np.arange(12, dtype=np.float32).reshape(4, 3)
    np.save(tmp_path / "d.npy", m)
    d = plugins.create("descriptor", "precomputed", path=str(tmp_path / "d.npy"), metric="euclidean")
    assert (d.dim, d.metric) == (3, "euclidean")
    np.testing.assert_array_equal(d.describe(Frame(2, IMAGE)), m[2])
    np.testing.assert_array_equal(d.describe_batch([Frame(3, IMAGE), Frame(0, IMAGE)]), m[[3, 0]])
    assert d.default_t_nn == pytest.approx(np.sqrt(27))  # every consecutive step is (3, 3, 3)
    with pytest.raises(LoopClosureError, match="no row for image 9.png"):
        d.describe(Frame(9, IMAGE, name="9.png"))


def test_npz_by_name_and_declared_threshold(tmp_path: Path):
    m = np.eye(3)
    np.savez(tmp_path / "d.npz", descriptors=m, names=np.array(["a.jpg", "b.jpg", "c.jpg"]))
    d = plugins.create("descriptor", "precomputed", path=str(tmp_path / "d.npz"), metric="cosine", key="name",
                       t_nn=0.5)
    np.testing.assert_array_equal(d.describe(Frame(0, IMAGE, name="c.png")), m[2])
    assert d.default_t_nn == 0.5 and d.metric == "cosine"
    with pytest.raises(LoopClosureError, match="no row for image z.png"):
        d.describe(Frame(0, IMAGE, name="z.png"))


def test_one_file_per_image(tmp_path: Path):
    for name, vec in (("1", [1.0, 0.0]), ("2", [0.0, 1.0]), ("3", [1.0, 2.0, 3.0])):
        np.save(tmp_path / f"{name}.npy", np.array(vec))
    d = plugins.create("descriptor", "precomputed", path=str(tmp_path), metric="euclidean", key="name")
    np.testing.assert_array_equal(d.describe(Frame(0, IMAGE, name="2.jpg")), [0.0, 1.0])
    with pytest.raises(LoopClosureError, match="3.jpg has 3 values"):
        d.describe(Frame(0, IMAGE, name="3.jpg"))
    with pytest.raises(LoopClosureError, match="for image 4.jpg"):
        d.describe(Frame(0, IMAGE, name="4.jpg"))


@pytest.mark.parametrize("options,message", [
    ({"metric": "manhattan"}, "metric must be one of"),
    ({"metric": "euclidean", "key": "time"}, "key must be"),
    ({"metric": "euclidean", "key": "name"}, "names"),
])
def test_bad_options(tmp_path: Path, options: dict, message: str):
    np.save(tmp_path / "d.npy", np.ones((3, 2)))
    with pytest.raises(LoopClosureError, match=message):
        plugins.create("descriptor", "precomputed", path=str(tmp_path / "d.npy"), **options)


def test_metric_must_be_declared_and_file_must_exist(tmp_path: Path):
    with pytest.raises(LoopClosureError, match="metric"):
        plugins.create("descriptor", "precomputed", path=str(tmp_path / "d.npy"))
    with pytest.raises(LoopClosureError, match="no such file"):
        plugins.create("descriptor", "precomputed", path=str(tmp_path / "d.npy"), metric="euclidean")
