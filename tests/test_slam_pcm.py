"""Pairwise consistency maximisation, its clique heuristic and the default ``pcm`` back end, in 2D and 3D."""

from __future__ import annotations

import itertools

import gtsam
import numpy as np
import pytest

from loopclosure_slam import batched_se as se
from loopclosure_slam.backend import BackendParams, solve_pcm, supported
from loopclosure_slam.clique import is_clique, max_clique
from loopclosure_slam.geometry import ate_rmse
from loopclosure_slam.pcm import PcmParams, consistent_loops, mahalanobis_sq, odometry_chain

# Odometry and loop noise of the synthetic graphs, per step (the samples are drawn from it).
ODOMETRY_SIGMAS_2D = np.array([0.05, 0.05, np.radians(1.0)])  # x, y, theta
LOOP_SIGMAS_2D = np.array([0.1, 0.1, np.radians(2.0)])
ODOMETRY_SIGMAS_3D = np.array([np.radians(0.5)] * 3 + [0.05] * 3)  # rotation first, as gtsam
LOOP_SIGMAS_3D = np.array([np.radians(1.0)] * 3 + [0.1] * 3)


def square_laps(dim: int, rng: np.random.Generator, laps: int = 3, side: int = 8):
    """Ground truth driving ``laps`` times round a square (1 m steps, a 90 degree turn per corner),
    odometry sampled from its noise model, a true loop from each pose of a later lap to the same
    corner of the first, and the noise models of both."""
    Pose, odo_sigmas, loop_sigmas = ((gtsam.Pose2, ODOMETRY_SIGMAS_2D, LOOP_SIGMAS_2D) if dim == 2
                                     else (gtsam.Pose3, ODOMETRY_SIGMAS_3D, LOOP_SIGMAS_3D))

    def step(turn: float):
        if dim == 2:
            return gtsam.Pose2(1.0, 0.0, turn)
        return gtsam.Pose3(gtsam.Rot3.Yaw(turn), np.array([1.0, 0.0, 0.0]))

    truth = [Pose()]
    for k in range(laps * 4 * side):
        truth.append(truth[-1].compose(step(np.pi / 2 if k % side == side - 1 else 0.0)))
    odo_noise = gtsam.noiseModel.Diagonal.Sigmas(odo_sigmas)
    loop_noise = gtsam.noiseModel.Diagonal.Sigmas(loop_sigmas)
    Between = gtsam.BetweenFactorPose2 if dim == 2 else gtsam.BetweenFactorPose3
    odometry = [Between(k, k + 1, truth[k].between(truth[k + 1]).compose(Pose.Expmap(rng.normal(0, odo_sigmas))),
                        odo_noise) for k in range(len(truth) - 1)]
    lap = 4 * side
    loops = [Between(k, k + lap * m,
                     truth[k].between(truth[k + lap * m]).compose(Pose.Expmap(rng.normal(0, loop_sigmas))), loop_noise)
             for m in range(1, laps) for k in range(0, lap, 2)]
    return truth, odometry, loops, loop_noise


def false_loops(dim: int, n: int, count: int, noise, rng: np.random.Generator):
    """Random pairs of poses at least 5 steps apart joined by a short random measurement."""
    out = []
    while len(out) < count:
        a, b = sorted(int(k) for k in rng.choice(n, 2, replace=False))
        if b - a < 5:
            continue
        if dim == 2:
            measured = gtsam.Pose2(*rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi))
            out.append(gtsam.BetweenFactorPose2(a, b, measured, noise))
        else:
            measured = gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 1.0, 3)), rng.uniform(-1, 1, 3))
            out.append(gtsam.BetweenFactorPose3(a, b, measured, noise))
    return out


def chain_and_loops(odometry, loops):
    chain = odometry_chain(np.array([f.measured().matrix() for f in odometry]),
                           np.array([f.noiseModel().covariance() for f in odometry]))
    i = np.array([f.keys()[0] for f in loops])
    j = np.array([f.keys()[1] for f in loops])
    measured = np.array([f.measured().matrix() for f in loops])
    covariances = np.array([f.noiseModel().covariance() for f in loops])
    return chain, i, j, measured, covariances


