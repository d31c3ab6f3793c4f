"""benchmarks/sim_odometry.py splits the aligned odometry error into drift and single frames' error."""

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from sim_odometry import SMOOTH_FRAMES, error_split  # noqa: E402


def poses(xyz):
    out = np.repeat(np.eye(4)[None], len(xyz), axis=0)
    out[:, :3, 3] = xyz
    return out


def test_a_rigidly_moved_trajectory_has_no_error_and_one_bad_frame_is_frame_error():
    t = np.arange(300, dtype=float)
    truth = poses(np.stack([t, 0.3 * np.sin(t / 40.0), np.zeros_like(t)], axis=1))
    moved = truth.copy()
    moved[:, :3, 3] += (5.0, -2.0, 1.0)
    assert error_split(moved, truth)["ate_m"] < 1e-9
    spiked = truth.copy()
    spiked[150, :3, 3] += (0.0, 0.5, 0.0)  # one frame off its neighbours
    split = error_split(spiked, truth)
    assert split["ate_frame_m"] > 3 * split["ate_moving_mean_m"] > 0


def test_a_slow_drift_is_kept_by_the_moving_mean():
    t = np.arange(400, dtype=float)
    truth = poses(np.stack([t, 20.0 * np.sin(t / 60.0), 0.5 * np.cos(t / 90.0)], axis=1))
    drifted = truth.copy()
    drifted[:, 2, 3] += 1e-5 * (t - 200.0) ** 2  # bends away slowly, as a pitch drift does
    split = error_split(drifted, truth)
    assert split["ate_moving_mean_m"] > 10 * split["ate_frame_m"]
    assert SMOOTH_FRAMES == 21
