import cv2
import numpy as np

from loopclosure.datasets import open_source
from loopclosure.detector import resolve_recent_window

from conftest import textured_image


def write_images(folder, names):
    folder.mkdir(parents=True)
    for name in names:
        cv2.imwrite(str(folder / name), textured_image(0, (60, 80)))


def test_natural_order_and_unknown_frame_rate(tmp_path):
    write_images(tmp_path / "imgs", ["10.png", "2.png", "1.png"])
    source = open_source(tmp_path / "imgs")
    assert [source[i].name for i in range(3)] == ["1.png", "2.png", "10.png"]
    assert source.fps is None


def test_frame_rate_from_a_kitti_style_times_file(tmp_path):
    seq = tmp_path / "seq"
    write_images(seq / "image_0", [f"{i:06d}.png" for i in range(5)])
    np.savetxt(seq / "times.txt", np.arange(5) * 0.1)
    source = open_source(seq / "image_0")
    assert abs(source.fps - 10.0) < 1e-6 and abs(source[3].timestamp - 0.3) < 1e-9
    assert resolve_recent_window(None, source.fps, len(source)) == 200


def test_numbered_images_index_a_longer_times_file(tmp_path):
    seq = tmp_path / "seq"
    write_images(seq / "image_0", ["000100.png", "000101.png", "000102.png"])
    np.savetxt(seq / "times.txt", np.arange(1000) * 0.05)
    source = open_source(seq / "image_0")
    assert abs(source.fps - 20.0) < 1e-6 and abs(source[0].timestamp - 5.0) < 1e-9
