"""Truncated and unindexed bags: read as far as they go, with a warning that says where they stop."""

from __future__ import annotations

import numpy as np
import pytest

from bag_helpers import stamp_ns
from loopclosure.bags.reader import BagCutShortWarning
from loopclosure.bags.writer import BagWriter
from loopclosure.errors import InputError

FRAMES = 40


def ramp_bag(path, compression=False):
    """FRAMES distinct 320x240 frames (pixel value = frame number): 3 MB, so several 1 MB chunks, as a
    long recording has."""
    rng = np.random.default_rng(0)
    with BagWriter(path, compression=compression) as bag:
        for k in range(FRAMES):
            ns = stamp_ns(0.1 * k)
            pixels = rng.integers(0, 256, (240, 320), dtype=np.uint8)  # noise: lz4 cannot shrink it
            pixels[0, 0] = k
            bag.write("/cam", bag.messages.image(ns, "camera", pixels), ns)
    return path


def unindexed(path):
    """The bag as a killed ``rosbag record`` leaves it: index_pos is 0 in its header."""
    data = bytearray(path.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    data[at: at + 8] = bytes(8)
    path.write_bytes(bytes(data))
    return path


def cut(path, fraction):
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])
    return path


def read_all(path):
    from loopclosure.datasets import open_source

    with pytest.warns(BagCutShortWarning) as caught:
        source = open_source(f"bag:{path}?image=/cam")
    values = [int(source[k].image[0, 0]) for k in range(len(source))]
    return values, next(str(w.message) for w in caught if issubclass(w.category, BagCutShortWarning))


@pytest.mark.parametrize("compression", [False, True])
def test_unindexed_ros1_bag_reads_whole(tmp_path, compression):
    path = unindexed(ramp_bag(tmp_path / "rec.bag", compression))
    values, warning = read_all(path)
    assert values == list(range(FRAMES))
    assert "truncated or unindexed" in warning and "40 frames of /cam" in warning


@pytest.mark.parametrize("compression", [False, True])
def test_killed_ros1_recording_reads_up_to_the_cut(tmp_path, compression):
    path = cut(unindexed(ramp_bag(tmp_path / "rec.bag", compression)), 0.6)
    values, warning = read_all(path)
    assert 10 < len(values) < FRAMES and values == list(range(len(values)))  # every whole frame, in order
    assert "cut short" in warning and "byte" in warning


def test_mcap_cut_short_reads_up_to_the_cut(tmp_path):
    path = cut(ramp_bag(tmp_path / "rec.mcap"), 0.6)
    values, warning = read_all(path)
    assert 10 < len(values) < FRAMES and values == list(range(len(values)))
    assert "cut short at byte" in warning


def test_ros2_folder_without_metadata_is_read_from_its_storage_file(tmp_path):
    from loopclosure.datasets import open_source

    folder = ramp_bag(tmp_path / "rec")
    (folder / "metadata.yaml").unlink()
    source = open_source(f"bag:{folder}?image=/cam")
    assert [int(source[k].image[0, 0]) for k in (0, FRAMES - 1)] == [0, FRAMES - 1]


def test_db3_cut_short_is_a_one_line_error(tmp_path):
    from loopclosure.datasets import open_source

    path = cut(ramp_bag(tmp_path / "rec.db3"), 0.6)
    with pytest.raises(InputError, match="not a readable bag.*SQLite") as info:
        open_source(f"bag:{path}?image=/cam")
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_not_a_bag(tmp_path):
    from loopclosure.datasets import open_source

    path = tmp_path / "notes.bag"
    path.write_text("hello\n")
    with pytest.raises(InputError, match="not a readable bag"):
        open_source(f"bag:{path}?image=/cam")
