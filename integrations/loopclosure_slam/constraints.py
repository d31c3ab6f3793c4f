"""A verified visual loop becomes a metric constraint by registering the two keyframes' scans.

Registration is KISS-ICP's point-to-voxel-map ICP (its pybind registration and voxel hash map),
run coarse to fine from a seed whose rotation comes from the image pair, then refined
point-to-plane against the target's well-defined local planes. The refinement matters: a
point-to-point ICP between two scans of flat ground locks the scans' rings of ground returns
onto each other, i.e. onto zero translation, and slides along parallel facades only
reluctantly; point-to-plane residuals leave both directions to the points that constrain them.
A constraint is kept only when the refinement converged to a fixed point, enough of the source
scan overlaps the target, registrations from different seeds agree, and the LiDAR rotation and
translation direction agree with the camera's; otherwise the pair is rejected with its reason.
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
    # point-to-plane refinement: correspondence distance per stage (m), Cauchy scale of the
    # residuals (m), Gauss-Newton iterations per stage
    plane_stages_m: tuple[float, ...] = (2.0, 1.0, 0.5)
    plane_kernel_m: float = 0.2
    plane_iterations: int = 15
    normal_neighbours: int = 12  # target points per local plane fit
    # a local plane is used only when its normal is well defined: smallest/middle eigenvalue of
    # the neighbourhood's scatter below this (points along one LiDAR ring have no plane)
    max_planarity_ratio: float = 0.1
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
    # seeds that end as good fits (overlap within this fraction of the best) must agree within
    # the tolerances below, or the registration is ambiguous (e.g. along a featureless street)
    ambiguity_overlap_ratio: float = 0.9
    ambiguity_translation_m: float = 0.3
    ambiguity_rotation_deg: float = 1.0
    # seeds that an ICP stage brings this close together go on as one (far inside the ambiguity
    # tolerances, so merging never hides a disagreement)
    merge_translation_m: float = 0.05
    merge_rotation_deg: float = 0.25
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
    fixed_point_shift: tuple[float, float]  # (m, deg) moved by one more refinement from the result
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
    J = plane_jacobian(source_points, source_normals)
    return J.T @ J


def plane_jacobian(source_points: np.ndarray, source_normals: np.ndarray) -> np.ndarray:
    """Rows dr/dxi = [(p x n)^T, n^T] of the point-to-plane residuals (normals in the source frame)."""
    return np.hstack([np.cross(source_points, source_normals), source_normals])


def fit_information(source_points: np.ndarray, target_normals: np.ndarray, T: np.ndarray,
                    matched: np.ndarray, params: RegistrationParams,
                    weights: np.ndarray | None = None) -> np.ndarray:
    """Information = (cov_fit + floor)^-1 with cov_fit = sigma^2 H^-1 from the point-to-plane fit.

    ``source_points`` (source frame) are matched to ``matched`` target points with plane normals
    ``target_normals`` (target frame) under the pose T, with robust ``weights`` (default 1).
    sigma is the (weighted) RMS point-to-plane residual; the floor (model error) keeps correlated
    residuals from making the constraint absurdly confident; a degenerate direction keeps ~zero
    information.
    """
    w = np.ones(len(source_points)) if weights is None else np.asarray(weights, np.float64)
    residual = np.einsum("ij,ij->i", transform_points(T, source_points) - matched, target_normals)
    sigma = max(float(np.sqrt(np.sum(w * residual**2) / max(np.sum(w), 1e-12))), 1e-3)
    J = plane_jacobian(source_points, target_normals @ T[:3, :3])  # normals in the source frame: R^T n
    H = (J * w[:, None]).T @ J / sigma**2
    cov_fit = np.linalg.inv(H + 1e-9 * np.eye(6))
    floor = np.diag([np.radians(params.sigma_floor_rotation_deg) ** 2] * 3
                    + [params.sigma_floor_translation_m**2] * 3)
    info = np.linalg.inv(cov_fit + floor)
    return (info + info.T) / 2


class PlaneTarget:
    """A target cloud with the unit normals of its local planes, for point-to-plane ICP.

    A point's normal is the least-scatter direction of its ``normal_neighbours`` nearest points;
    it is kept only where that direction is well defined (a plane, not a line of points along a
    LiDAR ring nor a blob).
    """

    def __init__(self, cloud: np.ndarray, params: RegistrationParams) -> None:
        self.params = params
        self.cloud = np.asarray(cloud, np.float64)
        self.tree = cKDTree(self.cloud)
        k = min(params.normal_neighbours, len(self.cloud))
        _, nbr = self.tree.query(self.cloud, k=k)
        pts = self.cloud[nbr.reshape(len(self.cloud), -1)]
        centred = pts - pts.mean(axis=1, keepdims=True)
        evals, evecs = np.linalg.eigh(np.einsum("mki,mkj->mij", centred, centred))
        self.normals = evecs[:, :, 0]
        self.planar = (k >= 3) & (evals[:, 0] < params.max_planarity_ratio * evals[:, 1])

    def matches(self, source: np.ndarray, T: np.ndarray, max_distance: float):
        """(source mask, target index) of the source points whose nearest target point under T
        lies within ``max_distance`` and has a plane."""
        dist, idx = self.tree.query(transform_points(T, source), distance_upper_bound=max_distance)
        mask = np.isfinite(dist)
        mask[mask] &= self.planar[idx[mask]]
        return mask, idx[mask]

    def residuals(self, source: np.ndarray, T: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Point-to-plane distances of the source points under T to their matched target planes."""
        return np.einsum("ij,ij->i", transform_points(T, source) - self.cloud[idx], self.normals[idx])

    def weights(self, residual: np.ndarray) -> np.ndarray:
        return 1.0 / (1.0 + (residual / self.params.plane_kernel_m) ** 2)  # Cauchy

    def refine(self, source: np.ndarray, T: np.ndarray, stages_m: tuple[float, ...]) -> np.ndarray:
        """Gauss-Newton point-to-plane ICP (Cauchy-weighted, right-perturbed) from T, per stage."""
        import gtsam

        p = self.params
        T = orthonormalize(T)
        for max_distance in stages_m:
            for _ in range(p.plane_iterations):
                mask, idx = self.matches(source, T, max_distance)
                if mask.sum() < 6:
                    return T
                src = source[mask]
                residual = self.residuals(src, T, idx)
                w = self.weights(residual)
                J = plane_jacobian(src, self.normals[idx] @ T[:3, :3])  # normals in the source frame
                H = (J * w[:, None]).T @ J
                g = (J * w[:, None]).T @ residual
                # a little damping keeps an unobservable direction (a corridor's axis) still
                xi = -np.linalg.solve(H + 1e-6 * max(np.trace(H), 1e-9) / 6 * np.eye(6), g)
                T = orthonormalize(T @ gtsam.Pose3.Expmap(xi).matrix())
                if np.linalg.norm(xi) < 1e-5:
                    break
        return T


