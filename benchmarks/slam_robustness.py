"""Robust back end under false loop closures, in the Vertigo protocol.

Each benchmark pose graph (Vertigo's ring, ringCity, manhattan, city10000 and sphere2500) is
spoiled with random false loop edges (10 %, 25 %, 50 % of its loop edges): random pairs of poses
joined by a plausible short measurement with the information of a true loop. Each is solved from
the odometry initialisation with plain least squares (LM), with robust loop factors (Huber,
Cauchy, DCS as M-estimators in LM, and GNC with truncated least squares started from the Cauchy
solution) and with the default back end ``pcm`` (pairwise consistency maximisation, then a
truncated least squares solve); the trajectory error is the ATE RMSE (rigid alignment) against
the dataset's ground truth, or against the outlier-free solution where a dataset has none (each
row's ``reference`` says which). ``outlier_free_ate_m`` is LM's error without false loops.

    python benchmarks/slam_robustness.py --out benchmarks/results/slam_robustness.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gtsam
import numpy as np

from loopclosure_slam.backend import solve_pcm
from loopclosure_slam.geometry import ate_rmse
from loopclosure_slam.posegraph import RobustKernel, gnc_optimize, robust_noise

ROOT = Path(__file__).resolve().parents[1]
POSE_GRAPHS = ROOT.parent / "shared" / "data" / "pose_graphs"
VERTIGO = POSE_GRAPHS / "vertigo"
SESYNC = POSE_GRAPHS / "sesync"
OUTLIER_FRACTIONS = (0.0, 0.1, 0.25, 0.5)
METHODS = ("none", "huber", "cauchy", "dcs", "gnc", "pcm")
DATASETS = ("ring", "ringCity", "manhattan", "city10000", "sphere2500")
OUTLIER_FREE = "outlier-free solution (LM without false loops)"


def datasets() -> dict[str, tuple[Path, np.ndarray | None, bool, str]]:
    """name -> (graph file, ground-truth positions or None, is 3D, what the reference is) for what
    is present."""
    found = {}
    for name, graph, gt in [("ring", "ring/originalDataset/ring.g2o", "ring/groundTruth/poses.txt"),
                            ("ringCity", "ringCity/originalDataset/ringCity.g2o", "ringCity/groundTruth/poses.txt"),
                            ("manhattan", "manhattan/originalDataset/g2o/manhattanOlson3500.g2o",
                             "manhattan/groundTruth/manhattanOlson3500_nodes_groundTruth.dat")]:
        if (VERTIGO / graph).is_file() and (VERTIGO / gt).is_file():
            rows = np.loadtxt(VERTIGO / gt)
            found[name] = (VERTIGO / graph, rows[:, -3:-1] if rows.shape[1] == 4 else rows[:, :2], False,
                           f"ground truth (vertigo/{gt})")
    city = _first_file(VERTIGO / "city10000/originalDataset/city10000.g2o", SESYNC / "city10000.g2o")
    if city is not None:
        # gtsam ships city10000's ground-truth poses (x y theta per pose) with its iSAM2 example
        truth = _example_file("ISAM2_GT_city10000.txt")
        gt = np.loadtxt(truth)[:, :2] if truth is not None else None
        found["city10000"] = (city, gt, False, "ground truth (gtsam's ISAM2_GT_city10000.txt)" if gt is not None
                              else OUTLIER_FREE)
    sphere = _first_file(VERTIGO / "sphere2500/originalDataset/sphere2500.g2o", SESYNC / "sphere2500.g2o")
    if sphere is not None:
        # gtsam's sphere2500_groundtruth.txt holds the noise-free edges: chained, they are the poses
        truth = _example_file("sphere2500_groundtruth.txt")
        gt = None
        if truth is not None:
            graph, _ = gtsam.readG2o(str(truth), True)
            edges = [graph.at(i) for i in range(graph.size())]
            values = odometry_initial([f for f in edges if abs(f.keys()[1] - f.keys()[0]) == 1], True)
            gt = positions(values, values.size(), True)
        found["sphere2500"] = (sphere, gt, True, "ground truth (gtsam's sphere2500_groundtruth.txt, noise-free "
                               "edges chained)" if gt is not None else OUTLIER_FREE)
    return found


def _first_file(*paths: Path) -> Path | None:
    return next((p for p in paths if p.is_file()), None)


def _example_file(name: str) -> Path | None:
    try:
        return Path(gtsam.findExampleDataFile(name))
    except RuntimeError:  # not shipped with this gtsam
        return None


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


def solve_default(odometry, loops, initial, is3d: bool):
    """The default back end (``pcm``) on the benchmark's graph: prior, odometry chain, loops."""
    prior = build([], [], "none", is3d).at(0)
    chain = sorted(odometry, key=lambda f: min(f.keys()))
    return solve_pcm([prior], chain, loops, initial, list(range(initial.size())))


