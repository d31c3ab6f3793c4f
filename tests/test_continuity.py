"""The new-location threshold measured on the sequence's own images."""

import numpy as np
import pytest

from loopclosure import LoopDetector
from loopclosure.config import load_config
from loopclosure.continuity import MIN_STEPS, ThresholdCalibration, location_images
from loopclosure.distances import distance

from test_detector import panorama_sequence


def walk(n: int, dim: int = 16, seed: int = 0) -> np.ndarray:
    """Descriptors of a camera moving on: each image a random step from the last."""
    return np.cumsum(np.random.default_rng(seed).normal(size=(n, dim)), axis=0)


def steps_to_running_descriptor(g: np.ndarray) -> list[float]:
    running, steps = g[0].copy(), []
    for row in g[1:]:
        steps.append(float(distance("euclidean", row, running[None])[0]))
        running = 0.5 * (running + row)
    return steps


def test_threshold_is_the_quantile_one_image_per_location_exceeds():
    g = walk(150)
    cal = ThresholdCalibration("euclidean", location_images=10, frames=120)
    for row in g:
        cal.observe(row)
    assert cal.done and cal.value == pytest.approx(np.percentile(steps_to_running_descriptor(g[:120]), 90))


def test_no_threshold_before_enough_steps_and_fixed_after_calibration():
    cal = ThresholdCalibration("euclidean", location_images=10, frames=40)
    g = walk(200)
    values = []
    for row in g[:40]:
        cal.observe(row)
        values.append(cal.value)
    assert values[MIN_STEPS - 1] is None and values[MIN_STEPS] is not None  # MIN_STEPS steps need one more image
    fixed = cal.value
    for row in g[40:] * 10:  # the world changes later: the threshold does not
        cal.observe(row)
    assert cal.value == fixed


def test_locations_hold_twenty_seconds_of_frames_or_ten_images():
    assert location_images(10.0) == 200 and location_images(5.0) == 100 and location_images(None) == 10
    assert ThresholdCalibration("euclidean", 200).frames == 600  # three locations' worth


class ScaledDescriptor:
    """A descriptor that moves on with every frame (a random walk), in units ``scale`` times larger."""

    name, metric, dim = "scaled", "euclidean", 16

    def __init__(self, scale: float) -> None:
        self.scale = scale
        self.default_t_nn = 10.0 * scale  # stands in until the calibration has measured enough
        self.path = walk(200, self.dim, seed=3)

    def describe(self, frame):
        return self.scale * self.path[frame.index]

    def describe_batch(self, frames):
        return np.stack([self.describe(f) for f in frames])


def test_the_calibrated_map_does_not_depend_on_the_descriptor_units():
    frames, _ = panorama_sequence()
    maps = []
    for scale in (1.0, 1000.0):
        det = LoopDetector(load_config(None, ["recent_window=10", "consistency=false", "t_inliers=1000"]),
                           descriptor=ScaledDescriptor(scale))
        maps.append([det.process(f).location for f in frames])
        assert det.t_nn == pytest.approx(det.calibration.value)
    # about one image in ten opens a location (the first 20 calibrate)
    assert maps[0] == maps[1] and 3 <= len(set(maps[0])) <= 10
    fixed = []
    for scale in (1.0, 1000.0):  # a fixed threshold: one map fragments while the other collapses
        det = LoopDetector(load_config(None, ["recent_window=10", "t_nn=10.0"]),
                           descriptor=ScaledDescriptor(scale))
        fixed.append(len({det.process(f).location for f in frames}))
    assert max(fixed) >= 10 * min(fixed)


def test_a_calibrated_detector_saved_and_loaded_keeps_its_threshold(tmp_path):
    from loopclosure.persistence import load_map, save_map

    frames, _ = panorama_sequence()
    det = LoopDetector(load_config(None, ["recent_window=10"]))
    for f in frames[:30]:
        det.process(f)
    save_map(det, tmp_path / "m.lcmap")
    restored, _ = load_map(tmp_path / "m.lcmap")
    assert restored.t_nn == det.t_nn and restored.calibration.observed == det.calibration.observed