def dead_reckoning(odometry, dim: int) -> gtsam.Values:
    values = gtsam.Values()
    pose = gtsam.Pose2() if dim == 2 else gtsam.Pose3()
    values.insert(0, pose)
    for k, f in enumerate(odometry, start=1):
        pose = pose.compose(f.measured())
        values.insert(k, pose)
    return values


def prior(dim: int):
    if dim == 2:
        return gtsam.PriorFactorPose2(0, gtsam.Pose2(), gtsam.noiseModel.Isotropic.Sigma(3, 1e-6))
    return gtsam.PriorFactorPose3(0, gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6))


def positions(values: gtsam.Values, n: int, dim: int) -> np.ndarray:
    if dim == 2:
        return np.array([[values.atPose2(k).x(), values.atPose2(k).y()] for k in range(n)])
    return np.array([values.atPose3(k).translation() for k in range(n)])


@pytest.mark.parametrize("dim", [2, 3])
def test_pcm_keeps_the_true_loops_and_rejects_the_false_ones(dim):
    rng = np.random.default_rng(dim)
    truth, odometry, loops, noise = square_laps(dim, rng)
    spoiled = loops + false_loops(dim, len(truth), len(loops) // 2, noise, rng)  # a third of the loops false
    result = consistent_loops(*chain_and_loops(odometry, spoiled))
    kept = set(result.kept.tolist())
    true_kept = sum(k in kept for k in range(len(loops)))
    false_kept = sum(k in kept for k in range(len(loops), len(spoiled)))
    assert true_kept >= len(loops) - 1, (true_kept, len(loops))
    assert false_kept <= 1, false_kept
    assert is_clique(result.consistency, result.kept)
    # the true loops agree with each other: their part of the consistency graph is (nearly) complete
    true_part = result.consistency[: len(loops), : len(loops)]
    assert true_part.mean() > 0.99


@pytest.mark.parametrize("dim", [2, 3])
def test_odometry_check_refuses_a_loop_against_short_precise_odometry(dim):
    """A loop between poses five steps apart that contradicts the odometry between them by metres
    fails the single-loop test; with the test off it is decided by the pairs alone."""
    rng = np.random.default_rng(10 + dim)
    truth, odometry, loops, noise = square_laps(dim, rng)
    Pose = gtsam.Pose2 if dim == 2 else gtsam.Pose3
    Between = gtsam.BetweenFactorPose2 if dim == 2 else gtsam.BetweenFactorPose3
    wrong = truth[3].between(truth[8]).compose(Pose.Expmap(np.r_[3.0, 0, 0] if dim == 2 else np.r_[0, 0, 0, 3.0, 0, 0]))
    result = consistent_loops(*chain_and_loops(odometry, loops + [Between(3, 8, wrong, noise)]))
    assert not result.odometry_consistent[-1]
    assert result.odometry_consistent[:-1].all()
    assert len(loops) not in result.kept


def test_the_odometry_covariance_is_the_first_order_spread_of_the_chained_poses():
    """C_K against the spread of dead-reckoning poses over sampled odometry noise (2D, 12 steps):
    the global-frame error exp(eps) = P_true P^-1 has covariance C_K to first order."""
    rng = np.random.default_rng(0)
    steps = [gtsam.Pose2(1.0, 0.0, 0.3 if k % 4 == 3 else 0.0) for k in range(12)]
    sigmas = np.array([0.02, 0.01, 0.01])
    chain = odometry_chain(np.array([s.matrix() for s in steps]), np.tile(np.diag(sigmas**2), (len(steps), 1, 1)))
    end = chain.poses[-1]
    errors = []
    for _ in range(4000):
        pose = gtsam.Pose2()
        for s in steps:
            pose = pose.compose(s).compose(gtsam.Pose2.Expmap(rng.normal(0, sigmas)))
        E = pose.matrix() @ np.linalg.inv(end)
        errors.append(gtsam.Pose2.Logmap(gtsam.Pose2(np.arctan2(E[1, 0], E[0, 0]), E[:2, 2])))
    sampled = np.cov(np.array(errors).T)
    predicted = chain.cumulative_covariance[-1]
    assert np.allclose(sampled, predicted, rtol=0.15, atol=0.02 * np.abs(predicted).max())


def test_mahalanobis_matches_a_dense_solve():
    rng = np.random.default_rng(0)
    for m in (3, 6):
        M = rng.normal(size=(50, m, m))
        cov = M @ np.swapaxes(M, -1, -2) + 0.1 * np.eye(m)
        e = rng.normal(size=(50, m))
        expected = np.einsum("ni,ni->n", e, np.linalg.solve(cov, e[..., None])[..., 0])
        assert np.allclose(mahalanobis_sq(cov, e), expected)
    assert mahalanobis_sq(-np.eye(3)[None], np.ones((1, 3)))[0] == np.inf  # not positive definite: refused


def test_batched_adjoints_and_inverses_agree_with_gtsam():
    p2, p3 = gtsam.Pose2(0.3, -1.2, 0.7), gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.4, 0.9), np.array([1.0, -2.0, 0.5]))
    for p in (p2, p3):
        assert np.allclose(se.adjoint(p.matrix()[None])[0], p.AdjointMap())
        assert np.allclose(se.inverse(p.matrix()[None])[0], p.inverse().matrix())
    with pytest.raises(ValueError, match="3x3"):
        se.adjoint(np.eye(5)[None])


