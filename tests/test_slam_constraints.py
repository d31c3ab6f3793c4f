"""Constraint conversion: frame changes, inverse directions, units, the essential-matrix convention."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from loopclosure_slam.constraints import LoopConstraint, adjoint, point_to_plane_hessian
from loopclosure_slam.epipolar import camera_motion
from loopclosure_slam.geometry import (align_rigid, ate_rmse, change_frame, invert, make_pose, orthonormalize,
                                       pose_error, relative, transform_points)

KITTI_K = np.array([[718.856, 0, 607.1928], [0, 718.856, 185.2157], [0, 0, 1]])


def random_pose(rng, scale=5.0):
    return make_pose(Rotation.random(random_state=rng.integers(1 << 30)).as_matrix(), rng.normal(0, scale, 3))


def test_adjoint_matches_gtsam():
    rng = np.random.default_rng(0)
    for _ in range(5):
        T = random_pose(rng)
        assert np.allclose(adjoint(T), gtsam.Pose3(T).AdjointMap(), atol=1e-9)


def test_point_to_plane_jacobian_matches_numeric_derivative():
    rng = np.random.default_rng(1)
    T = random_pose(rng)
    p, n, q = rng.normal(0, 10, 3), rng.normal(0, 1, 3), rng.normal(0, 10, 3)
    n /= np.linalg.norm(n)  # target-frame normal

    def residual(xi):
        return n @ (transform_points(T @ gtsam.Pose3.Expmap(xi).matrix(), p[None])[0] - q)

    numeric = np.array([(residual(e * 1e-6) - residual(-e * 1e-6)) / 2e-6 for e in np.eye(6)])
    H = point_to_plane_hessian(p[None], (n @ T[:3, :3])[None])
    assert np.allclose(H, np.outer(numeric, numeric), rtol=1e-4, atol=1e-6)


def test_corridor_leaves_along_track_unconstrained():
    """Two facades and a road parallel to x: the Hessian has no information on x translation."""
    rng = np.random.default_rng(2)
    x = rng.uniform(-50, 50, 300)
    walls = np.column_stack([x, np.where(rng.random(300) < 0.5, -8.0, 8.0), rng.uniform(-1.7, 3, 300)])
    road = np.column_stack([rng.uniform(-50, 50, 300), rng.uniform(-8, 8, 300), np.full(300, -1.7)])
    normals = np.vstack([np.tile([0, 1.0, 0], (300, 1)), np.tile([0, 0, 1.0], (300, 1))])
    H = point_to_plane_hessian(np.vstack([walls, road]), normals)
    assert abs(H[3, 3]) < 1e-9  # tx
    assert H[4, 4] > 100 and H[5, 5] > 100  # ty, tz


def test_inverse_constraint_moves_pose_and_information():
    """Sample T exp(xi) with xi ~ N(0, cov); the inverses' tangent spread matches inverse()'s covariance."""
    rng = np.random.default_rng(2)
    T = random_pose(rng)
    cov = np.diag([0.01, 0.02, 0.015, 0.05, 0.1, 0.08]) ** 2
    c = LoopConstraint(3, 9, T, np.linalg.inv(cov), inliers=50, score=0.9)
    inv = c.inverse()
    assert (inv.i, inv.j) == (9, 3)
    assert np.allclose(inv.T_i_j, np.linalg.inv(T))
    assert np.allclose(inv.inverse().T_i_j, T) and np.allclose(inv.inverse().information, c.information)
    base = gtsam.Pose3(T)
    samples = rng.multivariate_normal(np.zeros(6), cov, 4000)
    xs = np.array([gtsam.Pose3.Logmap(base.inverse().between(base.compose(gtsam.Pose3.Expmap(x)).inverse()))
                   for x in samples])
    # whitened by the predicted covariance, the sample covariance is the identity (up to sampling noise)
    L = np.linalg.cholesky(np.linalg.inv(inv.information))
    W = np.linalg.solve(L, np.linalg.solve(L, np.cov(xs.T)).T)
    assert np.abs(W - np.eye(6)).max() < 0.12
    # the naive (un-transported) information would be clearly wrong
    L0 = np.linalg.cholesky(cov)
    W0 = np.linalg.solve(L0, np.linalg.solve(L0, np.cov(xs.T)).T)
    assert np.abs(W0 - np.eye(6)).max() > 0.5


def test_change_frame_round_trip_and_meaning():
    rng = np.random.default_rng(3)
    T_cam_velo = random_pose(rng, 1.0)
    motion_cam = random_pose(rng)
    motion_velo = change_frame(motion_cam, T_cam_velo)
    # the same physical motion: a Velodyne point moved in the Velodyne frame equals moving it in the camera frame
    p = rng.normal(0, 3, (10, 3))
    lhs = transform_points(T_cam_velo @ motion_velo, p)
    rhs = transform_points(motion_cam @ T_cam_velo, p)
    assert np.allclose(lhs, rhs)
    assert np.allclose(change_frame(motion_velo, invert(T_cam_velo)), motion_cam)


def test_relative_is_between_convention():
    rng = np.random.default_rng(4)
    A, B = random_pose(rng), random_pose(rng)
    assert np.allclose(relative(A, B), gtsam.Pose3(A).between(gtsam.Pose3(B)).matrix())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_camera_motion_convention_and_unit_translation(seed):
    """camera_motion returns the query camera's pose in the match camera: x_match = R x_query + t."""
    rng = np.random.default_rng(seed)
    T_match_query = make_pose(Rotation.from_euler("xyz", rng.normal(0, 5, 3), degrees=True).as_matrix(),
                              rng.normal(0, 1, 3) + [0, 0, 1.5])
    X_match = np.column_stack([rng.uniform(-15, 15, 300), rng.uniform(-3, 3, 300), rng.uniform(8, 40, 300)])
    X_query = transform_points(invert(T_match_query), X_match)
    keep = X_query[:, 2] > 1

    def project(X):
        x = X @ KITTI_K.T
        return x[:, :2] / x[:, 2:]

    q, m = project(X_query[keep]), project(X_match[keep])
    motion = camera_motion(q, m, KITTI_K, threshold_px=0.5)
    assert motion is not None
    _, rot_err = pose_error(make_pose(motion.R), make_pose(T_match_query[:3, :3]))
    assert rot_err < 0.2
    assert np.isclose(np.linalg.norm(motion.direction), 1.0)
    true_dir = T_match_query[:3, 3] / np.linalg.norm(T_match_query[:3, 3])
    assert np.degrees(np.arccos(np.clip(motion.direction @ true_dir, -1, 1))) < 1.0


