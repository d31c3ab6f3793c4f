"""The bag readers' dependencies leave contrib's OpenCV in place."""

from __future__ import annotations

from importlib import metadata


def test_contrib_cv2_survives_rosbags_image():
    import cv2
    import rosbags.image  # noqa: F401  (imports cv2 itself: it must find contrib's)

    assert hasattr(getattr(cv2, "xfeatures2d", None), "BriefDescriptorExtractor_create"), \
        f"cv2 {cv2.__version__} at {cv2.__file__} lacks contrib's xfeatures2d"
    installed = {d.metadata["Name"].lower() for d in metadata.distributions()}
    assert "opencv-contrib-python-headless" in installed
    assert not installed & {"opencv-python", "opencv-python-headless"}, "a second OpenCV wheel shares cv2's folder"
