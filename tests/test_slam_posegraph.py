"""The pose graph: robust kernels against false loops, incremental iSAM2 updates, g2o output."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import X

from loopclosure_slam.constraints import LoopConstraint
from loopclosure_slam.geometry import ate_rmse, make_pose, relative
from loopclosure_slam.posegraph import (KERNELS, PoseGraph, RobustKernel, m_estimator, odometry_noise,
                                        robust_noise)

LOOP_INFO = np.diag([1 / np.radians(0.5) ** 2] * 3 + [1 / 0.1**2] * 3)


def square_world(rng, laps=2, side=10, step=2.0):
    """Ground truth driving `laps` times round a square (so later laps revisit earlier poses),
    and drifting odometry from it."""
    per_side = int(side / step)
    gt, T = [], np.eye(4)
    for _ in range(laps * 4):
        for s in range(per_side):
            gt.append(T.copy())
            turn = np.pi / 2 if s == per_side - 1 else 0.0
            T = T @ make_pose(gtsam.Rot3.Yaw(turn).matrix(), [step, 0, 0])
    odo = [gt[0]]
    bias = make_pose(gtsam.Rot3.Yaw(np.radians(1.0)).matrix(), [0.02, 0.01, 0])
    for k in range(1, len(gt)):
        noise = make_pose(gtsam.Rot3.Expmap(rng.normal(0, 0.002, 3)).matrix(), rng.normal(0, 0.01, 3))
        odo.append(odo[-1] @ relative(gt[k - 1], gt[k]) @ bias @ noise)
    lap = 4 * per_side
    true_loops = [LoopConstraint(k, k + lap, relative(gt[k], gt[k + lap]), LOOP_INFO, 50, 1.0)
                  for k in range(0, len(gt) - lap, 2)]
    return np.array(gt), odo, true_loops


def false_loops(rng, n, count):
    out = []
    while len(out) < count:
        i, j = sorted(rng.choice(n, 2, replace=False))
        if j - i > 3:
            out.append(LoopConstraint(int(i), int(j), make_pose(gtsam.Rot3.Yaw(rng.uniform(-3, 3)).matrix(),
                                                                rng.uniform(-1, 1, 3)), LOOP_INFO, 50, 1.0))
    return out


def solve(odo, loops, kernel, method="lm"):
    graph = PoseGraph(RobustKernel(kernel))
    for T in odo:
        graph.add_keyframe(T)
    graph.update()
    for c in loops:
        graph.add_loop(c)
    graph.update(2)
    return graph, graph.trajectory(graph.optimize_batch(method))


@pytest.fixture(scope="module")
def world():
    return square_world(np.random.default_rng(0))


def test_true_loops_reduce_error(world):
    gt, odo, loops = world
    _, traj = solve(odo, loops, "none")
    before = ate_rmse(np.array(odo)[:, :3, 3], gt[:, :3, 3])
    after = ate_rmse(traj[:, :3, 3], gt[:, :3, 3])
    assert after < 0.3 * before, (before, after)


@pytest.mark.parametrize("kernel", ["cauchy", "gnc"])
def test_robust_kernels_resist_false_loops(world, kernel):
    gt, odo, loops = world
    rng = np.random.default_rng(1)
    spoiled = loops + false_loops(rng, len(odo), len(loops) // 2)  # 50 % false loops
    _, clean = solve(odo, loops, kernel)
    _, plain = solve(odo, spoiled, "none")
    _, robust = solve(odo, spoiled, kernel)
    ate = lambda t: ate_rmse(t[:, :3, 3], gt[:, :3, 3])  # noqa: E731
    assert ate(plain) > 3 * ate(clean)  # least squares is dragged away by the false loops
    assert ate(robust) < 1.5 * ate(clean) + 0.05  # the robust solution stays near the outlier-free one


def test_default_batch_solve_rejects_false_loops_least_squares_accepts(world):
    """The default batch solve (``pcm``: consistent loops, then truncated least squares) leaves the
    false loops out where plain least squares bends the trajectory to them."""
    gt, odo, loops = world
    rng = np.random.default_rng(2)
    spoiled = loops + false_loops(rng, len(odo), len(loops) // 2)
    ate = lambda t: ate_rmse(t[:, :3, 3], gt[:, :3, 3])  # noqa: E731
    _, clean = solve(odo, loops, "none")
    _, plain = solve(odo, spoiled, "none")
    graph, robust = solve(odo, spoiled, "cauchy", method="pcm")
    assert ate(plain) > 3 * ate(clean)
    assert ate(robust) < 1.2 * ate(clean) + 0.05
    assert graph.last_backend.inliers.max() < len(loops)  # no false loop in the final solve
    assert len(graph.last_backend.inliers) >= 0.8 * len(loops)
    with pytest.raises(ValueError, match="unknown batch method"):
        graph.optimize_batch("fast")


@pytest.mark.parametrize("name", ["huber", "cauchy", "dcs", "geman_mcclure", "tukey"])
def test_m_estimators_downweight_large_residuals(name):
    est = m_estimator(name, RobustKernel(name).value)
    assert est.weight(0.1) > 0.9
    assert est.weight(20.0) < 0.2 * est.weight(0.1)


def test_robust_noise_wraps_and_none_does_not():
    base = gtsam.noiseModel.Gaussian.Information(LOOP_INFO)
    assert isinstance(robust_noise(base, RobustKernel("cauchy")), gtsam.noiseModel.Robust)
    assert robust_noise(base, RobustKernel("none")) is base
    with pytest.raises(ValueError, match="unknown robust kernel"):
        RobustKernel("l1")
    assert set(KERNELS) >= {"huber", "cauchy", "dcs", "gnc"}


def test_odometry_noise_grows_with_motion():
    short = odometry_noise(make_pose(t=[0.5, 0, 0])).sigmas()
    long = odometry_noise(make_pose(gtsam.Rot3.Yaw(0.5).matrix(), [5, 0, 0])).sigmas()
    assert np.all(long > short)
    assert np.all(odometry_noise(np.eye(4)).sigmas() > 0)


def test_isam2_gets_only_new_factors_and_values(world):
    gt, odo, loops = world
    graph = PoseGraph(RobustKernel("cauchy"))
    for n, T in enumerate(odo[:20]):
        graph.add_keyframe(T)
        graph.update()
        assert not graph.pending
        assert graph.isam.getFactorsUnsafe().size() == graph.graph.size() == n + 1
        assert graph.isam.calculateEstimate().size() == n + 1
    graph.add_loop(LoopConstraint(0, 19, relative(gt[0], gt[19]), LOOP_INFO, 50, 1.0))
    assert graph.pending
    graph.update()
    assert graph.isam.getFactorsUnsafe().size() == graph.graph.size() == 21
    with pytest.raises(ValueError, match="not in the graph"):
        graph.add_loop(LoopConstraint(0, 99, np.eye(4), LOOP_INFO, 50, 1.0))


def test_g2o_round_trip(world, tmp_path):
    gt, odo, loops = world
    graph, _ = solve(odo, loops[:3], "cauchy")
    path = tmp_path / "graph.g2o"
    graph.write_g2o(path)
    read, values = gtsam.readG2o(str(path), True)
    assert values.size() == len(odo)
    assert read.size() == graph.graph.size() - 1  # the prior is not a g2o edge
    assert np.allclose(values.atPose3(X(5)).matrix() if values.exists(X(5)) else values.atPose3(5).matrix(),
                       graph.estimate().atPose3(X(5)).matrix(), atol=1e-4)
