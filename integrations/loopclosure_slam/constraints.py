"""A verified visual loop becomes a metric constraint by registering the two keyframes' scans.

Registration is KISS-ICP's point-to-voxel-map ICP (its pybind registration and voxel hash map),
run coarse to fine from a seed whose rotation comes from the image pair. A constraint is kept
only when the ICP converged to a fixed point, enough of the source scan overlaps the target and
the LiDAR rotation agrees with the camera's; otherwise the pair is rejected with its reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from kiss_icp.mapping import VoxelHashMap
from kiss_icp.registration import Registration
from kiss_icp.voxelization import voxel_down_sample
from scipy.spatial import cKDTree

from .geometry import orthonormalize, pose_error, rotation_angle_deg, transform_points


@dataclass(frozen=True)
class RegistrationParams:
    """How loop scans are registered and when the result is trusted (metres and degrees)."""

    voxel_size: float = 1.0
    max_range: float = 100.0
    # ICP kernel scale per stage, coarse to fine: a loop's seed can be metres off in translation
    stages_m: tuple[float, ...] = (8.0, 4.0, 2.0, 1.0, 0.5)
    max_iterations: int = 500
    inlier_distance_m: float = 0.5
    min_overlap: float = 0.3
    min_inliers: int = 200
    max_rotation_disagreement_deg: float = 10.0  # LiDAR vs camera relative rotation
    fixed_point_translation_m: float = 0.05
    fixed_point_rotation_deg: float = 0.5
    # model error added to the fit covariance: ICP residuals are correlated, so the
    # point-count Hessian alone is far too confident
    sigma_floor_translation_m: float = 0.05
    sigma_floor_rotation_deg: float = 0.25


@dataclass
class LoopConstraint:
    """Keyframe j (the later, query frame) seen from keyframe i (the earlier, matched frame).

    ``T_i_j`` is the pose of j in i's frame (x_i = T_i_j x_j), in metres; the measurement of
    ``BetweenFactorPose3(X(i), X(j), T_i_j)``. ``information`` is 6x6 in GTSAM's Pose3 tangent
    order (rotation x, y, z in radians, then translation x, y, z in metres). ``metric`` is False
    for camera-only constraints, whose translation is a unit direction (scale unknown).
    """

    i: int
    j: int
    T_i_j: np.ndarray
    information: np.ndarray
    inliers: int
    score: float
    overlap: float = 0.0
    rmse_m: float = 0.0
    metric: bool = True

    def inverse(self) -> "LoopConstraint":
        """The same constraint stated from j to i (information moved by the adjoint)."""
        from .geometry import invert

        T_j_i = invert(self.T_i_j)
        # (T exp(xi))^-1 = T^-1 exp(-Ad(T) xi): the covariance moves by the adjoint of T_i_j
        Ad = adjoint(self.T_i_j)
        info = np.linalg.inv(Ad @ np.linalg.inv(self.information) @ Ad.T)
        return LoopConstraint(self.j, self.i, T_j_i, info, self.inliers, self.score, self.overlap,
                              self.rmse_m, self.metric)

    def as_dict(self) -> dict:
        return {"i": self.i, "j": self.j, "T_i_j": np.round(self.T_i_j, 6).tolist(),
                "information_diag": np.round(np.diag(self.information), 3).tolist(),
                "inliers": self.inliers, "score": round(self.score, 4), "overlap": round(self.overlap, 4),
                "rmse_m": round(self.rmse_m, 4), "metric": self.metric}


@dataclass
class Rejection:
    """A visual loop that did not become a constraint, and why."""

    i: int
    j: int
    reason: str
    details: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"i": self.i, "j": self.j, "reason": self.reason, **self.details}


@dataclass
class RegistrationResult:
    T: np.ndarray  # target <- source
    overlap: float
    inliers: int
    rmse_m: float
    fixed_point_shift: tuple[float, float]  # (m, deg) moved by one more fine ICP from the result
    information: np.ndarray


def skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def adjoint(T: np.ndarray) -> np.ndarray:
    """Adjoint of a pose in (rotation, translation) tangent order, as GTSAM's Pose3.AdjointMap."""
    R, t = T[:3, :3], T[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[:3, :3] = R
    Ad[3:, 3:] = R
    Ad[3:, :3] = skew(t) @ R
    return Ad


def point_to_point_hessian(source_points: np.ndarray) -> np.ndarray:
    """J^T J of point residuals under a right perturbation T exp(xi) of the source points.

    For x = T exp(xi) p, dx/dxi = R [-[p]x | I]; R cancels in J^T J, so only the source points
    (in the source frame) matter.
    """
    p = np.asarray(source_points, dtype=np.float64).reshape(-1, 3)
    # sum over points of [[S^T S, S], [-S, I]] with S = [p]x, in closed form
    H = np.zeros((6, 6))
    H[:3, :3] = np.sum(p * p) * np.eye(3) - p.T @ p
    H[:3, 3:] = skew(p.sum(axis=0))
    H[3:, :3] = -H[:3, 3:]
    H[3:, 3:] = len(p) * np.eye(3)
    return H


def fit_information(inlier_source_points: np.ndarray, rmse_m: float, params: RegistrationParams) -> np.ndarray:
    """Information = (sigma^2 H^-1 + floor)^-1: the fit's shape and residual, plus model error."""
    H = point_to_point_hessian(inlier_source_points)
    sigma = max(rmse_m, 1e-3)
    cov_fit = sigma**2 * np.linalg.pinv(H)
    floor = np.diag([np.radians(params.sigma_floor_rotation_deg) ** 2] * 3
                    + [params.sigma_floor_translation_m**2] * 3)
    return np.linalg.inv(cov_fit + floor)


class ScanRegistration:
    """KISS-ICP registration of one scan (source) onto another scan or local map (target)."""

    def __init__(self, params: RegistrationParams | None = None) -> None:
        self.params = params or RegistrationParams()
        self._icp = Registration(max_num_iterations=self.params.max_iterations,
                                 convergence_criterion=1e-4, max_num_threads=1)

    def register(self, target: np.ndarray, source: np.ndarray, seed: np.ndarray) -> RegistrationResult:
        """Register ``source`` onto ``target`` (both N x 3 in their own frames) from ``seed``
        (target <- source); return the pose with its overlap, residual and information."""
        p = self.params
        voxel_map = VoxelHashMap(voxel_size=p.voxel_size, max_distance=p.max_range, max_points_per_voxel=20)
        voxel_map.update(voxel_down_sample(np.asarray(target, np.float64), p.voxel_size * 0.5), np.eye(4))
        src = voxel_down_sample(np.asarray(source, np.float64), p.voxel_size * 1.5)
        T = orthonormalize(seed)
        for kernel in p.stages_m:
            T = orthonormalize(self._icp.align_points_to_map(src, voxel_map, T, 3.0 * kernel, kernel))
        again = orthonormalize(self._icp.align_points_to_map(src, voxel_map, T, 3.0 * p.stages_m[-1], p.stages_m[-1]))
        shift = pose_error(again, T)
        tree = cKDTree(voxel_map.point_cloud())
        dist, _ = tree.query(transform_points(T, src), distance_upper_bound=p.inlier_distance_m)
        inlier = np.isfinite(dist)
        n = int(inlier.sum())
        rmse = float(np.sqrt(np.mean(dist[inlier] ** 2))) if n else float("inf")
        info = fit_information(src[inlier], rmse, p) if n >= 6 else np.zeros((6, 6))
        return RegistrationResult(T, n / max(len(src), 1), n, rmse, shift, info)


def verify_registration(result: RegistrationResult, seed_rotation: np.ndarray | None,
                        params: RegistrationParams) -> str | None:
    """The reason to reject a registration, or None when it is trustworthy."""
    moved_m, moved_deg = result.fixed_point_shift
    if moved_m > params.fixed_point_translation_m or moved_deg > params.fixed_point_rotation_deg:
        return f"ICP did not converge (one more pass moved {moved_m:.3f} m, {moved_deg:.2f} deg)"
    if result.inliers < params.min_inliers:
        return f"too few inlier points ({result.inliers} < {params.min_inliers})"
    if result.overlap < params.min_overlap:
        return f"overlap {result.overlap:.2f} below {params.min_overlap:.2f}"
    if seed_rotation is not None:
        disagreement = rotation_angle_deg(seed_rotation.T @ result.T[:3, :3])
        if disagreement > params.max_rotation_disagreement_deg:
            return (f"LiDAR rotation disagrees with the image pair's by {disagreement:.1f} deg "
                    f"(> {params.max_rotation_disagreement_deg:.1f})")
    return None


def scan_constraint(i: int, j: int, scan_i: np.ndarray, scan_j: np.ndarray, seed_T_i_j: np.ndarray,
                    registration: ScanRegistration, *, seed_is_visual: bool, inliers: int = 0,
                    score: float = 0.0) -> LoopConstraint | Rejection:
    """Register keyframe j's scan onto keyframe i's and return the constraint T_i_j or a rejection.

    ``seed_T_i_j`` is the initial guess (rotation from the images when ``seed_is_visual``, which
    also enables the camera/LiDAR rotation agreement check).
    """
    result = registration.register(scan_i, scan_j, seed_T_i_j)
    reason = verify_registration(result, seed_T_i_j[:3, :3] if seed_is_visual else None, registration.params)
    details = {"overlap": round(result.overlap, 3), "inlier_points": result.inliers,
               "rmse_m": round(result.rmse_m, 3) if np.isfinite(result.rmse_m) else None}
    if reason:
        return Rejection(i, j, reason, details)
    return LoopConstraint(i, j, result.T, result.information, inliers, score, result.overlap, result.rmse_m)