class ScanRegistration:
    """KISS-ICP registration of one scan (source) onto another scan or local map (target),
    refined point-to-plane."""

    def __init__(self, params: RegistrationParams | None = None) -> None:
        self.params = params or RegistrationParams()
        self._icp = Registration(max_num_iterations=self.params.max_iterations,
                                 convergence_criterion=1e-4, max_num_threads=1)

    def register(self, target: np.ndarray, source: np.ndarray, seed: np.ndarray) -> RegistrationResult:
        """Register ``source`` onto ``target`` (both N x 3 in their own frames) from ``seed``
        (target <- source); return the pose with its overlap, residual and information."""
        return self.register_seeds(target, source, [seed])[0]

    def register_seeds(self, target: np.ndarray, source: np.ndarray, seeds: list[np.ndarray]) -> list[RegistrationResult]:
        """``register`` from each seed, the ICP stages run for all seeds at once: seeds that a stage
        brings within ``merge_translation_m`` and ``merge_rotation_deg`` of an earlier one go on
        as that one (they would end where it ends), so one result per distinct end."""
        p = self.params
        target = np.asarray(target, np.float64)
        source = np.asarray(source, np.float64)
        poses = [orthonormalize(seed) for seed in seeds]
        for voxel, kernel in p.stages_m:
            poses = self._distinct(self._align_all(target, source, poses, voxel, kernel))
        planes = self.plane_target(target)  # one for every seed
        src = voxel_down_sample(source, p.voxel_size * 0.5)
        return [self._refine(planes, src, T) for T in poses]

    def plane_target(self, target: np.ndarray) -> PlaneTarget:
        return PlaneTarget(voxel_down_sample(np.asarray(target, np.float64), self.params.voxel_size * 0.5),
                           self.params)

    def _distinct(self, poses: list[np.ndarray]) -> list[np.ndarray]:
        p = self.params
        kept: list[np.ndarray] = []
        for T in poses:
            if all(_apart(pose_error(T, other), p.merge_translation_m, p.merge_rotation_deg) for other in kept):
                kept.append(T)
        return kept

    def _refine(self, planes: PlaneTarget, src: np.ndarray, T: np.ndarray) -> RegistrationResult:
        """Point-to-plane refinement from the ICP's pose, with the fit's quality and information."""
        p = self.params
        T = planes.refine(src, T, p.plane_stages_m)
        again = planes.refine(src, T, p.plane_stages_m[-1:])
        shift = pose_error(again, T)
        dist, _ = planes.tree.query(transform_points(T, src), distance_upper_bound=p.inlier_distance_m)
        inlier = np.isfinite(dist)
        n = int(inlier.sum())
        rmse = float(np.sqrt(np.mean(dist[inlier] ** 2))) if n else float("inf")
        info = np.zeros((6, 6))
        mask, idx = planes.matches(src, T, p.plane_stages_m[-1])
        if mask.sum() >= 6:
            info = fit_information(src[mask], planes.normals[idx], T, planes.cloud[idx], p,
                                   planes.weights(planes.residuals(src[mask], T, idx)))
        return RegistrationResult(T, n / max(len(src), 1), n, rmse, shift, info)

    def _align_all(self, target, source, poses, voxel, kernel):
        """One KISS-ICP stage from each pose: the target's voxel map at this stage built once."""
        voxel_map = VoxelHashMap(voxel_size=voxel, max_distance=self.params.max_range, max_points_per_voxel=20)
        voxel_map.update(voxel_down_sample(target, voxel * 0.5), np.eye(4))
        src = voxel_down_sample(source, voxel * 1.5)
        return [orthonormalize(self._icp.align_points_to_map(src, voxel_map, T, 3.0 * kernel, kernel)) for T in poses]