def test_camera_motion_needs_correspondences():
    assert camera_motion(np.zeros((5, 2)), np.zeros((5, 2)), KITTI_K) is None


def test_camera_motion_of_points_that_did_not_move_is_none_not_an_error():
    """The five-point solver has no root when every point matches itself (OpenCV raises there)."""
    points = np.random.default_rng(0).uniform(0, 500, (20, 2))
    assert camera_motion(points, points.copy(), KITTI_K) is None


def test_orthonormalize_repairs_rounded_rotations():
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    T = make_pose(np.round(R, 5), [1, 2, 3])
    fixed = orthonormalize(T)
    assert np.allclose(fixed[:3, :3] @ fixed[:3, :3].T, np.eye(3), atol=1e-12)
    assert np.allclose(fixed[:3, 3], [1, 2, 3])


def test_ate_is_invariant_to_a_rigid_motion_and_measures_noise():
    rng = np.random.default_rng(5)
    traj = np.cumsum(rng.normal(0, 1, (200, 3)), axis=0)
    moved = transform_points(random_pose(rng), traj)
    assert ate_rmse(moved, traj) < 1e-9
    noisy = traj + rng.normal(0, 0.1, traj.shape)
    assert 0.12 < ate_rmse(noisy, traj) < 0.2  # sqrt(3) * 0.1 minus what alignment absorbs
    T = align_rigid(moved, traj)
    assert np.allclose(transform_points(T, moved), traj, atol=1e-9)


