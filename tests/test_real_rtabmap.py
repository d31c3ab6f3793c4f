"""The real 84-image RTAB-Map sequence: PHOG + ORB must close loops with precision 1.0."""

import cv2
import numpy as np

from loopclosure.config import load_config
from loopclosure.datasets import open_source
from loopclosure.runner import run


def test_phog_orb_on_rtabmap_samples_has_full_precision(rtabmap_samples):
    truth = cv2.imread(str(rtabmap_samples / "samples_GT.bmp"), cv2.IMREAD_GRAYSCALE) > 0
    result = run(open_source(rtabmap_samples / "samples"), load_config())
    loops = [(r.index, r.loop.match) for r in result.frames if r.loop]
    wrong = [(i, j) for i, j in loops if not truth[i, j]]
    assert not wrong, f"false loop closures: {wrong}"
    queries = int((truth.sum(axis=1) > 0).sum())
    assert queries == 44
    # 30 of 44 measured with the defaults; a floor well below catches a broken pipeline, not noise
    assert len(loops) >= 25, f"recall fell to {len(loops)}/{queries}"
    assert {s["reason"] for s in result.skipped} <= {"no keypoints"}
