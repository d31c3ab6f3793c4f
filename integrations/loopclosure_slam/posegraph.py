"""The GTSAM pose graph: odometry and loop BetweenFactorPose3 factors, iSAM2 online, batch on request.

Keys are ``X(k)`` for keyframe k. Odometry factors carry a Gaussian noise that grows with the
motion KISS-ICP measured between the keyframes; loop factors carry the registration's
information wrapped in a robust kernel for iSAM2. The batch solve is the default back end
(``pcm``: consistent loops, then truncated least squares; see ``backend``), Levenberg-Marquardt
with the kernels (``lm``) or GNC (``gnc``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

from .constraints import LoopConstraint
from .geometry import orthonormalize

# Odometry noise: KISS-ICP drift is about 0.5-1 % of distance travelled on KITTI; these are
# per-metre standard deviations plus a floor so a stationary step is not infinitely certain.
ODOMETRY_SIGMA_TRANSLATION_PER_M = 0.02
ODOMETRY_SIGMA_ROTATION_PER_M_RAD = np.radians(0.2)
ODOMETRY_SIGMA_ROTATION_PER_RAD = 0.02  # turning is where scan matching drifts most in yaw
ODOMETRY_SIGMA_FLOOR_TRANSLATION_M = 0.01
ODOMETRY_SIGMA_FLOOR_ROTATION_RAD = np.radians(0.05)
# The first keyframe fixes the gauge.
PRIOR_NOISE = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)

KERNELS = ("none", "huber", "cauchy", "dcs", "geman_mcclure", "tukey", "gnc")
BATCH_METHODS = ("pcm", "lm", "gnc")
DEFAULT_BATCH = "pcm"
# GNC re-solves every graduation step from its initial values, and begins nearly convex when any
# residual there is large: dozens of steps. Started from the Cauchy solution each step is near its
# answer, so a few LM iterations per step do.
GNC_STEP_MAX_ITERATIONS = 10
# Kernel parameters on whitened (Mahalanobis) residuals; the usual textbook values.
DEFAULT_KERNEL_PARAM = {"huber": 1.345, "cauchy": 1.0, "dcs": 1.0, "geman_mcclure": 1.0, "tukey": 4.685}


@dataclass(frozen=True)
class RobustKernel:
    """How loop factors resist outliers: an M-estimator (iSAM2 and batch) or ``gnc`` (batch only,
    Graduated Non-Convexity with truncated least squares; iSAM2 then uses Cauchy meanwhile)."""

    name: str = "cauchy"
    param: float | None = None

    def __post_init__(self) -> None:
        if self.name not in KERNELS:
            raise ValueError(f"unknown robust kernel {self.name!r} (known: {', '.join(KERNELS)})")

    @property
    def value(self) -> float:
        return self.param if self.param is not None else DEFAULT_KERNEL_PARAM.get(self.name, 1.0)


def m_estimator(name: str, param: float):
    est = gtsam.noiseModel.mEstimator
    return {"huber": est.Huber, "cauchy": est.Cauchy, "dcs": est.DCS, "geman_mcclure": est.GemanMcClure,
            "tukey": est.Tukey}[name].Create(param)


def robust_noise(base: gtsam.noiseModel.Base, kernel: RobustKernel) -> gtsam.noiseModel.Base:
    """``base`` wrapped in the kernel's M-estimator (unchanged for ``none``; Cauchy stands in for GNC)."""
    if kernel.name == "none":
        return base
    name = "cauchy" if kernel.name == "gnc" else kernel.name
    param = DEFAULT_KERNEL_PARAM["cauchy"] if kernel.name == "gnc" else kernel.value
    return gtsam.noiseModel.Robust.Create(m_estimator(name, param), base)


def odometry_noise(T_i_j: np.ndarray) -> gtsam.noiseModel.Base:
    """Diagonal Gaussian for an odometry step, growing with its length and turn (rotation first)."""
    dist = float(np.linalg.norm(T_i_j[:3, 3]))
    turn = float(np.linalg.norm(gtsam.Rot3.Logmap(gtsam.Rot3(T_i_j[:3, :3]))))
    sigma_r = max(ODOMETRY_SIGMA_FLOOR_ROTATION_RAD,
                  ODOMETRY_SIGMA_ROTATION_PER_M_RAD * dist + ODOMETRY_SIGMA_ROTATION_PER_RAD * turn)
    sigma_t = max(ODOMETRY_SIGMA_FLOOR_TRANSLATION_M, ODOMETRY_SIGMA_TRANSLATION_PER_M * dist)
    return gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma_r] * 3 + [sigma_t] * 3))