def positions(values: gtsam.Values, n: int, is3d: bool) -> np.ndarray:
    if is3d:
        return np.array([values.atPose3(k).translation() for k in range(n)])
    return np.array([[values.atPose2(k).x(), values.atPose2(k).y()] for k in range(n)])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "slam_robustness.json")
    ap.add_argument("--datasets", nargs="*", default=None, help=f"subset of: {' '.join(DATASETS)}")
    ap.add_argument("--methods", nargs="*", default=None, help=f"subset of: {' '.join(METHODS)}")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--gnc-max-loops", type=int, default=10000,
                    help="skip plain GNC on graphs with more loop edges: gtsam's GNC re-solves from its start at "
                         "every graduation step, over ten minutes per solve on city10000 (the default back end "
                         "runs on every graph)")
    ap.add_argument("--fractions", nargs="*", type=float, default=None,
                    help=f"subset of the false-loop fractions: {' '.join(map(str, OUTLIER_FRACTIONS))}")
    ap.add_argument("--update", action="store_true",
                    help="keep the rows of the file at --out that this run does not measure (dataset, fraction "
                         "and method), and add its own")
    args = ap.parse_args()
    methods = [m for m in METHODS if not args.methods or m in args.methods]
    rows = []
    args.out.parent.mkdir(parents=True, exist_ok=True)
    present = datasets()
    run = [name for name in present if not args.datasets or name in args.datasets]
    fractions = [f for f in OUTLIER_FRACTIONS if not args.fractions or f in args.fractions]
    if args.update and args.out.is_file():
        rows = [r for r in json.loads(args.out.read_text())["rows"]
                if not (r["dataset"] in run and r["outlier_fraction"] in fractions and r["kernel"] in methods)]
    for name in run:
        path, gt, is3d, reference = present[name]
        odometry, loops = load(path, is3d)
        initial = odometry_initial(odometry, is3d)
        n = initial.size()
        t0 = time.perf_counter()
        outlier_free = solve(build(odometry, loops, "none", is3d), initial, "none", len(odometry))
        outlier_free_seconds = time.perf_counter() - t0
        ref = gt[:n] if gt is not None else positions(outlier_free, n, is3d)
        outlier_free_ate = ate_rmse(positions(outlier_free, n, is3d), ref)
        for fraction in fractions:
            for seed in range(args.seeds if fraction else 1):
                spoiled = loops + false_loops(loops, n, fraction, is3d, np.random.default_rng(seed))
                for kernel in methods:
                    if kernel == "gnc" and len(loops) > args.gnc_max_loops:
                        continue
                    extra = {}
                    t0 = time.perf_counter()
                    if kernel == "none" and fraction == 0.0:
                        values, seconds = outlier_free, outlier_free_seconds
                    elif kernel == "pcm":
                        result = solve_default(odometry, spoiled, initial, is3d)
                        values, seconds = result.values, time.perf_counter() - t0
                        extra = {"pcm_kept": len(result.pcm_kept), "inliers": len(result.inliers),
                                 "false_inliers": int(np.sum(result.inliers >= len(loops))),
                                 "true_inliers": int(np.sum(result.inliers < len(loops))),
                                 "unsupported": len(result.unsupported),
                                 "true_unsupported": int(np.sum(result.unsupported < len(loops))),
                                 "start_kernel": result.start_kernel,
                                 "stage_seconds": {k: round(v, 3) for k, v in result.seconds.items()}}
                    else:
                        values = solve(build(odometry, spoiled, kernel, is3d), initial, kernel, len(odometry))
                        seconds = time.perf_counter() - t0
                    ate = ate_rmse(positions(values, n, is3d), ref)
                    row = {"dataset": name, "nodes": n, "loops": len(loops), "outlier_fraction": fraction,
                           "false_loops": len(spoiled) - len(loops), "seed": seed, "kernel": kernel,
                           "ate_m": round(ate, 4), "seconds": round(seconds, 3), "reference": reference,
                           "outlier_free_ate_m": round(outlier_free_ate, 4),
                           "ratio_to_outlier_free": round(ate / outlier_free_ate, 3) if outlier_free_ate > 0 else None,
                           **extra}
                    rows.append(row)
                    print(json.dumps(row), flush=True)
                    write(args.out, rows)  # after every solve, so a long run keeps what it measured
    write(args.out, rows)
    print(table(rows))
    print(default_table(rows))


