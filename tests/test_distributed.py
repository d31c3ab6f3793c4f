"""Descriptor extraction for the precomputed plugin, spec paths, and --ray without Ray installed."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import textured_image
from loopclosure import plugins
from loopclosure.datasets import open_source
from loopclosure.distributed.describe import describe_source, plan_shards, write_descriptors
from loopclosure.distributed.paths import absolute_spec


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("images")
    for k in range(7):
        cv2.imwrite(str(folder / f"{k:02d}.png"), textured_image(k, (120, 160)))
    return folder


def test_shards_cover_the_set_once():
    shards = plan_shards(11, 4)
    assert [(s.start, s.stop) for s in shards] == [(0, 4), (4, 8), (8, 11)]
    assert plan_shards(0, 4) == []


def test_absolute_spec_keeps_names_and_options(tmp_path, monkeypatch):
    (tmp_path / "seq").mkdir()
    monkeypatch.chdir(tmp_path)
    assert absolute_spec("seq") == str(tmp_path / "seq")
    assert absolute_spec("nordland:seq?step=10") == f"nordland:{tmp_path / 'seq'}?step=10"
    assert absolute_spec("seq?step=2") == f"{tmp_path / 'seq'}?step=2"
    assert absolute_spec("kitti:missing/00") == "kitti:missing/00"  # not here: left for the loader to report


@pytest.mark.parametrize("suffix,key", [(".npz", "name"), (".npz", "index"), (".npy", "index")])
def test_describe_output_is_read_back_by_the_precomputed_plugin(images, tmp_path, suffix, key):
    result = describe_source(str(images), "phog?levels=2", batch=3)
    info = write_descriptors(result, tmp_path / f"d{suffix}", {"source": str(images)})
    meta = json.loads((tmp_path / f"d{suffix}.json").read_text())
    assert meta == info and meta["images"] == 7 and meta["metric"] == "chi2"
    direct = plugins.create("descriptor", "phog", levels=2)
    read = plugins.create("descriptor", "precomputed", path=str(tmp_path / f"d{suffix}"), metric=meta["metric"],
                          key=key, t_nn=meta["default_t_nn"])
    frames = open_source(str(images))
    for k in range(len(frames)):
        np.testing.assert_array_equal(read.describe(frames[k]), direct.describe(frames[k]).astype(np.float64))
    assert read.metric == direct.metric and read.default_t_nn == direct.default_t_nn


def test_describe_rejects_an_unknown_suffix_and_writes_nothing(images, tmp_path):
    from loopclosure.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["describe", str(images), "--descriptor", "phog", "--out", str(tmp_path / "d.csv")])
    assert exc.value.code == 1
    assert not list(tmp_path.iterdir())


def test_describe_command_writes_descriptors_and_settings(images, tmp_path):
    from loopclosure.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["describe", str(images), "--descriptor", "phog", "--out", str(tmp_path / "d.npz"), "--batch", "4"])
    assert exc.value.code == 0
    with np.load(tmp_path / "d.npz") as data:
        assert data["descriptors"].shape[0] == 7 and data["names"].tolist() == [f"{k:02d}.png" for k in range(7)]
    meta = json.loads((tmp_path / "d.npz.json").read_text())
    assert meta["batch"] == 4 and meta["ray"] is None and meta["descriptor_spec"].startswith("precomputed?path=")


@pytest.mark.parametrize("command", ["sweep", "describe"])
def test_ray_option_without_ray_is_one_line_naming_the_extra(images, tmp_path, monkeypatch, capsys, command):
    from loopclosure.cli import main

    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError, as when it is not installed
    args = {"sweep": ["sweep", str(images), "--gt", str(tmp_path / "gt.txt"), "-d", "phog", "--out", str(tmp_path / "s")],
            "describe": ["describe", str(images), "-d", "phog", "--out", str(tmp_path / "d.npz")]}[command]
    with pytest.raises(SystemExit) as exc:
        main(args + ["--ray", "auto"])
    assert exc.value.code == 1
    err = capsys.readouterr().err.strip()
    assert "pip install 'loopclosure[ray]'" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "d.npz").exists()


def test_an_address_nobody_listens_on_fails_fast():
    import socket

    from loopclosure.distributed.session import RayUnavailableError, _check_reachable

    with socket.socket() as s:  # a port that was free a moment ago, and closed
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(RayUnavailableError, match=f"127.0.0.1:{port}: no Ray head answers there"):
        _check_reachable(f"127.0.0.1:{port}", timeout_s=2)
    with pytest.raises(RayUnavailableError, match="expected HOST:PORT"):
        _check_reachable("headnode")
