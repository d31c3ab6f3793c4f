"""The real 84-image RTAB-Map sequence with the default configuration: full precision at both sizes."""

import cv2
import pytest

from loopclosure.config import load_config
from loopclosure.datasets import open_source
from loopclosure.runner import run

MARGIN = 2  # HTMap's PR.m scoring, as the peer's figures are scored


def scored(folder, truth):
    result = run(open_source(folder), load_config())
    loops = [(r.index, r.loop.match) for r in result.frames if r.loop]
    wrong = [(i, j) for i, j in loops if not truth[i, max(0, j - MARGIN):j + MARGIN + 1].any()]
    return result, loops, wrong


@pytest.fixture(scope="module")
def truth(rtabmap_samples):
    gt = cv2.imread(str(rtabmap_samples / "samples_GT.bmp"), cv2.IMREAD_GRAYSCALE) > 0
    assert int((gt.sum(axis=1) > 0).sum()) == 44
    return gt


def test_defaults_close_the_real_loops_with_full_precision(rtabmap_samples, truth):
    result, loops, wrong = scored(rtabmap_samples / "samples", truth)
    assert not wrong, f"false loop closures: {wrong}"
    # 43 of 44 measured (the 44th query is a blank wall without a keypoint); a floor below that
    # catches a broken pipeline, not noise
    assert len(loops) >= 40, f"recall fell to {len(loops)}/44"
    assert {s["reason"] for s in result.skipped} <= {"no keypoints"}


def test_defaults_close_the_loops_of_the_same_images_at_160x120(rtabmap_samples, truth, tmp_path):
    for path in (rtabmap_samples / "samples").glob("*.jpg"):
        small = cv2.resize(cv2.imread(str(path)), (160, 120), interpolation=cv2.INTER_AREA)
        cv2.imwrite(str(tmp_path / f"{path.stem}.png"), small)
    _, loops, wrong = scored(tmp_path, truth)
    assert not wrong, f"false loop closures: {wrong}"
    assert len(loops) >= 36, f"recall fell to {len(loops)}/44"  # 40 measured
