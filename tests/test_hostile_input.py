"""Hostile input: broken and odd images, misbehaving plugins, random bytes; no crash, no corrupted state."""

import time

import cv2
import numpy as np
import pytest

from loopclosure import Frame, LoopDetector, hookimpl, plugins
from loopclosure.config import load_config
from loopclosure.errors import InputError, PluginError
from loopclosure.io import read_image

from conftest import textured_image


def encoded(img: np.ndarray, ext: str) -> bytes:
    ok, buf = cv2.imencode(ext, img)
    return buf.tobytes()


@pytest.mark.parametrize("make, message", [
    (lambda: b"", "empty file"),
    (lambda: b"this is text, not a picture\n", "not a readable image"),
    (lambda: encoded(textured_image(0), ".png")[:100], "not a readable image"),
])
def test_unreadable_files_are_input_errors_naming_the_file(tmp_path, make, message):
    path = tmp_path / "bad.png"
    path.write_bytes(make())
    with pytest.raises(InputError, match=rf"bad\.png: {message}"):
        read_image(path)


def test_truncated_jpeg_is_either_read_or_refused(tmp_path):
    path = tmp_path / "cut.jpg"
    path.write_bytes(encoded(textured_image(0), ".jpg")[:3000])
    try:
        img = read_image(path)
    except InputError as exc:
        assert "cut.jpg" in str(exc)
    else:
        assert img.dtype == np.uint8 and img.ndim in (2, 3)


@pytest.mark.parametrize("image", [
    textured_image(1),  # grey
    cv2.cvtColor(textured_image(2), cv2.COLOR_GRAY2BGR),  # colour
    cv2.cvtColor(textured_image(3), cv2.COLOR_GRAY2BGRA),  # with alpha
    textured_image(4).astype(np.uint16) * 257,  # 16-bit
    textured_image(5).astype(np.float32) / 255.0,  # float in [0, 1]
    np.zeros((1, 1), np.uint8),  # a single pixel
    textured_image(6, (2000, 3000)),  # large
    textured_image(7, (120, 500)),  # another size in the same sequence
], ids=["grey", "bgr", "bgra", "uint16", "float", "1x1", "large", "other-size"])
def test_every_image_kind_is_processed_or_skipped(image):
    det = LoopDetector(load_config(None, ["recent_window=0"]))
    det.process(textured_image(0))
    r = det.process(image)
    assert r.skipped in (None, "no keypoints")
    assert len(det) == (1 if r.skipped else 2)


class Misbehaving:
    name = "misbehaving"
    metric = "euclidean"
    default_t_nn = 1.0

    def __init__(self, output: str) -> None:
        self.output = output
        self.dim = 16

    def describe(self, frame):
        return {
            "nan": np.full(16, np.nan), "inf": np.full(16, np.inf), "zeros": np.zeros(16),
            "short": np.zeros(3), "text": np.array(["a"] * 16), "matrix": np.zeros((4, 4)),
        }.get(self.output) if self.output != "raise" else 1 / 0

    def describe_batch(self, frames):
        return np.stack([self.describe(f) for f in frames])


class MisbehavingPlugin:
    @hookimpl
    def register_descriptors(self, register):
        register("misbehaving", Misbehaving)


@pytest.fixture
def misbehaving():
    plugin = MisbehavingPlugin()
    plugins.register(plugin)
    yield lambda output: LoopDetector(load_config(None, ["descriptor.name=misbehaving",
                                                        f"descriptor.options.output={output}"]))
    plugins.unregister(plugin)


@pytest.mark.parametrize("output", ["nan", "inf", "raise"])
def test_unusable_descriptors_skip_the_frame_and_keep_the_state(misbehaving, output):
    det = misbehaving(output)
    r = det.process(textured_image(0))
    assert r.skipped and "misbehaving" in r.skipped
    assert len(det) == 0 and len(det.map) == 0 and len(det.filter) == 0


def test_all_zero_descriptors_are_valid(misbehaving):
    det = misbehaving("zeros")
    assert det.process(textured_image(0)).skipped is None


@pytest.mark.parametrize("output", ["short", "text", "matrix"])
def test_contract_breaches_are_errors_naming_the_plugin(misbehaving, output):
    with pytest.raises(PluginError, match="descriptor plugin 'misbehaving' returned shape"):
        misbehaving(output).process(Frame(0, textured_image(0), name="x.png"))


def test_fuzz_random_bytes_and_random_images(tmp_path):
    """Random files through the reader and random arrays through the detector, for a bounded time."""
    rng = np.random.default_rng(1234)
    det = LoopDetector(load_config(None, ["recent_window=2", "t_inliers=12"]))
    deadline = time.monotonic() + 20.0
    seeds = [encoded(textured_image(0), ".png"), encoded(textured_image(1), ".jpg")]
    tries = 0
    while time.monotonic() < deadline:
        tries += 1
        kind = tries % 3
        if kind == 0:  # random bytes, or a real file with random bytes flipped
            data = bytearray(seeds[tries % 2])
            for pos in rng.integers(0, len(data), int(rng.integers(1, 50))):
                data[pos] = int(rng.integers(0, 256))
            if rng.random() < 0.3:
                data = rng.bytes(int(rng.integers(0, 2000)))
            path = tmp_path / f"fuzz{tries % 5}.png"
            path.write_bytes(bytes(data))
            try:
                image = read_image(path)
            except InputError:
                continue
        elif kind == 1:
            h, w = (int(v) for v in rng.integers(1, 300, 2))
            image = rng.integers(0, 256, (h, w) + ((3,) if rng.random() < 0.5 else ()), dtype=np.uint8)
        else:
            image = textured_image(int(rng.integers(0, 6)))
        before = len(det)
        r = det.process(image)
        assert len(det) == before + (0 if r.skipped else 1)
    assert tries > 10
