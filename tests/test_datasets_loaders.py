"""The dataset loaders: KITTI, City Centre/New College pairs, St Lucia, Nordland, and spec options."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from loopclosure.datasets import open_source
from loopclosure.datasets.options import parse_spec
from loopclosure.errors import InputError
from loopclosure.evaluation.groundtruth import load_ground_truth


def _write(folder: Path, names, shape=(20, 30), value=0):
    folder.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(names):
        cv2.imwrite(str(folder / name), np.full(shape, value + k, np.uint8))


def test_spec_options():
    assert parse_spec("nordland:/d?step=10&scale=2.5&seasons=summer,winter") == (
        "nordland:/d", {"step": 10, "scale": 2.5, "seasons": "summer,winter"})
    assert parse_spec("/plain/folder") == ("/plain/folder", {})
    with pytest.raises(InputError, match="not key=value"):
        parse_spec("kitti:/x?step")


def test_unknown_loader_option_is_a_clear_error(tmp_path):
    _write(tmp_path / "summer", ["1.png"])
    _write(tmp_path / "winter", ["1.png"])
    with pytest.raises(InputError, match="dataset 'nordland'.*colour"):
        open_source(f"nordland:{tmp_path}?colour=1")


def test_city_centre_joins_interleaved_left_right_images(tmp_path):
    _write(tmp_path / "Images", [f"{k:04d}.jpg" for k in range(1, 7)])
    src = open_source(f"citycentre:{tmp_path}")
    assert len(src) == 3
    f = src[1]
    assert f.image.shape == (20, 60) and f.name == "0003_0004.jpg"
    assert f.image[0, 0] == 2 and f.image[0, 59] == 3
    _write(tmp_path / "odd", ["1.png", "2.png", "3.png"])
    with pytest.raises(InputError, match="odd number"):
        open_source(f"newcollege:{tmp_path / 'odd'}")


def test_new_college_left_right_folders(tmp_path):
    _write(tmp_path / "Left", ["a1.png", "a2.png"])
    _write(tmp_path / "Right", ["b1.png", "b2.png"], shape=(10, 15))
    src = open_source(f"newcollege:{tmp_path}")
    assert len(src) == 2 and src[0].image.shape == (20, 60)


def test_st_lucia_images_and_gps_ground_truth(tmp_path):
    _write(tmp_path / "images", [f"{k:06d}.jpg" for k in range(8)])
    lat = -27.5 + np.array([0, 1, 2, 3, 4, 0.05, 1, 2]) * 1e-4  # about 11 m per step; 5 and 6 revisit 0 and 1
    np.savetxt(tmp_path / "gps.txt", np.stack([lat, np.full(8, 153.0)], axis=1))
    src = open_source(f"stlucia:{tmp_path}")
    assert len(src) == 8 and src.fps == 15.0
    gt = load_ground_truth(f"stlucia:{tmp_path}?distance=3&exclude=2")
    assert gt.rows()[5:] == [[0], [1], [2]]


def test_kitti_sequence_with_times(shared_data):
    seq = shared_data / "kitti07_image0_0-159"
    if not seq.is_dir():
        pytest.skip(f"KITTI 07 sample not found at {seq}")
    src = open_source(f"kitti:{seq}?step=2")
    assert len(src) == 80 and src.fps == 5.0
    frame = src[1]
    assert frame.name == "000002.png" and frame.image.shape[:2] == (370, 1226)
    assert frame.timestamp == pytest.approx(np.loadtxt(seq / "times.txt")[2])


def test_nordland_two_seasons_in_one_sequence(shared_data):
    root = shared_data / "nordland_64x32"
    if not root.is_dir():
        pytest.skip(f"Nordland not found at {root}")
    src = open_source(f"nordland:{root}?step=100&scale=4")
    assert len(src) == 72
    assert src[0].name.startswith("summer/") and src[36].name.startswith("winter/")
    assert src[36].name.split("/")[1] == src[0].name.split("/")[1]
    assert src[0].image.shape == (128, 256, 3)
