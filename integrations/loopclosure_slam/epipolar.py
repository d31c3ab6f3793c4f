"""Relative camera motion of a verified image pair from its essential matrix (OpenCV)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

MIN_POINTS = 8  # the five-point solver needs five; RANSAC on fewer than eight is not trustworthy


@dataclass(frozen=True)
class CameraMotion:
    """The pose of the query camera in the match camera's frame, up to scale.

    ``R`` maps query-camera coordinates into match-camera coordinates and ``direction`` is the
    unit vector of the query camera's position seen from the match camera. Monocular images fix
    the translation only up to an unknown positive scale, so ``direction`` has norm 1 (or is zero
    when the baseline is too short to tell).
    """

    R: np.ndarray
    direction: np.ndarray
    inliers: int

    def as_pose(self, scale: float = 0.0) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R
        T[:3, 3] = self.direction * scale
        return T


def camera_motion(query_points: np.ndarray, match_points: np.ndarray, K: np.ndarray,
                  threshold_px: float = 1.0, seed: int = 0) -> CameraMotion | None:
    """Recover (R, t direction) of the query camera relative to the match camera, or None when
    the correspondences do not determine it (too few points, degenerate essential matrix)."""
    q = np.ascontiguousarray(query_points, dtype=np.float64).reshape(-1, 2)
    m = np.ascontiguousarray(match_points, dtype=np.float64).reshape(-1, 2)
    if len(q) < MIN_POINTS or len(q) != len(m):
        return None
    cv2.setRNGSeed(seed)
    try:
        E, mask = cv2.findEssentialMat(q, m, K, method=cv2.RANSAC, prob=0.999, threshold=threshold_px)
        if E is None or E.shape != (3, 3):  # several solutions come stacked as 3k x 3: ambiguous
            E = None if E is None else E[:3]
        if E is None:
            return None
        # recoverPose(E, points1, points2) returns R, t with x2 = R x1 + t: query frame -> match frame
        count, R, t, mask = cv2.recoverPose(E, q, m, K, mask=mask)
    except cv2.error:  # degenerate correspondences, e.g. a pair without motion: the five-point solver fails
        return None
    if count < MIN_POINTS:
        return None
    # t is the match->query origin offset in match coordinates with a sign fixed by cheirality:
    # x_match = R x_query + t means the query camera centre sits at t in the match frame.
    direction = t.ravel() / max(np.linalg.norm(t), 1e-12)
    return CameraMotion(R=R, direction=direction, inliers=int(count))
