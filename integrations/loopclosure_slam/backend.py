"""The default pose-graph back end (``pcm``): consistent loops first, then truncated least squares.

1. PCM (``pcm.consistent_loops``) keeps the largest set of mutually consistent loops.
2. Robust starts: Levenberg-Marquardt over odometry and the kept loops, once per M-estimator of
   ``START_KERNELS``, from the initial estimate. The start with the lowest truncated least squares
   (TLS) cost of the whole problem is kept. Both are needed: Cauchy follows the true loops out of a
   large initial drift where DCS switches them off (Vertigo's ring), DCS resists the false loops
   that PCM lets through and that still drag Cauchy away (manhattan).
3. TLS refinement over all loops: the loops whose chi-square at the current estimate lies within
   the inlier threshold are solved as plain Gaussians, again until that set no longer changes.
   This is the fixed point GNC's truncated least squares ends in, reached from a start that is
   already near it, so it costs a few LM solves; a loop PCM refused comes back when it fits (the
   clique heuristic misses a few true loops) and a false loop PCM let through drops out.
4. Support: a loop is kept only where each of its two ends lies within ``support_radius``
   keyframes of an end of another kept loop; one that is alone at an end is refused and step 3
   runs again without it. Nothing else measures the stretch of trajectory around that end
   against the map, so a false loop there bends it at almost no cost (Vertigo's ringCity at 50 %
   false loops: one false loop to a stretch no true loop reaches raises the odometry's chi-square
   by 4, less than the 11.3 at which TLS truncates it, and triples the ATE). A true revisit is
   seen on consecutive keyframes, so its loops support each other.

The TLS cost, the inlier threshold and GNC's default agree: a loop is an inlier when its
chi-square is below the quantile at ``INLIER_PROBABILITY`` for its dimension.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Sequence

import gtsam
import numpy as np
from scipy.stats import chi2

from . import batched_se as se
from .pcm import PcmParams, consistent_loops, odometry_chain
from .posegraph import RobustKernel, robust_noise

# gtsam's GNC uses the same probability for its inlier threshold.
INLIER_PROBABILITY = 0.99
START_KERNELS = ("cauchy", "dcs")
# The inlier set of the TLS refinement settles in one or two rounds on every Vertigo graph;
# the bound only stops a set that oscillates.
MAX_REFINEMENTS = 10
# Keyframes between a loop's end and another loop's end that still support it. On the Vertigo
# graphs every true loop has another loop's end within 5 poses of both its ends (within 3: all but
# 2 of manhattan's 2,099).
SUPPORT_RADIUS = 5
LM_MAX_ITERATIONS = 100


@dataclass(frozen=True)
class BackendParams:
    pcm: PcmParams = field(default_factory=PcmParams)
    inlier_probability: float = INLIER_PROBABILITY
    start_kernels: tuple[str, ...] = START_KERNELS
    max_refinements: int = MAX_REFINEMENTS
    max_iterations: int = LM_MAX_ITERATIONS
    support_radius: int | None = SUPPORT_RADIUS  # None: no support test

    def __post_init__(self) -> None:
        if not 0.0 < self.inlier_probability < 1.0:
            raise ValueError(f"inlier_probability must lie strictly between 0 and 1, not {self.inlier_probability}")
        if not self.start_kernels:
            raise ValueError("start_kernels must name at least one robust kernel")
        for name in self.start_kernels:
            RobustKernel(name)  # raises on an unknown name
        if self.max_refinements < 1 or self.max_iterations < 1:
            raise ValueError("max_refinements and max_iterations must be at least 1")
        if self.support_radius is not None and self.support_radius < 0:
            raise ValueError(f"support_radius must be at least 0 or None, not {self.support_radius}")


@dataclass
class BackendResult:
    values: gtsam.Values
    pcm_kept: np.ndarray  # positions (in ``loops``) of the loops PCM kept
    inliers: np.ndarray  # positions of the loops in the final solve
    unsupported: np.ndarray  # positions of the loops refused for want of support (step 4)
    start_kernel: str  # the robust start the refinement began from ("" without loops)
    seconds: dict[str, float] = field(default_factory=dict)  # per stage


def solve_pcm(anchors: Sequence, odometry: Sequence, loops: Sequence, initial: gtsam.Values,
              keys: Sequence[int], params: BackendParams | None = None) -> BackendResult:
    """PCM, robust starts and TLS refinement.

    ``anchors``: factors always kept (the prior); ``odometry``: one BetweenFactorPose2/Pose3 per
    step of the chain ``keys`` (factor k joins keys[k] and keys[k + 1], in either direction);
    ``loops``: BetweenFactors with Gaussian noise between any two of ``keys``."""
    params = params or BackendParams()
    keys = [int(k) for k in keys]
    loops = [gaussian_factor(f) for f in loops]
    if len(odometry) != len(keys) - 1:
        raise ValueError(f"{len(keys)} keyframes need {len(keys) - 1} odometry factors, not {len(odometry)}")
    fixed = gtsam.NonlinearFactorGraph()
    for f in list(anchors) + list(odometry):
        fixed.add(f)
    seconds: dict[str, float] = {}
    if not loops:
        values = _lm(fixed, initial, params.max_iterations)
        none = np.zeros(0, dtype=np.int64)
        return BackendResult(values, none, none, none, "", seconds)
    t0 = time.perf_counter()
    chain = odometry_chain(*_odometry_arrays(odometry, keys))
    position = {k: n for n, k in enumerate(keys)}
    i, j, measured, covariances = _loop_arrays(loops, position)
    kept = consistent_loops(chain, i, j, measured, covariances, params.pcm).kept
    seconds["pcm"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    thresholds = np.array([chi2.ppf(params.inlier_probability, f.dim()) for f in loops])
    starts = {}
    for name in params.start_kernels:
        graph = fixed.clone()
        kernel = RobustKernel(name)
        for n in kept:
            f = loops[n]
            graph.add(type(f)(*f.keys(), f.measured(), robust_noise(f.noiseModel(), kernel)))
        values = _lm(graph, initial, params.max_iterations)
        starts[name] = (tls_cost(fixed, loops, values, thresholds), values)
    start_kernel = min(starts, key=lambda name: starts[name][0])
    values = starts[start_kernel][1]
    seconds["robust_start"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    refused = np.zeros(len(loops), dtype=bool)
    inliers = _chi2(loops, values) <= thresholds
    for _ in range(params.max_refinements):
        values, inliers = _refine(fixed, loops, values, inliers, refused, thresholds, params)
        alone = np.zeros(len(loops), dtype=bool) if params.support_radius is None else \
            inliers & ~supported(i, j, inliers, params.support_radius)
        if not alone.any():
            break
        refused |= alone
        inliers &= ~refused
    else:  # the bound was reached with loops just refused: the solution without them
        values, inliers = _refine(fixed, loops, values, inliers, refused, thresholds, params)
    seconds["tls_refinement"] = time.perf_counter() - t0
    return BackendResult(values, kept, np.flatnonzero(inliers), np.flatnonzero(refused), start_kernel, seconds)


def _refine(fixed: gtsam.NonlinearFactorGraph, loops: Sequence, values: gtsam.Values, inliers: np.ndarray,
            refused: np.ndarray, thresholds: np.ndarray, params: BackendParams) -> tuple[gtsam.Values, np.ndarray]:
    """Step 3: solve with the inlier loops as Gaussians until the inlier set settles."""
    for _ in range(params.max_refinements):
        graph = fixed.clone()
        for n in np.flatnonzero(inliers):
            graph.add(loops[n])
        values = _lm(graph, values, params.max_iterations)
        now = (_chi2(loops, values) <= thresholds) & ~refused
        if np.array_equal(now, inliers):
            break
        inliers = now
    return values, inliers


def supported(i: np.ndarray, j: np.ndarray, kept: np.ndarray, radius: int) -> np.ndarray:
    """Per loop i->j (keyframe positions), whether each of its ends lies within ``radius`` of an end
    of another loop among ``kept``."""
    ends = np.sort(np.concatenate([i[kept], j[kept]]))
    # a kept loop's own ends are in its windows too: the end itself, and the other one if it is near
    own = np.where(kept, 1 + (np.abs(i - j) <= radius), 0)

    def near(x: np.ndarray) -> np.ndarray:
        return np.searchsorted(ends, x + radius, "right") - np.searchsorted(ends, x - radius, "left") - own > 0

    return near(i) & near(j)


def tls_cost(fixed: gtsam.NonlinearFactorGraph, loops: Sequence, values: gtsam.Values,
             thresholds: np.ndarray) -> float:
    """Chi-square of the always-kept factors plus each loop's, truncated at its threshold."""
    return 2.0 * fixed.error(values) + float(np.minimum(_chi2(loops, values), thresholds).sum())


