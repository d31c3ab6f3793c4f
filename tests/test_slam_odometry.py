"""The odometry's motion compensation: skewed scans through a turn, against KISS-ICP's own step."""

from __future__ import annotations

import numpy as np
import pytest

from loopclosure_slam.geometry import invert, relative

FRAMES = 72  # the demo drive's first 72 frames (5 Hz): a straight, a 90-degree turn, a straight


def _frame_errors(poses, truth) -> np.ndarray:
    """Translation error (m) of each estimated frame-to-frame motion against the true one."""
    return np.array([np.linalg.norm((invert(relative(truth[k - 1], truth[k])) @ relative(poses[k - 1], poses[k]))[:3, 3])
                     for k in range(1, len(truth))])


def test_mean_motion_is_the_constant_motion_of_the_mean_twist():
    from loopclosure_slam.geometry import make_pose
    from loopclosure_slam.odometry import mean_motion

    a = make_pose(np.eye(3), [1.0, 0.0, 0.0])
    b = make_pose(np.eye(3), [3.0, 0.0, 0.0])
    c = make_pose(np.eye(3), [5.0, 3.0, 0.0])
    assert np.allclose(mean_motion(a, b), make_pose(np.eye(3), [2.0, 0.0, 0.0]))
    assert np.allclose(mean_motion(a, b, c), make_pose(np.eye(3), [3.0, 1.0, 0.0]))
    assert np.allclose(mean_motion(a, a), a)


@pytest.mark.slow
def test_deskewing_with_the_mean_motion_damps_the_ringing_through_a_turn():
    from kiss_icp.kiss_icp import KissICP

    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_LIDAR, DEMO_SEED, DEMO_WORLD
    from loopclosure.sim.sequence import SimConfig, SimSequence
    from loopclosure_slam.odometry import LidarOdometry, azimuth_times, kiss_config

    seq = SimSequence(SimConfig(frames=400, seed=DEMO_SEED, world=DEMO_WORLD, drive=DEMO_DRIVE, lidar=DEMO_LIDAR))
    truth = [seq.lidar_pose(i) for i in range(FRAMES)]
    ours, kiss = LidarOdometry(kiss_config(deskew=True)), KissICP(kiss_config(deskew=True))
    ours_poses, kiss_poses = [], []
    for i in range(FRAMES):
        points = np.asarray(seq.scan(i).points[:, :3], np.float64)
        ours_poses.append(ours.step(points))
        kiss.register_frame(points, azimuth_times(points))  # deskewed with the last motion alone
        kiss_poses.append(kiss.last_pose.copy())
    rms = {name: float(np.sqrt(np.mean(_frame_errors(p, truth) ** 2)))
           for name, p in (("ours", ours_poses), ("kiss", kiss_poses))}
    # measured: 0.12 m against 0.32 m (KISS-ICP's step reaches 0.86 m in one frame after the turn, ours 0.43 m)
    assert rms["ours"] < 0.7 * rms["kiss"], rms
    assert rms["ours"] < 0.25, rms
