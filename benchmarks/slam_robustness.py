"""Robust back end under false loop closures, in the Vertigo protocol.

Each real pose graph (Vertigo's ring, ringCity, manhattan; gtsam's sphere2500) is spoiled with
random false loop edges (10 %, 25 %, 50 % of its loop edges): random pairs of poses joined by a
plausible short measurement with the information of a true loop. Each is solved from the
odometry initialisation with plain least squares (LM) and with robust loop factors (Huber, Cauchy,
DCS as M-estimators in LM, and GNC with truncated least squares); the trajectory error is the
ATE RMSE (rigid alignment) against the dataset's ground truth.

    python benchmarks/slam_robustness.py --out benchmarks/results/slam_robustness.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gtsam
import numpy as np

from loopclosure_slam.geometry import ate_rmse
from loopclosure_slam.posegraph import RobustKernel, gnc_optimize, robust_noise

ROOT = Path(__file__).resolve().parents[1]
VERTIGO = ROOT.parent / "shared" / "data" / "pose_graphs" / "vertigo"
OUTLIER_FRACTIONS = (0.0, 0.1, 0.25, 0.5)
METHODS = ("none", "huber", "cauchy", "dcs", "gnc")


def datasets() -> dict[str, tuple[Path, np.ndarray, bool]]:
    """name -> (graph file, ground-truth positions, is 3D) for what is present."""
    found = {}
    for name, graph, gt in [("ring", "ring/originalDataset/ring.g2o", "ring/groundTruth/poses.txt"),
                            ("ringCity", "ringCity/originalDataset/ringCity.g2o", "ringCity/groundTruth/poses.txt"),
                            ("manhattan", "manhattan/originalDataset/g2o/manhattanOlson3500.g2o",
                             "manhattan/groundTruth/manhattanOlson3500_nodes_groundTruth.dat")]:
        if (VERTIGO / graph).is_file() and (VERTIGO / gt).is_file():
            rows = np.loadtxt(VERTIGO / gt)
            found[name] = (VERTIGO / graph, rows[:, -3:-1] if rows.shape[1] == 4 else rows[:, :2], False)
    sphere = Path(gtsam.findExampleDataFile("sphere2500"))
    sphere_gt = sphere.with_name("sphere2500_groundtruth.txt")
    if sphere_gt.is_file():
        _, values = gtsam.readG2o(str(sphere_gt), True)
        found["sphere2500"] = (sphere, np.array([values.atPose3(k).translation() for k in range(values.size())]), True)
    return found


def load(path: Path, is3d: bool):
    # readG2o reads g2o information matrices as such (parse2DFactors' automatic format does not)
    graph, _ = gtsam.readG2o(str(path), is3d)
    factors = [graph.at(i) for i in range(graph.size())]
    odometry = [f for f in factors if abs(f.keys()[1] - f.keys()[0]) == 1]
    loops = [f for f in factors if abs(f.keys()[1] - f.keys()[0]) != 1]
    return odometry, loops


def odometry_initial(odometry, is3d: bool) -> gtsam.Values:
    values = gtsam.Values()
    pose = gtsam.Pose3() if is3d else gtsam.Pose2()
    values.insert(0, pose)
    for f in sorted(odometry, key=lambda f: min(f.keys())):
        a, b = f.keys()
        step = f.measured() if b > a else f.measured().inverse()
        pose = values.atPose3(min(a, b)).compose(step) if is3d else values.atPose2(min(a, b)).compose(step)
        values.insert(max(a, b), pose)
    return values


def false_loops(loops, n_nodes: int, fraction: float, is3d: bool, rng: np.random.Generator):
    """Random pairs of poses joined by a short random measurement, with a true loop's noise model."""
    noise = loops[0].noiseModel()
    out = []
    for _ in range(int(round(fraction * len(loops)))):
        a, b = sorted(rng.choice(n_nodes, 2, replace=False))
        if is3d:
            rot = gtsam.Rot3.Expmap(rng.normal(0, 0.3, 3))
            meas = gtsam.Pose3(rot, rng.uniform(-1, 1, 3))
            out.append(gtsam.BetweenFactorPose3(int(a), int(b), meas, noise))
        else:
            meas = gtsam.Pose2(*rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi))
            out.append(gtsam.BetweenFactorPose2(int(a), int(b), meas, noise))
    return out