def _chi2(loops: Sequence, values: gtsam.Values) -> np.ndarray:
    return np.array([2.0 * f.error(values) for f in loops])


def _lm(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, max_iterations: int) -> gtsam.Values:
    lm_params = gtsam.LevenbergMarquardtParams()
    lm_params.setMaxIterations(max_iterations)
    return gtsam.LevenbergMarquardtOptimizer(graph, initial, lm_params).optimize()


def gaussian_covariance(factor: gtsam.NoiseModelFactor) -> np.ndarray:
    """The covariance of a factor's noise model (a robust model's underlying Gaussian)."""
    noise = factor.noiseModel()
    if isinstance(noise, gtsam.noiseModel.Robust):
        noise = noise.noise()
    if not isinstance(noise, gtsam.noiseModel.Gaussian):
        raise ValueError(f"factor on keys {list(factor.keys())} has no Gaussian noise model")
    return np.asarray(noise.covariance(), dtype=np.float64)


def gaussian_factor(factor: gtsam.NoiseModelFactor) -> gtsam.NoiseModelFactor:
    """The factor itself, or a copy with the Gaussian under its robust noise model."""
    noise = factor.noiseModel()
    if isinstance(noise, gtsam.noiseModel.Robust):
        return type(factor)(*factor.keys(), factor.measured(), noise.noise())
    return factor


def _odometry_arrays(odometry: Sequence, keys: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """Steps T_{k,k+1} and their covariances (noise in frame k+1), each factor turned to the chain."""
    steps, covariances = [], []
    for k, f in enumerate(odometry):
        a, b = f.keys()
        T, cov = f.measured().matrix(), gaussian_covariance(f)
        if (a, b) == (keys[k + 1], keys[k]):
            # the factor measures k+1 -> k: invert it (its noise moves by Ad(T), as for a reversed loop)
            cov = se.transport(se.adjoint(T), cov)
            T = se.inverse(T)
        elif (a, b) != (keys[k], keys[k + 1]):
            raise ValueError(f"odometry factor {k} joins keys {a}, {b}, not keyframes {k} and {k + 1} of the chain")
        steps.append(T)
        covariances.append(cov)
    return np.array(steps), np.array(covariances)


def _loop_arrays(loops: Sequence, position: dict[int, int]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    i, j, measured, covariances = [], [], [], []
    for f in loops:
        a, b = f.keys()
        if a not in position or b not in position:
            raise ValueError(f"loop factor on keys {a}, {b} names a key outside the odometry chain")
        i.append(position[a])
        j.append(position[b])
        measured.append(f.measured().matrix())
        covariances.append(gaussian_covariance(f))
    return np.array(i), np.array(j), np.array(measured), np.array(covariances)
