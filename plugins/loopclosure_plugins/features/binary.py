"""Binary local features from OpenCV: ORB, and FAST keypoints with BRIEF, LATCH, BEBLID or TEBLID.

Both adapt to the image, so one configuration serves a 160x120 webcam and a 1226x370 KITTI
frame alike:

- an image whose shorter side is below ``min_side`` is enlarged to it before detection (the
  keypoints are returned in the original image's pixels): a 31-pixel patch on a 120-pixel image
  leaves few describable corners, and the pyramid's upper levels none;
- when the FAST threshold finds fewer than a quarter of ``n_keypoints`` (a dark, blurred or
  weakly textured image), detection is repeated at ``min_fast_threshold`` (ORB-SLAM's fallback);
  an enlarged image is detected at ``min_fast_threshold`` straight away.
"""

from __future__ import annotations

import numpy as np

from loopclosure.types import Features


MIN_SIDE = 48  # ORB's 31-pixel patch plus its border: smaller images hold no describable keypoint


def _empty() -> Features:
    return Features(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8))


def _features(keypoints, descriptors, scale: float = 1.0) -> Features:
    if descriptors is None or not keypoints:
        return _empty()
    points = np.array([kp.pt for kp in keypoints], dtype=np.float32).reshape(-1, 2)
    if scale != 1.0:
        points /= scale
    return Features(points, np.ascontiguousarray(descriptors, dtype=np.uint8))


def _check_adaptation(n_keypoints: int, fast_threshold: int, min_fast_threshold: int | None,
                      min_side: int) -> None:
    if n_keypoints < 1:
        raise ValueError("n_keypoints must be positive")
    if min_fast_threshold is not None and not 1 <= min_fast_threshold <= fast_threshold:
        raise ValueError("min_fast_threshold must be between 1 and fast_threshold (or None: no fallback)")
    if min_side < 0:
        raise ValueError("min_side must be >= 0 (0: never enlarge)")


def working_image(gray: np.ndarray, min_side: int) -> tuple[np.ndarray, float]:
    """The image features are detected on, and its scale: enlarged so its shorter side is ``min_side``."""
    import cv2

    short = min(gray.shape[:2])
    if not min_side or short >= min_side:
        return gray, 1.0
    scale = min_side / short
    return cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_LINEAR), scale


class _BinaryFeatures:
    """What every binary features plugin here shares: the contract's kind, thresholds and batch call."""

    descriptor_kind = "binary"
    default_t_inliers = 45  # HTMap's
    default_t_inliers_weak = 20  # true weak revisits give 15-40 inliers, wrong places up to ~30 (mutual matches)
    # no inlier-ratio test: a wrong pair's few inliers can be most of its few matches
    default_inlier_ratio = None
    default_t_inliers_ratio = default_t_inliers

    def extract(self, gray: np.ndarray) -> Features:
        raise NotImplementedError

    def extract_batch(self, grays) -> list[Features]:
        return [self.extract(g) for g in grays]  # OpenCV detectors take one image at a time


class ORB(_BinaryFeatures):
    """OpenCV ORB: oriented FAST on an 8-level pyramid, rotated BRIEF (256 bits), adapted to the image."""

    name = "orb"

    def __init__(self, n_keypoints: int = 1000, scale_factor: float = 1.2, levels: int = 8,
                 fast_threshold: int = 20, min_fast_threshold: int | None = 7, min_side: int = 240) -> None:
        import cv2

        _check_adaptation(n_keypoints, fast_threshold, min_fast_threshold, min_side)
        self.n_keypoints = n_keypoints
        self.min_side = min_side
        self._orb = cv2.ORB_create(nfeatures=n_keypoints, scaleFactor=scale_factor, nlevels=levels,
                                   fastThreshold=fast_threshold)
        self._fallback = None if min_fast_threshold is None or min_fast_threshold == fast_threshold else \
            cv2.ORB_create(nfeatures=n_keypoints, scaleFactor=scale_factor, nlevels=levels,
                           fastThreshold=min_fast_threshold)

    def extract(self, gray: np.ndarray) -> Features:
        if min(gray.shape[:2]) < MIN_SIDE:
            return _empty()
        image, scale = working_image(gray, self.min_side)
        # an enlarged image holds little detail by construction: straight to the lower threshold
        # (at 160x120 the first pass found too few corners for three images in four)
        first = self._fallback if scale != 1.0 and self._fallback is not None else self._orb
        keypoints, descriptors = first.detectAndCompute(image, None)
        if first is self._orb and self._fallback is not None and len(keypoints) < self.n_keypoints // 4:
            keypoints, descriptors = self._fallback.detectAndCompute(image, None)
        return _features(keypoints, descriptors, scale)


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


class FastBinary(_BinaryFeatures):
    """FAST corners (the strongest ``n_keypoints``) described by a 256-bit OpenCV-contrib descriptor."""

    def __init__(self, descriptor: str, n_keypoints: int = 1000, fast_threshold: int = 20,
                 min_fast_threshold: int | None = 7, min_side: int = 240) -> None:
        import cv2

        _check_adaptation(n_keypoints, fast_threshold, min_fast_threshold, min_side)
        self.name = f"fast-{descriptor}"
        self.n_keypoints = n_keypoints
        self.min_side = min_side
        self._fast = cv2.FastFeatureDetector_create(threshold=fast_threshold, nonmaxSuppression=True)
        self._fallback = None if min_fast_threshold is None or min_fast_threshold == fast_threshold else \
            cv2.FastFeatureDetector_create(threshold=min_fast_threshold, nonmaxSuppression=True)
        self._extractor = _descriptor_extractor(descriptor)

    def extract(self, gray: np.ndarray) -> Features:
        if min(gray.shape[:2]) < MIN_SIDE:
            return _empty()
        image, scale = working_image(gray, self.min_side)
        first = self._fallback if scale != 1.0 and self._fallback is not None else self._fast
        keypoints = first.detect(image, None)
        if first is self._fast and self._fallback is not None and len(keypoints) < self.n_keypoints // 4:
            keypoints = self._fallback.detect(image, None)
        if len(keypoints) > self.n_keypoints:
            keypoints = sorted(keypoints, key=lambda kp: -kp.response)[: self.n_keypoints]
        if not keypoints:
            return _features([], None)
        keypoints, descriptors = self._extractor.compute(image, keypoints)
        return _features(keypoints, descriptors, scale)
