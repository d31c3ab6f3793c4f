"""Rigid-body helpers on 4x4 homogeneous matrices, and trajectory error after rigid alignment."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def orthonormalize(T: np.ndarray) -> np.ndarray:
    """The nearest proper rigid transform: file-parsed rotations are orthogonal only to ~1e-7,
    which Sophus (inside KISS-ICP) rejects by aborting the process."""
    T = np.array(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    T[:3, :3] = R
    T[3] = (0.0, 0.0, 0.0, 1.0)
    return T


def make_pose(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=np.float64).ravel()
    return T


def invert(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_pose(R.T, -R.T @ t)


def relative(T_w_a: np.ndarray, T_w_b: np.ndarray) -> np.ndarray:
    """T_a_b: the pose of b in a's frame (the measurement of a ``BetweenFactor(a, b)``)."""
    return invert(T_w_a) @ T_w_b


def rotation_angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))


def pose_error(T_est: np.ndarray, T_ref: np.ndarray) -> tuple[float, float]:
    """(translation error in the units of the poses, rotation error in degrees) of T_est against T_ref."""
    E = invert(T_ref) @ T_est
    return float(np.linalg.norm(E[:3, 3])), rotation_angle_deg(E[:3, :3])


def pair_errors(pairs, estimate: np.ndarray, truth: np.ndarray) -> list[tuple[float, float]]:
    """(translation, rotation in degrees) error of a trajectory's own relative pose between each
    pair of poses (i, j) against the ground truth's: what a loop between them can correct, unlike
    the ATE, which also holds errors both visits of a place share."""
    return [pose_error(relative(estimate[i], estimate[j]), relative(truth[i], truth[j])) for i, j in pairs]


def change_frame(T_a: np.ndarray, T_a_b: np.ndarray) -> np.ndarray:
    """Express a motion of frame a in frame b, where T_a_b maps b coordinates into a:
    ``T_b = T_a_b^-1 @ T_a @ T_a_b`` (e.g. a camera-frame KITTI pose into the LiDAR frame)."""
    return invert(T_a_b) @ T_a @ T_a_b


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return points @ T[:3, :3].T + T[:3, 3]


def align_rigid(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The rigid transform (no scale) that best maps source positions (N x 3) onto target (Horn/Kabsch)."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    if len(source) < 3:
        return make_pose(t=mu_t - mu_s)
    rot, _ = Rotation.align_vectors(target - mu_t, source - mu_s)
    R = rot.as_matrix()
    return make_pose(R, mu_t - R @ mu_s)


def align_similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray]:
    """(scale s, rigid T) that best map source positions onto target as s * R p + t (Umeyama).

    The best rotation does not depend on the scale, so it is ``align_rigid``'s; the scale is
    then the least-squares ratio of the centred, rotated source to the centred target."""
    R = align_rigid(source, target)[:3, :3]
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    S = (source - mu_s) @ R.T
    scale = float(np.sum((target - mu_t) * S) / max(float(np.sum(S**2)), 1e-12))
    return scale, make_pose(R, mu_t - scale * R @ mu_s)


def ate_rmse(estimate: np.ndarray, reference: np.ndarray, correct_scale: bool = False) -> float:
    """Absolute trajectory error: RMSE of positions (N x 3) after the best rigid alignment
    (``correct_scale``: the best similarity, as evo's ``--correct_scale``, which leaves out a
    uniform scale error of the estimate)."""
    estimate = np.asarray(estimate, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if estimate.shape != reference.shape or estimate.ndim != 2:
        raise ValueError(f"trajectories differ in shape: {estimate.shape} vs {reference.shape}")
    if estimate.shape[1] == 2:  # planar trajectories: align in the plane
        estimate = np.column_stack([estimate, np.zeros(len(estimate))])
        reference = np.column_stack([reference, np.zeros(len(reference))])
    if correct_scale and len(estimate) >= 3:
        scale, T = align_similarity(estimate, reference)
        aligned = transform_points(T, scale * estimate)
    else:
        aligned = transform_points(align_rigid(estimate, reference), estimate)
    return float(np.sqrt(np.mean(np.sum((aligned - reference) ** 2, axis=1))))


KITTI_SEGMENTS_M = (100, 200, 300, 400, 500, 600, 700, 800)


def relative_drift(estimate: np.ndarray, reference: np.ndarray, lengths=KITTI_SEGMENTS_M,
                   step: int = 10) -> dict:
    """Odometry drift as the KITTI odometry benchmark scores it: for every ``step``-th first pose
    and every segment length, the translation and rotation error of the estimated motion over the
    segment, per metre of segment. Returns the means (``translation_pct``: percent of the distance,
    ``rotation_deg_per_100m``) and the segment lengths that fitted in the drive.

    ``estimate`` and ``reference`` are N x 4 x 4 poses of the same frames (any world frames)."""
    estimate = np.asarray(estimate, dtype=np.float64)
    reference = np.asarray(reference, dtype=np.float64)
    if estimate.shape != reference.shape or estimate.ndim != 3:
        raise ValueError(f"trajectories differ in shape: {estimate.shape} vs {reference.shape}")
    driven = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(reference[:, :3, 3], axis=0), axis=1))])
    t_err, r_err, used = [], [], set()
    for first in range(0, len(reference), step):
        for length in lengths:
            last = int(np.searchsorted(driven, driven[first] + length))
            if last >= len(reference):
                continue
            E = invert(relative(reference[first], reference[last])) @ relative(estimate[first], estimate[last])
            t_err.append(float(np.linalg.norm(E[:3, 3])) / length)
            r_err.append(rotation_angle_deg(E[:3, :3]) / length)
            used.add(length)
    if not t_err:
        raise ValueError(f"the drive ({driven[-1]:.0f} m) is shorter than the shortest segment ({min(lengths)} m)")
    return {"translation_pct": 100.0 * float(np.mean(t_err)), "rotation_deg_per_100m": 100.0 * float(np.mean(r_err)),
            "segments_m": sorted(used), "segments": len(t_err), "distance_m": float(driven[-1])}
