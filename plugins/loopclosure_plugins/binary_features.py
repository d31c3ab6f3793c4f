"""Binary local features from OpenCV: ORB, and FAST keypoints with BRIEF, LATCH, BEBLID or TEBLID."""

from __future__ import annotations

import numpy as np

from loopclosure import hookimpl
from loopclosure.types import Features


MIN_SIDE = 48  # ORB's 31-pixel patch plus its border: smaller images hold no describable keypoint


def _empty() -> Features:
    return Features(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8))


def _features(keypoints, descriptors) -> Features:
    if descriptors is None or not keypoints:
        return _empty()
    points = np.array([kp.pt for kp in keypoints], dtype=np.float32).reshape(-1, 2)
    return Features(points, np.ascontiguousarray(descriptors, dtype=np.uint8))


class ORB:
    """OpenCV ORB: oriented FAST on an 8-level pyramid, rotated BRIEF (256 bits)."""

    name = "orb"

    def __init__(self, n_keypoints: int = 1000, scale_factor: float = 1.2, levels: int = 8,
                 fast_threshold: int = 20) -> None:
        import cv2

        if n_keypoints < 1:
            raise ValueError("n_keypoints must be positive")
        self._orb = cv2.ORB_create(nfeatures=n_keypoints, scaleFactor=scale_factor, nlevels=levels,
                                   fastThreshold=fast_threshold)

    def extract(self, gray: np.ndarray) -> Features:
        if min(gray.shape[:2]) < MIN_SIDE:
            return _empty()
        keypoints, descriptors = self._orb.detectAndCompute(gray, None)
        return _features(keypoints, descriptors)


def _descriptor_extractor(kind: str):
    import cv2

    xf = cv2.xfeatures2d
    if kind == "brief":
        return xf.BriefDescriptorExtractor_create(32)
    if kind == "latch":
        return xf.LATCH_create(32, True)
    if kind == "beblid":
        return xf.BEBLID_create(5.0, xf.BEBLID_SIZE_256_BITS)
    if kind == "teblid":
        return xf.TEBLID_create(5.0, xf.TEBLID_SIZE_256_BITS)
    raise ValueError(f"unknown binary descriptor {kind!r}")


class FastBinary:
    """FAST corners (the strongest ``n_keypoints``) described by a 256-bit OpenCV-contrib descriptor."""

    def __init__(self, descriptor: str, n_keypoints: int = 1000, fast_threshold: int = 20) -> None:
        import cv2

        if n_keypoints < 1:
            raise ValueError("n_keypoints must be positive")
        self.name = f"fast-{descriptor}"
        self.n_keypoints = n_keypoints
        self._fast = cv2.FastFeatureDetector_create(threshold=fast_threshold, nonmaxSuppression=True)
        self._extractor = _descriptor_extractor(descriptor)

    def extract(self, gray: np.ndarray) -> Features:
        if min(gray.shape[:2]) < MIN_SIDE:
            return _empty()
        keypoints = self._fast.detect(gray, None)
        if len(keypoints) > self.n_keypoints:
            keypoints = sorted(keypoints, key=lambda kp: -kp.response)[: self.n_keypoints]
        if not keypoints:
            return _features([], None)
        keypoints, descriptors = self._extractor.compute(gray, keypoints)
        return _features(keypoints, descriptors)


@hookimpl
def register_features(register):
    register("orb", ORB, "OpenCV ORB, 256-bit, 1000 keypoints by default (HTMap's count)")
    for kind in ("brief", "latch", "beblid", "teblid"):
        register(f"fast-{kind}", lambda _k=kind, **options: FastBinary(_k, **options),
                 f"FAST keypoints with OpenCV-contrib {kind.upper()} 256-bit descriptors")
