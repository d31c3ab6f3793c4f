"""Batched SE(2) / SE(3) algebra on stacks of homogeneous matrices, in gtsam's tangent orders.

Pose2 tangents are (x, y, theta) and Pose3 tangents (omega, v), as in gtsam's noise models, so
covariances read from gtsam factors can be transported with these adjoints unchanged.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def tangent_dim(T: np.ndarray) -> int:
    """3 for a stack of 3x3 (SE(2)) matrices, 6 for 4x4 (SE(3))."""
    size = T.shape[-1]
    if size not in (3, 4) or T.shape[-2] != size:
        raise ValueError(f"poses must be 3x3 (SE(2)) or 4x4 (SE(3)) matrices, not {T.shape[-2:]}")
    return 3 if size == 3 else 6


def inverse(T: np.ndarray) -> np.ndarray:
    d = T.shape[-1] - 1
    R, t = T[..., :d, :d], T[..., :d, d]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :d, :d] = Rt
    out[..., :d, d] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., d, d] = 1.0
    return out


def adjoint(T: np.ndarray) -> np.ndarray:
    """Ad(T), mapping a tangent at T's child frame to its parent: exp(Ad(T) xi) T = T exp(xi)."""
    if tangent_dim(T) == 3:
        out = np.zeros(T.shape[:-2] + (3, 3))
        out[..., :2, :2] = T[..., :2, :2]
        out[..., 0, 2] = T[..., 1, 2]
        out[..., 1, 2] = -T[..., 0, 2]
        out[..., 2, 2] = 1.0
        return out
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros(T.shape[:-2] + (6, 6))
    out[..., :3, :3] = R
    out[..., 3:, 3:] = R
    out[..., 3:, :3] = skew(t) @ R
    return out


def skew(v: np.ndarray) -> np.ndarray:
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def small_error(T: np.ndarray) -> np.ndarray:
    """The tangent of a near-identity transform to first order: (rotation vector, translation).

    It equals gtsam's Logmap up to second-order terms, which is all a chi-square test of small
    errors needs; far from the identity it stays a large vector (no wrap-around to small values
    except the rotation angle's own, near pi)."""
    if tangent_dim(T) == 3:
        theta = np.arctan2(T[..., 1, 0], T[..., 0, 0])
        return np.stack([T[..., 0, 2], T[..., 1, 2], theta], axis=-1)
    shape = T.shape[:-2]
    rotvec = Rotation.from_matrix(T[..., :3, :3].reshape(-1, 3, 3)).as_rotvec().reshape(shape + (3,))
    return np.concatenate([rotvec, T[..., :3, 3]], axis=-1)


def relative_small_error(F_rows: np.ndarray, F_cols: np.ndarray) -> np.ndarray:
    """small_error(F_r^-1 F_c) for every row r and column c (rows x cols x m), without forming the
    rows x cols stack of matrix products: in 2D from angles and rotated offsets element-wise, in
    3D with one matrix product over all pairs for the rotations."""
    d = F_rows.shape[-1] - 1
    R_r, t_r, R_c, t_c = F_rows[:, :d, :d], F_rows[:, :d, d], F_cols[:, :d, :d], F_cols[:, :d, d]
    # R_r^T (t_c - t_r) = R_r^T t_c - R_r^T t_r
    offset = np.einsum("rij,ci->rcj", R_r, t_c) - np.einsum("rij,ri->rj", R_r, t_r)[:, None]
    if d == 2:
        angle_r = np.arctan2(R_r[:, 1, 0], R_r[:, 0, 0])
        angle_c = np.arctan2(R_c[:, 1, 0], R_c[:, 0, 0])
        theta = np.angle(np.exp(1j * (angle_c[None] - angle_r[:, None])))
        return np.concatenate([offset, theta[..., None]], axis=-1)
    R = np.tensordot(R_r, R_c, axes=([1], [1])).transpose(0, 2, 1, 3)  # rows x cols x 3 x 3
    rotvec = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_rotvec().reshape(R.shape[:2] + (3,))
    return np.concatenate([rotvec, offset], axis=-1)


def transport(A: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """A cov A^T over stacks."""
    return A @ cov @ np.swapaxes(A, -1, -2)
