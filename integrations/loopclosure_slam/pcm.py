"""Pairwise consistency maximisation (PCM): the largest set of loop measurements that agree.

J. G. Mangelson, D. Dominic, R. M. Eustice, R. Vasudevan, "Pairwise Consistent Measurement Set
Maximization for Robust Multi-robot Map Merging", ICRA 2018, as Kimera-RPGO applies it to the
loops of one trajectory. Two loops are consistent when the cycle they close with the odometry,
odometry(a->c) * loop(c->d) * odometry(d->b) * loop(a->b)^-1, is the identity within its
covariance (a chi-square test of its Mahalanobis length); the kept set is a maximum clique of
that consistency graph (a fast heuristic, ``clique.max_clique``).

How the cycle is evaluated, for thousands of loops at once: every pose is put in one frame, the
dead-reckoning one (odometry steps chained from the first keyframe, poses P_k). A loop a->b with
measurement Z then has one discrepancy with odometry, F = P_a Z P_b^-1: the drift correction it
asks for, the identity for a correct loop on drift-free odometry. The cycle of loops p and q is
conjugate to F_p^-1 F_q, so it is the identity exactly when the two ask for the same correction;
its Mahalanobis length is that of F_p^-1 F_q under the covariance, in the same frame, of

* the odometry between the two loops' starts and between their ends (the steps the cycle
  traverses once). Odometry noise is a random walk in the dead-reckoning frame: step k's noise
  Sigma_k (gtsam's, in frame k) enters as Ad(P_k) Sigma_k Ad(P_k)^T, so the covariance of the
  steps between keyframes i < j is C_j - C_i with the prefix sums C. This is the first-order
  propagation (linearised at the dead-reckoning poses), exact for independent steps up to
  second-order terms, and O(1) per pair, which is what lets millions of pairs be tested.
  The steps between the starts reach the cycle through the drift accumulated over the part the
  loops share, so they are transported by Ad(F^-1) of the shorter loop (exact for nested loops);
* each loop's own noise, moved to the frame by Ad(P_b).

A single loop can also be tested against odometry alone (F = identity under C_b - C_a plus its
noise); drift makes that test weak for long loops but it still rejects a false loop between
nearby keyframes, which the pairwise test handles less well.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from . import batched_se as se
from .clique import DEFAULT_MAX_STARTS, max_clique

# A loop pair is inconsistent when its cycle's Mahalanobis length exceeds the chi-square quantile
# at this probability: with thousands of correct loops there are millions of correct pairs, and
# each one wrongly refused removes an edge from the clique the correct loops should form, so the
# gate is wide; a false loop misses its correct counterparts by many sigmas and stays outside.
PAIR_PROBABILITY = 1.0 - 1e-6
# The single-loop test against odometry: the same width.
ODOMETRY_PROBABILITY = 1.0 - 1e-6
# Covariance entries evaluated per numpy block: 64 MB per array whatever the dimension.
FLOATS_PER_BLOCK = 1 << 23


@dataclass(frozen=True)
class PcmParams:
    pair_probability: float = PAIR_PROBABILITY
    odometry_check: bool = True
    odometry_probability: float = ODOMETRY_PROBABILITY
    max_clique_starts: int = DEFAULT_MAX_STARTS

    def __post_init__(self) -> None:
        for name in ("pair_probability", "odometry_probability"):
            p = getattr(self, name)
            if not 0.0 < p < 1.0:
                raise ValueError(f"{name} must lie strictly between 0 and 1, not {p}")


@dataclass(frozen=True)
class OdometryChain:
    """Dead-reckoning poses P_k (K x n x n) and the prefix sums C_k (K x m x m) of the odometry
    steps' covariances in their frame (C_0 = 0)."""

    poses: np.ndarray
    cumulative_covariance: np.ndarray


@dataclass
class PcmResult:
    kept: np.ndarray  # indices of the loops in the consistent set, ascending
    odometry_consistent: np.ndarray  # bool per loop: passed the single-loop test (all True if off)
    consistency: np.ndarray = field(repr=False)  # n x n bool: the pairwise consistency graph