def test_translation_direction_check():
    from loopclosure_slam.constraints import RegistrationParams, RegistrationResult, verify_registration

    params = RegistrationParams()
    good = RegistrationResult(make_pose(t=[2.0, 0.2, 0]), overlap=0.8, inliers=1000, rmse_m=0.1,
                              fixed_point_shift=(0.0, 0.0), information=np.eye(6))
    assert verify_registration(good, np.eye(3), params, direction=np.array([1.0, 0, 0])) is None
    reason = verify_registration(good, np.eye(3), params, direction=np.array([0, 1.0, 0]))
    assert reason and "direction" in reason
    short = RegistrationResult(make_pose(t=[0.1, 0, 0]), 0.8, 1000, 0.1, (0.0, 0.0), np.eye(6))
    assert verify_registration(short, np.eye(3), params, direction=np.array([0, 1.0, 0])) is None  # too short to tell
    turned = RegistrationResult(make_pose(Rotation.from_euler("z", 30, degrees=True).as_matrix()), 0.8, 1000, 0.1,
                                (0.0, 0.0), np.eye(6))
    assert "rotation disagrees" in verify_registration(turned, np.eye(3), params)
    unconverged = RegistrationResult(np.eye(4), 0.8, 1000, 0.1, (0.3, 0.0), np.eye(6))
    assert "did not converge" in verify_registration(unconverged, None, params)


def test_loop_errors_compare_lidar_constraints_with_camera_ground_truth():
    """summary.json's loop_error: a constraint in the LiDAR frame against camera-frame KITTI poses."""
    from loopclosure_slam.pipeline import loop_errors

    rng = np.random.default_rng(6)
    T_cam_velo = random_pose(rng, 1.0)
    T_velo_cam = invert(T_cam_velo)
    velo = [random_pose(rng), random_pose(rng)]
    cam = np.stack([T_cam_velo @ T @ T_velo_cam for T in velo])  # the same rig motion seen by the camera
    exact = LoopConstraint(0, 1, relative(velo[0], velo[1]), np.eye(6), 50, 1.0)
    assert np.allclose(loop_errors([exact], cam, T_cam_velo), 0, atol=1e-6)
    off = LoopConstraint(0, 1, exact.T_i_j @ make_pose(t=[0.3, 0, 0]), np.eye(6), 50, 1.0)
    assert np.allclose(loop_errors([off], cam, T_cam_velo)[0], (0.3, 0.0), atol=1e-6)
    # the inverse direction is an error, not an equivalent statement
    assert loop_errors([LoopConstraint(0, 1, invert(exact.T_i_j), np.eye(6), 50, 1.0)], cam, T_cam_velo)[0][0] > 0.1
    camera_only = LoopConstraint(0, 1, exact.T_i_j, np.eye(6), 50, 1.0, metric=False)
    assert loop_errors([camera_only], cam, T_cam_velo) == []


def test_pair_errors_see_what_differs_between_two_visits_not_what_they_share():
    """summary.json's loop_pairs_*_error: the trajectory's own relative pose between a loop's two keyframes."""
    from loopclosure_slam.geometry import pair_errors

    rng = np.random.default_rng(8)
    truth = np.stack([random_pose(rng) for _ in range(6)])
    motion = random_pose(rng, 1.0)
    moved = np.stack([motion @ T for T in truth])  # one rigid motion of the whole trajectory
    assert np.allclose(pair_errors([(0, 5), (1, 3)], moved, truth), 0, atol=1e-6)
    off = truth.copy()
    off[5] = off[5] @ make_pose(t=[0.0, 0.25, 0.0])  # the second visit alone is off
    errors = pair_errors([(0, 5), (1, 3)], off, truth)
    assert np.allclose(errors[0], (0.25, 0.0), atol=1e-6)
    assert np.allclose(errors[1], 0, atol=1e-6)


def test_scale_corrected_ate_removes_only_a_uniform_scale():
    rng = np.random.default_rng(7)
    traj = np.cumsum(rng.normal(0, 1, (200, 3)), axis=0)
    shrunk = transform_points(random_pose(rng), 0.96 * traj)  # odometry 4 % short, moved and turned
    assert ate_rmse(shrunk, traj) > 0.5
    assert ate_rmse(shrunk, traj, correct_scale=True) < 1e-9
    noisy = traj + rng.normal(0, 0.1, traj.shape)
    assert abs(ate_rmse(noisy, traj, correct_scale=True) - ate_rmse(noisy, traj)) < 0.01