def write(path: Path, rows: list[dict]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"protocol": __doc__.strip().splitlines()[0], "rows": rows,
                               "table": table(rows), "default_table": default_table(rows)}, indent=1) + "\n")
    tmp.replace(path)


def table(rows: list[dict]) -> str:
    """Markdown: ATE (m) per dataset and outlier fraction, one column per kernel (mean over seeds)."""
    lines = ["| dataset | false loops | " + " | ".join(METHODS) + " |", "|---|---|" + "---|" * len(METHODS)]
    for ds, frac in _row_keys(rows):
        cells = []
        for kernel in METHODS:
            vals = [r["ate_m"] for r in rows if r["dataset"] == ds and r["outlier_fraction"] == frac and r["kernel"] == kernel]
            cells.append(f"{np.mean(vals):.3f}" if vals else "")
        lines.append(f"| {ds} | {int(frac * 100)} % | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def default_table(rows: list[dict]) -> str:
    """Markdown: the default back end against the outlier-free solution (mean over the seeds, and the
    worst seed's ratio, which the 1.2x target is judged on), with its wall time."""
    lines = ["| dataset | false loops | seeds | outlier-free ATE (m) | pcm ATE (m) | ratio | worst seed's ratio | "
             "within 1.2x | pcm seconds |", "|---|---|---|---|---|---|---|---|---|"]
    for ds, frac in _row_keys(rows):
        sel = [r for r in rows if r["dataset"] == ds and r["outlier_fraction"] == frac and r["kernel"] == "pcm"]
        if not sel:
            continue
        free, ate = sel[0]["outlier_free_ate_m"], float(np.mean([r["ate_m"] for r in sel]))
        ratio = ate / free if free > 0 else float("nan")
        worst = max(r["ate_m"] for r in sel) / free if free > 0 else float("nan")
        lines.append(f"| {ds} | {int(frac * 100)} % | {len(sel)} | {free:.3f} | {ate:.3f} | {ratio:.2f} | {worst:.2f} | "
                     f"{'yes' if worst <= 1.2 else 'no'} | {np.mean([r['seconds'] for r in sel]):.1f} |")
    return "\n".join(lines)


def _row_keys(rows: list[dict]) -> list[tuple[str, float]]:
    order = {name: k for k, name in enumerate(DATASETS)}
    keys = {(r["dataset"], r["outlier_fraction"]) for r in rows}
    return sorted(keys, key=lambda k: (order.get(k[0], 99), k[0], k[1]))


if __name__ == "__main__":
    main()
