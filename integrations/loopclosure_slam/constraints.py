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

    voxel_size: float = 1.0  # scans are stored at half of it
    max_range: float = 100.0
    # (voxel size, kernel scale) per ICP stage, coarse to fine: KISS-ICP only looks for a
    # correspondence in the neighbouring voxels, so metre-sized seed errors need coarse voxels
    stages_m: tuple[tuple[float, float], ...] = ((4.0, 4.0), (2.0, 2.0), (1.0, 1.0), (0.5, 0.5))
    max_iterations: int = 500
    normal_neighbours: int = 10  # target points per local plane fit (point-to-plane information)
    inlier_distance_m: float = 0.5
    min_overlap: float = 0.3
    min_inliers: int = 200
    max_rotation_disagreement_deg: float = 10.0  # LiDAR vs camera relative rotation
    # LiDAR translation vs the essential matrix's direction, checked when the baseline is long
    # enough for the camera to tell the direction
    max_direction_disagreement_deg: float = 30.0
    min_baseline_for_direction_m: float = 0.5
    # translation seeds along the camera's direction (metres): ICP in a street of parallel
    # facades barely moves along the street, so it is started at several distances
    direction_seeds_m: tuple[float, ...] = (0.0, 1.5, 3.0)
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


def point_to_plane_hessian(source_points: np.ndarray, source_normals: np.ndarray) -> np.ndarray:
    """J^T J of point-to-plane residuals n . (T exp(xi) p - q) over the source points.

    With the normal n expressed in the source frame, dr/dxi = [(p x n)^T, n^T]: a plane only
    constrains motion along its normal, so a street of parallel facades leaves the along-track
    direction (nearly) unconstrained, which the point-to-point Hessian would hide.
    """
    J = np.hstack([np.cross(source_points, source_normals), source_normals])
    return J.T @ J


def fit_information(source_points: np.ndarray, target_normals: np.ndarray, T: np.ndarray,
                    matched: np.ndarray, params: RegistrationParams) -> np.ndarray:
    """Information = (cov_fit + floor)^-1 with cov_fit = sigma^2 H^-1 from the point-to-plane fit.

    ``source_points`` (source frame) are matched to ``matched`` target points with plane normals
    ``target_normals`` (target frame) under the pose T. sigma is the RMS point-to-plane residual;
    the floor (model error) keeps correlated residuals from making the constraint absurdly
    confident; a degenerate direction keeps ~zero information.
    """
    residual = np.einsum("ij,ij->i", transform_points(T, source_points) - matched, target_normals)
    sigma = max(float(np.sqrt(np.mean(residual**2))), 1e-3)
    source_normals = target_normals @ T[:3, :3]  # rows: R^T n
    H = point_to_plane_hessian(source_points, source_normals) / sigma**2
    cov_fit = np.linalg.inv(H + 1e-9 * np.eye(6))
    floor = np.diag([np.radians(params.sigma_floor_rotation_deg) ** 2] * 3
                    + [params.sigma_floor_translation_m**2] * 3)
    info = np.linalg.inv(cov_fit + floor)
    return (info + info.T) / 2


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
        target = np.asarray(target, np.float64)
        source = np.asarray(source, np.float64)
        T = orthonormalize(seed)
        for voxel, kernel in p.stages_m:
            T, voxel_map, src = self._align(target, source, T, voxel, kernel)
        again, _, _ = self._align(target, source, T, *p.stages_m[-1], voxel_map=voxel_map)
        shift = pose_error(again, T)
        cloud = voxel_map.point_cloud()
        tree = cKDTree(cloud)
        dist, nearest = tree.query(transform_points(T, src), distance_upper_bound=p.inlier_distance_m)
        inlier = np.isfinite(dist)
        n = int(inlier.sum())
        rmse = float(np.sqrt(np.mean(dist[inlier] ** 2))) if n else float("inf")
        info = np.zeros((6, 6))
        if n >= 6:
            normals = _normals(cloud, tree, nearest[inlier], p.normal_neighbours)
            info = fit_information(src[inlier], normals, T, cloud[nearest[inlier]], p)
        return RegistrationResult(T, n / max(len(src), 1), n, rmse, shift, info)

    def _align(self, target, source, T, voxel, kernel, voxel_map=None):
        if voxel_map is None:
            voxel_map = VoxelHashMap(voxel_size=voxel, max_distance=self.params.max_range, max_points_per_voxel=20)
            voxel_map.update(voxel_down_sample(target, voxel * 0.5), np.eye(4))
        src = voxel_down_sample(source, voxel * 1.5)
        T = orthonormalize(self._icp.align_points_to_map(src, voxel_map, T, 3.0 * kernel, kernel))
        return T, voxel_map, src


def _normals(cloud: np.ndarray, tree: cKDTree, index: np.ndarray, k: int) -> np.ndarray:
    """Unit normals (target frame) of local planes fitted to the k target points around each index."""
    _, nbr = tree.query(cloud[index], k=min(k, len(cloud)))
    pts = cloud[nbr]  # M x k x 3
    centred = pts - pts.mean(axis=1, keepdims=True)
    cov = np.einsum("mki,mkj->mij", centred, centred)
    _, vecs = np.linalg.eigh(cov)
    return vecs[:, :, 0]  # eigenvector of the smallest eigenvalue


def verify_registration(result: RegistrationResult, seed_rotation: np.ndarray | None,
                        params: RegistrationParams, direction: np.ndarray | None = None) -> str | None:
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
    t = result.T[:3, 3]
    if direction is not None and np.linalg.norm(t) >= params.min_baseline_for_direction_m:
        angle = float(np.degrees(np.arccos(np.clip(t @ direction / np.linalg.norm(t), -1.0, 1.0))))
        if angle > params.max_direction_disagreement_deg:
            return (f"LiDAR translation direction disagrees with the image pair's by {angle:.0f} deg "
                    f"(> {params.max_direction_disagreement_deg:.0f})")
    return None


def scan_constraint(i: int, j: int, scan_i: np.ndarray, scan_j: np.ndarray, seed_T_i_j: np.ndarray,
                    registration: ScanRegistration, *, seed_is_visual: bool, inliers: int = 0,
                    score: float = 0.0, direction: np.ndarray | None = None) -> LoopConstraint | Rejection:
    """Register keyframe j's scan onto keyframe i's and return the constraint T_i_j or a rejection.

    ``seed_T_i_j`` is the initial guess (rotation from the images when ``seed_is_visual``, which
    also enables the camera/LiDAR rotation agreement check). ``direction`` is the unit translation
    direction from the images (sensor frame): ICP then also starts at each of the
    ``direction_seeds_m`` along it, the registration with the largest overlap is kept, and its
    translation must agree with the direction.
    """
    p = registration.params
    seeds = [seed_T_i_j]
    if direction is not None:
        seeds = []
        for dist in p.direction_seeds_m:
            seed = seed_T_i_j.copy()
            seed[:3, 3] = dist * direction
            seeds.append(seed)
    result = max((registration.register(scan_i, scan_j, seed) for seed in seeds), key=lambda r: r.overlap)
    reason = verify_registration(result, seed_T_i_j[:3, :3] if seed_is_visual else None, p, direction)
    details = {"overlap": round(result.overlap, 3), "inlier_points": result.inliers,
               "rmse_m": round(result.rmse_m, 3) if np.isfinite(result.rmse_m) else None}
    if reason:
        return Rejection(i, j, reason, details)
    return LoopConstraint(i, j, result.T, result.information, inliers, score, result.overlap, result.rmse_m)