def pose3(T: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(orthonormalize(T))


class PoseGraph:
    """An incrementally built pose graph solved online by iSAM2.

    ``add_keyframe`` and ``add_loop`` stage new factors and values; ``update`` hands iSAM2 only
    what was staged since the last update. ``optimize_batch`` re-solves everything with
    Levenberg-Marquardt (or GNC) from the current estimate.
    """

    def __init__(self, kernel: RobustKernel | None = None, relinearize_threshold: float = 0.01) -> None:
        self.kernel = kernel or RobustKernel()
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        self.isam = gtsam.ISAM2(params)
        self.graph = gtsam.NonlinearFactorGraph()  # every factor, as given to iSAM2
        self.loop_factor_indices: list[int] = []
        self.odometry: list[np.ndarray] = []  # odometry pose per keyframe (the initial guess)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._loops: list[LoopConstraint] = []
        self.update_seconds: list[tuple[int, float]] = []  # (keyframes in the graph, iSAM2 update time)
        self.last_backend = None  # the BackendResult of the last ``pcm`` batch solve

    def __len__(self) -> int:
        return len(self.odometry)

    # --- building -------------------------------------------------------------------------

    def add_keyframe(self, odometry_pose: np.ndarray) -> int:
        """Add the next keyframe with its odometry pose; returns its id k (key X(k))."""
        k = len(self.odometry)
        if k == 0:
            self._stage(gtsam.PriorFactorPose3(X(0), pose3(odometry_pose), PRIOR_NOISE))
            initial = pose3(odometry_pose)
        else:
            prev = self.odometry[-1]
            T_prev_k = np.linalg.inv(prev) @ odometry_pose
            self._stage(gtsam.BetweenFactorPose3(X(k - 1), X(k), pose3(T_prev_k), odometry_noise(T_prev_k)))
            # chain the new odometry step onto the current estimate of the previous keyframe
            initial = self.pose(k - 1).compose(pose3(T_prev_k))
        self._new_values.insert(X(k), initial)
        self.odometry.append(np.asarray(odometry_pose, dtype=np.float64))
        return k

    def add_loop(self, constraint: LoopConstraint) -> None:
        """Stage a loop factor between X(i) and X(j) with the constraint's information, robustified."""
        for k in (constraint.i, constraint.j):
            if not 0 <= k < len(self.odometry):
                raise ValueError(f"loop {constraint.i}-{constraint.j} names keyframe {k}, not in the graph")
        base = gtsam.noiseModel.Gaussian.Information(constraint.information)
        factor = gtsam.BetweenFactorPose3(X(constraint.i), X(constraint.j), pose3(constraint.T_i_j),
                                          robust_noise(base, self.kernel))
        self.loop_factor_indices.append(self.graph.size())
        self._stage(factor)
        self._loops.append(constraint)

    def _stage(self, factor) -> None:
        self.graph.add(factor)
        self._new_factors.add(factor)

    # --- solving --------------------------------------------------------------------------

    @property
    def pending(self) -> bool:
        return self._new_factors.size() > 0 or self._new_values.size() > 0

    def update(self, extra_iterations: int = 0) -> float:
        """One iSAM2 update with only the staged factors and values; returns its wall time (s)."""
        t0 = time.perf_counter()
        self.isam.update(self._new_factors, self._new_values)
        for _ in range(extra_iterations):  # a loop moves many poses: let relinearisation settle
            self.isam.update()
        elapsed = time.perf_counter() - t0
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self.update_seconds.append((len(self), elapsed))
        return elapsed

    def pose(self, k: int) -> gtsam.Pose3:
        """Current estimate of keyframe k (staged keyframes: their initial guess)."""
        if self._new_values.exists(X(k)):
            return self._new_values.atPose3(X(k))
        return self.isam.calculateEstimatePose3(X(k))

    def estimate(self) -> gtsam.Values:
        values = self.isam.calculateEstimate()
        values.insert(self._new_values)
        return values

    def optimize_batch(self, method: str = DEFAULT_BATCH, max_iterations: int = 100) -> gtsam.Values:
        """Batch re-solve from the current estimate: ``pcm`` (the default back end: consistent loops,
        then truncated least squares), ``lm`` (with the loop kernels) or ``gnc``."""
        if method not in BATCH_METHODS:
            raise ValueError(f"unknown batch method {method!r} (known: {', '.join(BATCH_METHODS)})")
        initial = self.estimate()
        if method == "pcm":
            from .backend import BackendParams, solve_pcm  # the back end builds on this module

            odometry = [self.graph.at(i) for i in self.odometry_factor_indices()[1:]]  # [0] is the prior
            self.last_backend = solve_pcm([self.graph.at(0)], odometry, self._gaussian_loops(), initial,
                                          [X(k) for k in range(len(self))],
                                          BackendParams(max_iterations=max_iterations))
            return self.last_backend.values
        if method == "gnc" or self.kernel.name == "gnc":
            return gnc_optimize(self.gaussian_graph(), initial, known_inliers=self.odometry_factor_indices(),
                                max_iterations=max_iterations)
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(max_iterations)
        return gtsam.LevenbergMarquardtOptimizer(self.graph, initial, params).optimize()

    def odometry_factor_indices(self) -> list[int]:
        loops = set(self.loop_factor_indices)
        return [i for i in range(self.graph.size()) if i not in loops]

    def gaussian_graph(self) -> gtsam.NonlinearFactorGraph:
        """The graph with plain Gaussian loop factors (GNC brings its own robustness)."""
        graph = gtsam.NonlinearFactorGraph()
        loops = iter(self._gaussian_loops())
        loop_set = set(self.loop_factor_indices)
        for idx in range(self.graph.size()):
            graph.add(next(loops) if idx in loop_set else self.graph.at(idx))
        return graph

    def _gaussian_loops(self) -> list:
        return [gtsam.BetweenFactorPose3(X(c.i), X(c.j), pose3(c.T_i_j),
                                         gtsam.noiseModel.Gaussian.Information(c.information)) for c in self._loops]

    def trajectory(self, values: gtsam.Values | None = None) -> np.ndarray:
        """K x 4 x 4 poses of the keyframes from ``values`` (default: the iSAM2 estimate)."""
        values = values if values is not None else self.estimate()
        return np.stack([values.atPose3(X(k)).matrix() for k in range(len(self))]) if len(self) else np.zeros((0, 4, 4))

    def write_g2o(self, path, values: gtsam.Values | None = None) -> None:
        """The graph and an estimate in g2o format (gtsam.writeG2o; robust kernels are not stored)."""
        gtsam.writeG2o(self.gaussian_graph(), values if values is not None else self.estimate(), str(path))


def gnc_optimize(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, known_inliers: list[int],
                 max_iterations: int = 100) -> gtsam.Values:
    """Graduated Non-Convexity (truncated least squares) over LM; ``known_inliers`` are never rejected.

    GNC starts from the Cauchy solution of the same graph (LM, at most ``max_iterations``), and
    each graduation step runs at most GNC_STEP_MAX_ITERATIONS LM iterations from there."""
    cauchy = RobustKernel("cauchy")
    robust = gtsam.NonlinearFactorGraph()
    inliers = set(known_inliers)
    for idx in range(graph.size()):
        f = graph.at(idx)
        robust.add(f if idx in inliers else type(f)(*f.keys(), f.measured(), robust_noise(f.noiseModel(), cauchy)))
    lm_params = gtsam.LevenbergMarquardtParams()
    lm_params.setMaxIterations(max_iterations)
    start = gtsam.LevenbergMarquardtOptimizer(robust, initial, lm_params).optimize()
    params = gtsam.GncLMParams()
    params.setLossType(gtsam.GncLossType.TLS)
    params.setKnownInliers(known_inliers)
    params.baseOptimizerParams.setMaxIterations(min(max_iterations, GNC_STEP_MAX_ITERATIONS))
    return gtsam.GncLMOptimizer(graph, start, params).optimize()