def odometry_chain(steps: np.ndarray, covariances: np.ndarray) -> OdometryChain:
    """Chain the odometry steps T_{k-1,k} (K-1 x n x n, 3x3 or 4x4) with their covariances
    (K-1 x m x m, gtsam's tangent order, noise in frame k: T_{k-1}^-1 T_k = Z exp(noise))."""
    steps = np.asarray(steps, dtype=np.float64)
    covariances = np.asarray(covariances, dtype=np.float64)
    m = se.tangent_dim(steps) if steps.ndim == 3 and len(steps) else None
    if m is None or covariances.shape != (len(steps), m, m):
        raise ValueError(f"odometry needs K-1 steps (3x3 or 4x4) and as many covariances; got "
                         f"{steps.shape} and {covariances.shape}")
    poses = np.empty((len(steps) + 1,) + steps.shape[1:])
    poses[0] = np.eye(steps.shape[-1])
    for k, step in enumerate(steps, start=1):
        poses[k] = poses[k - 1] @ step
    increments = se.transport(se.adjoint(poses[1:]), covariances)
    cumulative = np.concatenate([np.zeros((1, m, m)), np.cumsum(increments, axis=0)])
    return OdometryChain(poses, cumulative)


def consistent_loops(chain: OdometryChain, i: np.ndarray, j: np.ndarray, measured: np.ndarray,
                     covariances: np.ndarray, params: PcmParams | None = None) -> PcmResult:
    """The largest mutually consistent set of loops i->j (``measured``: T_i^-1 T_j, with its
    covariance in gtsam's order and frame) given the odometry ``chain``."""
    params = params or PcmParams()
    i, j = np.asarray(i, dtype=np.int64), np.asarray(j, dtype=np.int64)
    measured = np.asarray(measured, dtype=np.float64)
    covariances = np.asarray(covariances, dtype=np.float64)
    n_loops, K = len(i), len(chain.poses)
    m = chain.cumulative_covariance.shape[-1]
    if not (len(j) == len(measured) == len(covariances) == n_loops):
        raise ValueError("loops need as many i, j, measurements and covariances")
    if n_loops == 0:
        return PcmResult(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool), np.zeros((0, 0), dtype=bool))
    if measured.shape[1:] != chain.poses.shape[1:] or covariances.shape[1:] != (m, m):
        raise ValueError(f"loop measurements {measured.shape[1:]} and covariances {covariances.shape[1:]} "
                         f"do not match the odometry's poses {chain.poses.shape[1:]}")
    if np.any((i < 0) | (i >= K) | (j < 0) | (j >= K) | (i == j)):
        raise ValueError(f"loops must join two different keyframes among the odometry's {K}")
    loops = _oriented(chain, i, j, measured, covariances)
    if params.odometry_check:
        odometry_ok = _odometry_consistent(chain, loops, chi2.ppf(params.odometry_probability, m))
    else:
        odometry_ok = np.ones(n_loops, dtype=bool)
    consistency = _pairwise_consistency(chain, loops, chi2.ppf(params.pair_probability, m))
    consistency &= odometry_ok[:, None] & odometry_ok[None, :]
    candidates = np.flatnonzero(odometry_ok)
    clique = max_clique(consistency[np.ix_(candidates, candidates)], params.max_clique_starts)
    return PcmResult(np.sort(candidates[clique]), odometry_ok, consistency)


@dataclass(frozen=True)
class _Loops:
    """Loops oriented start < end, in the dead-reckoning frame."""

    start: np.ndarray
    end: np.ndarray
    discrepancy: np.ndarray  # F = P_start Z P_end^-1
    noise: np.ndarray  # the loop's covariance moved to the frame: Ad(P_end) Sigma Ad(P_end)^T


def _oriented(chain: OdometryChain, i: np.ndarray, j: np.ndarray, measured: np.ndarray,
              covariances: np.ndarray) -> _Loops:
    backwards = i > j
    start, end = np.where(backwards, j, i), np.where(backwards, i, j)
    Z = measured.copy()
    cov = covariances.copy()
    if backwards.any():
        # (Z exp(eta))^-1 = Z^-1 exp(-Ad(Z) eta): the reversed loop's noise is Ad(Z) Sigma Ad(Z)^T
        cov[backwards] = se.transport(se.adjoint(Z[backwards]), cov[backwards])
        Z[backwards] = se.inverse(Z[backwards])
    P = chain.poses
    discrepancy = P[start] @ Z @ se.inverse(P[end])
    noise = se.transport(se.adjoint(P[end]), cov)
    return _Loops(start, end, discrepancy, noise)