def build(odometry, loops, kernel: str, is3d: bool) -> gtsam.NonlinearFactorGraph:
    Between = gtsam.BetweenFactorPose3 if is3d else gtsam.BetweenFactorPose2
    graph = gtsam.NonlinearFactorGraph()
    prior = gtsam.noiseModel.Isotropic.Sigma(6 if is3d else 3, 1e-6)
    graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(), prior) if is3d else gtsam.PriorFactorPose2(0, gtsam.Pose2(), prior))
    for f in odometry:
        graph.add(f)
    robust = RobustKernel("none" if kernel == "gnc" else kernel)
    for f in loops:
        a, b = f.keys()
        graph.add(Between(a, b, f.measured(), robust_noise(f.noiseModel(), robust)))
    return graph


def solve(graph, initial, kernel: str, n_odometry: int) -> gtsam.Values:
    if kernel == "gnc":
        return gnc_optimize(graph, initial, known_inliers=list(range(n_odometry + 1)))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    return gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()


def positions(values: gtsam.Values, n: int, is3d: bool) -> np.ndarray:
    if is3d:
        return np.array([values.atPose3(k).translation() for k in range(n)])
    return np.array([[values.atPose2(k).x(), values.atPose2(k).y()] for k in range(n)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "slam_robustness.json")
    ap.add_argument("--datasets", nargs="*", default=None, help="subset of: ring ringCity manhattan sphere2500")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--gnc-max-nodes", type=int, default=2500,
                    help="skip GNC on larger graphs (each GNC step is a full LM solve: minutes there)")
    args = ap.parse_args()
    rows = []
    args.out.parent.mkdir(parents=True, exist_ok=True)
    for name, (path, gt, is3d) in datasets().items():
        if args.datasets and name not in args.datasets:
            continue
        odometry, loops = load(path, is3d)
        initial = odometry_initial(odometry, is3d)
        n = initial.size()
        gt = gt[:n]
        for fraction in OUTLIER_FRACTIONS:
            for seed in range(args.seeds if fraction else 1):
                spoiled = loops + false_loops(loops, n, fraction, is3d, np.random.default_rng(seed))
                for kernel in METHODS:
                    if kernel == "gnc" and n > args.gnc_max_nodes:
                        continue
                    t0 = time.perf_counter()
                    values = solve(build(odometry, spoiled, kernel, is3d), initial, kernel, len(odometry))
                    row = {"dataset": name, "nodes": n, "loops": len(loops), "outlier_fraction": fraction,
                           "false_loops": len(spoiled) - len(loops), "seed": seed, "kernel": kernel,
                           "ate_m": round(ate_rmse(positions(values, n, is3d), gt), 4),
                           "seconds": round(time.perf_counter() - t0, 3)}
                    rows.append(row)
                    print(json.dumps(row), flush=True)
                    write(args.out, rows)  # after every solve, so a long run keeps what it measured
    write(args.out, rows)
    print(table(rows))


def write(path: Path, rows: list[dict]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"protocol": __doc__.strip().splitlines()[0], "rows": rows,
                               "table": table(rows)}, indent=1) + "\n")
    tmp.replace(path)


def table(rows: list[dict]) -> str:
    """Markdown: ATE (m) per dataset and outlier fraction, one column per kernel (mean over seeds)."""
    lines = ["| dataset | false loops | " + " | ".join(METHODS) + " |", "|---|---|" + "---|" * len(METHODS)]
    keys = sorted({(r["dataset"], r["outlier_fraction"]) for r in rows}, key=lambda k: (k[0], k[1]))
    for ds, frac in keys:
        cells = []
        for kernel in METHODS:
            vals = [r["ate_m"] for r in rows if r["dataset"] == ds and r["outlier_fraction"] == frac and r["kernel"] == kernel]
            cells.append(f"{np.mean(vals):.3f}" if vals else "")
        lines.append(f"| {ds} | {int(frac * 100)} % | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