def test_clique_heuristic_finds_a_planted_clique():
    rng = np.random.default_rng(0)
    n, planted = 60, np.sort(rng.choice(60, 25, replace=False))
    A = rng.random((n, n)) < 0.3
    A = A | A.T
    A[np.ix_(planted, planted)] = True
    found = max_clique(A)
    assert is_clique(A, found)
    assert set(planted.tolist()) <= set(found.tolist())


def test_clique_heuristic_is_maximum_on_small_graphs():
    """Against brute force on small random graphs."""
    rng = np.random.default_rng(1)
    for _ in range(20):
        n = 11
        A = rng.random((n, n)) < 0.5
        A = np.triu(A, 1)
        A = A | A.T
        best = max(size for size in range(1, n + 1) for c in itertools.combinations(range(n), size)
                   if is_clique(A, np.array(c)))
        found = max_clique(A, max_starts=n)
        assert is_clique(A, found) and len(found) >= best - 1
    assert max_clique(np.zeros((0, 0), dtype=bool)).size == 0
    assert max_clique(np.zeros((3, 3), dtype=bool)).size == 1
    with pytest.raises(ValueError, match="square"):
        max_clique(np.zeros((2, 3), dtype=bool))


@pytest.mark.parametrize("dim", [2, 3])
def test_default_back_end_holds_where_least_squares_is_dragged_away(dim):
    rng = np.random.default_rng(20 + dim)
    truth, odometry, loops, noise = square_laps(dim, rng)
    n = len(truth)
    spoiled = loops + false_loops(dim, n, len(loops) // 2, noise, rng)
    initial = dead_reckoning(odometry, dim)
    gt = positions(_values(truth), n, dim)

    def least_squares(loop_factors):
        graph = gtsam.NonlinearFactorGraph()
        for f in [prior(dim)] + odometry + loop_factors:
            graph.add(f)
        return gtsam.LevenbergMarquardtOptimizer(graph, initial).optimize()

    clean = ate_rmse(positions(least_squares(loops), n, dim), gt)
    plain = ate_rmse(positions(least_squares(spoiled), n, dim), gt)
    result = solve_pcm([prior(dim)], odometry, spoiled, initial, list(range(n)))
    robust = ate_rmse(positions(result.values, n, dim), gt)
    assert plain > 3 * clean  # least squares is dragged away by the false loops
    assert robust < 1.2 * clean + 0.02, (robust, clean)
    # no false loop in the final solve; a true loop whose chi-square exceeds the 99 % inlier threshold
    # at the solution is left out, as truncated least squares does (a few of 32 at these noise levels)
    assert result.inliers.max() < len(loops)
    assert len(result.inliers) >= 0.85 * len(loops)
    assert len(result.pcm_kept) >= len(loops)


def _values(poses) -> gtsam.Values:
    values = gtsam.Values()
    for k, p in enumerate(poses):
        values.insert(k, p)
    return values


def test_back_end_without_loops_and_with_bad_input():
    rng = np.random.default_rng(0)
    truth, odometry, loops, noise = square_laps(2, rng, laps=1)
    initial = dead_reckoning(odometry, 2)
    result = solve_pcm([prior(2)], odometry, [], initial, list(range(len(truth))))
    assert result.inliers.size == 0 and result.values.size() == len(truth)
    with pytest.raises(ValueError, match="odometry factors"):
        solve_pcm([prior(2)], odometry[1:], [], initial, list(range(len(truth))))
    with pytest.raises(ValueError, match="outside the odometry chain"):
        solve_pcm([prior(2)], odometry, [gtsam.BetweenFactorPose2(0, 999, gtsam.Pose2(), noise)], initial,
                  list(range(len(truth))))
    with pytest.raises(ValueError, match="inlier_probability"):
        BackendParams(inlier_probability=1.0)
    with pytest.raises(ValueError, match="support_radius"):
        BackendParams(support_radius=-1)
    with pytest.raises(ValueError, match="pair_probability"):
        PcmParams(pair_probability=0.0)


def test_supported_needs_another_loop_near_each_end():
    i, j = np.array([0, 2, 40, 10]), np.array([50, 53, 90, 100])
    kept = np.ones(4, dtype=bool)
    # loops 0 and 1 support each other at both ends; loop 2 has no neighbour at 90, loop 3 none at all
    assert supported(i, j, kept, radius=5).tolist() == [True, True, False, False]
    # a refused loop supports nothing: without loop 1, loop 0 is alone too
    assert supported(i, j, np.array([True, False, True, True]), radius=5).tolist() == [False, True, False, False]
    # a loop's own two ends, near each other, do not support it
    assert supported(np.array([0]), np.array([3]), np.ones(1, dtype=bool), radius=5).tolist() == [False]


def test_a_false_loop_that_alone_reaches_a_stretch_is_refused():
    """A false loop to a stretch of trajectory no other loop reaches bends that stretch at less cost
    than truncated least squares charges for refusing it; the support test refuses it."""
    rng = np.random.default_rng(5)
    truth, odometry, loops, noise = square_laps(2, rng)
    # a tail driven straight on after the laps, which no true loop reaches
    for _ in range(60):
        truth.append(truth[-1].compose(gtsam.Pose2(1.0, 0.0, 0.0)))
        odometry.append(gtsam.BetweenFactorPose2(len(truth) - 2, len(truth) - 1, truth[-2].between(truth[-1]).compose(
            gtsam.Pose2.Expmap(rng.normal(0, ODOMETRY_SIGMAS_2D))), odometry[0].noiseModel()))
    n = len(truth)
    # from a pose of the first lap to the tail's end, 3 m beside where it truly is
    a, b = 4, n - 1
    false = gtsam.BetweenFactorPose2(a, b, truth[a].between(truth[b]).compose(gtsam.Pose2(0.0, 3.0, 0.0)), noise)
    initial = dead_reckoning(odometry, 2)
    gt = positions(_values(truth), n, 2)
    without = solve_pcm([prior(2)], odometry, loops + [false], initial, list(range(n)),
                        BackendParams(support_radius=None))
    result = solve_pcm([prior(2)], odometry, loops + [false], initial, list(range(n)))
    clean = solve_pcm([prior(2)], odometry, loops, initial, list(range(n)))
    assert len(loops) in without.inliers  # consistent with everything, and cheaper to fit than to refuse
    assert len(loops) in result.unsupported and len(loops) not in result.inliers
    assert result.unsupported.tolist() == [len(loops)]  # every true loop has a neighbour
    # the false loop pulls the tail's end metres away from the solution without it; refused, it moves nothing
    end = lambda r: np.array([r.values.atPose2(b).x(), r.values.atPose2(b).y()])  # noqa: E731
    assert np.linalg.norm(end(without) - end(clean)) > 1.0
    assert np.linalg.norm(end(result) - end(clean)) < 0.01
    assert ate_rmse(positions(result.values, n, 2), gt) == pytest.approx(ate_rmse(positions(clean.values, n, 2), gt),
                                                                            rel=1e-3)