def _odometry_consistent(chain: OdometryChain, loops: _Loops, gate: float) -> np.ndarray:
    C = chain.cumulative_covariance
    cov = C[loops.end] - C[loops.start] + loops.noise
    return mahalanobis_sq(cov, se.small_error(loops.discrepancy)) <= gate


def _pairwise_consistency(chain: OdometryChain, loops: _Loops, gate: float) -> np.ndarray:
    """n x n bool: loop pairs whose cycle passes the chi-square ``gate`` (diagonal True).

    Loops are visited shortest first, so in a pair (p, q) with p before q, p is the shorter loop
    whose Ad(F_p^-1) moves the covariance of the steps between the starts; per row p its
    transported prefix sums Ad(F_p^-1) C_k Ad(F_p^-1)^T are computed once, and each pair then
    costs a few gathers."""
    n = len(loops.start)
    C = chain.cumulative_covariance
    order = np.argsort(loops.end - loops.start, kind="stable")
    start, end = loops.start[order], loops.end[order]
    F, noise = loops.discrepancy[order], loops.noise[order]
    F_inv = se.inverse(F)
    A = se.adjoint(F_inv)
    sorted_consistency = np.zeros((n, n), dtype=bool)
    m = C.shape[-1]
    rows_per_block = max(1, min(n, FLOATS_PER_BLOCK // (m * m * max(n, len(C)))))
    for r0 in range(0, n, rows_per_block):
        rows = np.arange(r0, min(n, r0 + rows_per_block))
        cols = np.arange(r0, n)
        # Ad(F_p^-1) C_k Ad(F_p^-1)^T for every row p of the block and every keyframe k
        H = se.transport(A[rows][:, None], C[None])  # rows x K x m x m
        a_lo = np.minimum(start[rows][:, None], start[cols][None])
        a_hi = np.maximum(start[rows][:, None], start[cols][None])
        b_lo = np.minimum(end[rows][:, None], end[cols][None])
        b_hi = np.maximum(end[rows][:, None], end[cols][None])
        r = np.arange(len(rows))[:, None]
        cov = (H[r, a_hi] - H[r, a_lo]) + (C[b_hi] - C[b_lo]) + noise[rows][:, None] + noise[cols][None]
        error = se.relative_small_error(F[rows], F[cols])
        sorted_consistency[rows[:, None], cols[None]] = mahalanobis_sq(cov, error) <= gate
    sorted_consistency |= sorted_consistency.T
    np.fill_diagonal(sorted_consistency, True)
    inverse_order = np.empty(n, dtype=np.int64)
    inverse_order[order] = np.arange(n)
    return sorted_consistency[np.ix_(inverse_order, inverse_order)]


def mahalanobis_sq(cov: np.ndarray, error: np.ndarray) -> np.ndarray:
    """error^T cov^-1 error over stacks (... x m x m, ... x m), by a Cholesky factorisation written
    out element-wise: one vectorised operation per matrix entry instead of a LAPACK call per
    matrix, which is what keeps millions of 3x3 or 6x6 tests within seconds. A covariance that is
    not positive definite gives an infinite distance (the pair is refused)."""
    m = error.shape[-1]
    c = np.ascontiguousarray(np.moveaxis(cov, (-2, -1), (0, 1)))  # m x m x ...
    e = np.ascontiguousarray(np.moveaxis(error, -1, 0))
    L = [[None] * m for _ in range(m)]
    bad = np.zeros(e.shape[1:], dtype=bool)
    for a in range(m):
        for b in range(a + 1):
            s = c[a, b] - sum(L[a][k] * L[b][k] for k in range(b)) if b else c[a, b].copy()
            if a == b:
                bad |= ~(s > 0)
                L[a][a] = np.sqrt(np.where(s > 0, s, 1.0))
            else:
                L[a][b] = s / L[b][b]
    total = np.zeros(e.shape[1:])
    y = [None] * m
    for a in range(m):
        s = e[a] - sum(L[a][k] * y[k] for k in range(a)) if a else e[a]
        y[a] = s / L[a][a]
        total += y[a] ** 2
    total[bad] = np.inf
    return total
