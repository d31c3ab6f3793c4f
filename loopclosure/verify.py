"""Geometric verification of a loop candidate: ratio-test matches and a RANSAC fundamental matrix."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .types import Features, Matcher

MIN_MATCHES = 8  # the fundamental matrix needs eight correspondences


@dataclass
class Verification:
    inliers: int
    query_points: np.ndarray
    match_points: np.ndarray
    fundamental: np.ndarray | None


def _empty() -> Verification:
    return Verification(0, np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32), None)


def verify_epipolar(query: Features, match: Features, matcher: Matcher, ratio: float,
                    threshold: float = 3.0, seed: int = 0) -> Verification:
    """Match two images and count the inliers of a MAGSAC fundamental matrix (seeded, so repeatable)."""
    import cv2

    if len(query) < MIN_MATCHES or len(match) < MIN_MATCHES:
        return _empty()
    pairs = matcher.match(query.descriptors, match.descriptors, ratio)
    if len(pairs) < MIN_MATCHES:
        return _empty()
    p1 = query.points[pairs[:, 0]].astype(np.float32)
    p2 = match.points[pairs[:, 1]].astype(np.float32)
    cv2.setRNGSeed(int(seed) & 0x7FFFFFFF)
    try:
        F, mask = cv2.findFundamentalMat(p1, p2, cv2.USAC_MAGSAC, threshold, 0.999, 2000)
    except cv2.error:  # degenerate correspondences (e.g. all on a line): no model, no loop
        return _empty()
    if F is None or mask is None:
        return _empty()
    keep = mask.ravel().astype(bool)
    return Verification(int(keep.sum()), p1[keep], p2[keep], F[:3])
