"""Shared fixtures: the real datasets beside the repository, and small synthetic images."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data`` beside the repository root; tests that need it skip when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"real datasets not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def rtabmap_samples(shared_data: Path) -> Path:
    path = shared_data / "rtabmap_samples"
    if not (path / "samples").is_dir():
        pytest.skip(f"RTAB-Map samples not found at {path}")
    return path


def textured_image(seed: int, size: tuple[int, int] = (240, 320)) -> np.ndarray:
    """A grey image with corners at several scales, different for each seed."""
    import cv2

    rng = np.random.default_rng(seed)
    h, w = size
    img = cv2.resize(rng.integers(0, 255, (h // 8, w // 8), dtype=np.uint8), (w, h), interpolation=cv2.INTER_NEAREST)
    for _ in range(40):
        x, y = int(rng.integers(0, w - 20)), int(rng.integers(0, h - 20))
        cv2.rectangle(img, (x, y), (x + int(rng.integers(5, 30)), y + int(rng.integers(5, 30))),
                      int(rng.integers(0, 255)), -1)
    return img


def write_revisit(root: Path, places: int, size: tuple[int, int] = (240, 320)) -> tuple[Path, Path]:
    """``places`` textured places seen twice (the second time shifted by a few pixels) as images in
    ``root/images``, and their ground truth in HTMap's loop file ``root/gt.txt``."""
    import cv2

    from loopclosure.groundtruth.loops import GroundTruth, write_loops_txt

    images = root / "images"
    images.mkdir()
    for k in range(2 * places):
        img = textured_image(k % places, size)
        cv2.imwrite(str(images / f"{k:03d}.png"), np.roll(img, 4, axis=1) if k >= places else img)
    rows = [[] for _ in range(2 * places)]
    for k in range(places):
        rows[places + k] = [k]
    write_loops_txt(GroundTruth.from_rows(rows, 2 * places), root / "gt.txt")
    return images, root / "gt.txt"