def _apart(error: tuple[float, float], translation_m: float, rotation_deg: float) -> bool:
    return error[0] > translation_m or error[1] > rotation_deg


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


def ambiguity(results: list[RegistrationResult], best: RegistrationResult, params: RegistrationParams) -> str | None:
    """The reason to reject when seeds ended at different poses that fit about as well as the best."""
    for r in results:
        if r is best or r.overlap < params.ambiguity_overlap_ratio * best.overlap:
            continue
        dm, ddeg = pose_error(r.T, best.T)
        if dm > params.ambiguity_translation_m or ddeg > params.ambiguity_rotation_deg:
            return (f"ambiguous registration (seeds converged {dm:.2f} m, {ddeg:.2f} deg apart "
                    f"with overlaps {r.overlap:.2f} and {best.overlap:.2f})")
    return None


def scan_constraint(i: int, j: int, scan_i: np.ndarray, scan_j: np.ndarray, seed_T_i_j: np.ndarray,
                    registration: ScanRegistration, *, seed_is_visual: bool, inliers: int = 0,
                    score: float = 0.0, direction: np.ndarray | None = None) -> LoopConstraint | Rejection:
    """Register keyframe j's scan onto keyframe i's and return the constraint T_i_j or a rejection.

    ``seed_T_i_j`` is the initial guess (rotation from the images when ``seed_is_visual``, which
    also enables the camera/LiDAR rotation agreement check). ``direction`` is the unit translation
    direction from the images (sensor frame): ICP then also starts at each of the
    ``direction_seeds_m`` along it, the registration with the largest overlap is kept, the
    others must agree with it when they fit about as well, and its translation must agree with
    the direction.
    """
    p = registration.params
    seeds = [seed_T_i_j]
    if direction is not None:
        seeds = []
        for dist in p.direction_seeds_m:
            seed = seed_T_i_j.copy()
            seed[:3, 3] = dist * direction
            seeds.append(seed)
    results = registration.register_seeds(scan_i, scan_j, seeds)
    result = max(results, key=lambda r: r.overlap)
    reason = ambiguity(results, result, p) or verify_registration(
        result, seed_T_i_j[:3, :3] if seed_is_visual else None, p, direction)
    details = {"overlap": round(result.overlap, 3), "inlier_points": result.inliers,
               "rmse_m": round(result.rmse_m, 3) if np.isfinite(result.rmse_m) else None}
    if reason:
        return Rejection(i, j, reason, details)
    return LoopConstraint(i, j, result.T, result.information, inliers, score, result.overlap, result.rmse_m)
