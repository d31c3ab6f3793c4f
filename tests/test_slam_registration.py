"""Loop registration on real KITTI 00 Velodyne scans against the ground-truth poses.

Ground truth (``poses_KITTI00.csv`` = KITTI's poses/00.txt) is in the left camera frame; the
scans are in the Velodyne frame, so GT relative poses are moved into the Velodyne frame with
sequence 00's published calibration ``Tr`` (calib.txt of sequences 00-02, not in the folder).

Note on the pairs: by the ground truth, scans 94/95 and 198/199 are 58 m apart with an 80 deg
turn between them (frames 94 and 198 are not a revisit; KITTI 00's revisits of frame 94 come at
frame ~4527). So the consecutive pairs (0.47 m and 0.51 m apart) check metric accuracy, and the
94/198 pairs check that a registration without enough overlap is rejected, not accepted.
Tolerance for accepted pairs: 0.10 m and 0.25 deg (measured: 0.8-1.7 cm and 0.01-0.06 deg on the
consecutive pairs, both directions).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loopclosure_slam.constraints import LoopConstraint, Rejection, ScanRegistration, scan_constraint
from loopclosure_slam.geometry import change_frame, invert, make_pose, orthonormalize, pose_error, transform_points

TR_VELO_TO_CAM_00 = np.array([
    4.276802385584e-04, -9.999672484946e-01, -8.084491683471e-03, -1.198459927713e-02,
    -7.210626507497e-03, 8.081198471645e-03, -9.999413164504e-01, -5.403984729748e-02,
    9.999738645903e-01, 4.859485810390e-04, -7.206933692422e-03, -2.921968648686e-01]).reshape(3, 4)
TOLERANCE_M = 0.10
TOLERANCE_DEG = 0.25


@pytest.fixture(scope="module")
def kitti00(shared_data: Path):
    root = shared_data / "kitti00_velodyne_scans"
    velodyne = root / "sample_data" / "KITTI" / "00" / "velodyne"
    if not velodyne.is_dir():
        pytest.skip(f"KITTI 00 scans not found at {velodyne}")
    poses = np.loadtxt(root / "poses_KITTI00.csv", delimiter=",")
    scans = {i: np.fromfile(velodyne / f"{i:06d}.bin", dtype=np.float32).reshape(-1, 4)[:, :3].astype(np.float64)
             for i in (94, 95, 198, 199)}
    T_cam_velo = orthonormalize(np.vstack([TR_VELO_TO_CAM_00, [0, 0, 0, 1]]))

    def gt_velo(i: int, j: int) -> np.ndarray:
        """Pose of scan j in scan i's Velodyne frame from the camera-frame ground truth."""
        Ti, Tj = (orthonormalize(np.vstack([poses[k].reshape(3, 4), [0, 0, 0, 1]])) for k in (i, j))
        return change_frame(invert(Ti) @ Tj, T_cam_velo)

    return scans, gt_velo


@pytest.fixture(scope="module")
def registration() -> ScanRegistration:
    return ScanRegistration()


@pytest.mark.parametrize("i,j", [(94, 95), (198, 199), (95, 94)])
def test_real_pairs_recover_ground_truth(kitti00, registration, i, j):
    scans, gt_velo = kitti00
    truth = gt_velo(i, j)
    assert 0.4 < np.linalg.norm(truth[:3, 3]) < 0.6  # the frames convert: consecutive scans ~0.5 m apart
    c = scan_constraint(i, j, scans[i], scans[j], np.eye(4), registration, seed_is_visual=True)
    assert isinstance(c, LoopConstraint), c
    err_m, err_deg = pose_error(c.T_i_j, truth)
    assert err_m < TOLERANCE_M and err_deg < TOLERANCE_DEG, (err_m, err_deg)
    assert c.overlap > 0.7


def test_registration_direction_and_seed_rotation(kitti00, registration):
    """T_i_j maps j's points into i's frame; a seed a few degrees off (as an essential matrix
    gives) and metres off in translation still converges to the truth."""
    scans, _ = kitti00
    truth = make_pose(Rotation.from_euler("z", 25, degrees=True).as_matrix(), [4.0, -2.0, 0.3])
    scan_j = transform_points(invert(truth), scans[94])  # the same place seen from pose `truth`
    seed = make_pose(Rotation.from_euler("z", 22, degrees=True).as_matrix())
    c = scan_constraint(0, 1, scans[94], scan_j, seed, registration, seed_is_visual=True)
    assert isinstance(c, LoopConstraint), c
    err_m, err_deg = pose_error(c.T_i_j, truth)
    assert err_m < TOLERANCE_M and err_deg < TOLERANCE_DEG
    # the other way round gives the inverse
    back = scan_constraint(1, 0, scan_j, scans[94], invert(seed), registration, seed_is_visual=True)
    assert isinstance(back, LoopConstraint)
    err_m, err_deg = pose_error(back.T_i_j, invert(truth))
    assert err_m < TOLERANCE_M and err_deg < TOLERANCE_DEG


@pytest.mark.parametrize("i,j", [(94, 198), (95, 199)])
def test_distant_pairs_are_rejected_with_a_reason(kitti00, registration, i, j):
    scans, gt_velo = kitti00
    truth = gt_velo(i, j)
    assert np.linalg.norm(truth[:3, 3]) > 50  # 58 m apart by the ground truth
    seed = make_pose(truth[:3, :3])  # even with the true rotation as the visual seed
    result = scan_constraint(i, j, scans[i], scans[j], seed, registration, seed_is_visual=True)
    assert isinstance(result, Rejection)
    assert result.reason


def test_information_units_and_floor(kitti00, registration):
    """Information is in GTSAM order (rad, then m): sigmas stay at or above the model floor
    and within the accuracy measured against ground truth."""
    scans, _ = kitti00
    c = scan_constraint(94, 95, scans[94], scans[95], np.eye(4), registration, seed_is_visual=False)
    sigma = np.sqrt(np.diag(np.linalg.inv(c.information)))
    p = registration.params
    assert np.all(sigma[:3] >= np.radians(p.sigma_floor_rotation_deg) * 0.999)
    assert np.all(sigma[:3] < np.radians(1.0))
    assert np.all(sigma[3:] >= p.sigma_floor_translation_m * 0.999)
    assert np.all(sigma[3:] < 0.2)
    assert np.allclose(c.information, c.information.T)
