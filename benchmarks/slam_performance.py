"""Cost of the SLAM integration: per-keyframe stage times and iSAM2 updates as the graph grows.

Stage costs (odometry, detection, registration, graph update, iSAM2) come from a run of
``loopclosure slam`` (its ``timings.jsonl``). The iSAM2 growth part builds a pose graph of
thousands of keyframes (a drive around a grid of blocks, so loops keep arriving) and times
every incremental update with only the new factor(s) and value.

    loopclosure slam SEQ --out /tmp/slam
    python benchmarks/slam_performance.py --run /tmp/slam --keyframes 5000 \
        --out benchmarks/results/slam_performance.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import gtsam
import numpy as np

from loopclosure_slam.constraints import LoopConstraint
from loopclosure_slam.geometry import make_pose, relative
from loopclosure_slam.posegraph import PoseGraph, RobustKernel

ROOT = Path(__file__).resolve().parents[1]
LOOP_INFO = np.diag([1 / np.radians(0.5) ** 2] * 3 + [1 / 0.1**2] * 3)
BLOCK_KEYFRAMES = 25  # keyframes per side of a block (2 m apart: a 50 m block)


def stage_costs(run: Path) -> dict:
    rows = [json.loads(line) for line in (run / "timings.jsonl").read_text().splitlines() if line.strip()]
    out = {"keyframes": len(rows)}
    for key in rows[0]:
        v = np.array([r[key] for r in rows])
        nonzero = v[v > 0]
        out[key] = {"median_ms": round(float(np.median(v)), 3), "mean_ms": round(float(v.mean()), 3),
                    "p95_ms": round(float(np.percentile(v, 95)), 3),
                    "median_when_run_ms": round(float(np.median(nonzero)), 3) if len(nonzero) else 0.0}
    return out


def grid_drive(n: int, rng: np.random.Generator) -> list[np.ndarray]:
    """Ground-truth keyframe poses: straight segments of a block with random turns at corners."""
    poses, T = [], np.eye(4)
    for k in range(n):
        poses.append(T.copy())
        turn = 0.0
        if k % BLOCK_KEYFRAMES == BLOCK_KEYFRAMES - 1:
            turn = rng.choice([-np.pi / 2, 0.0, np.pi / 2])
        T = T @ make_pose(gtsam.Rot3.Yaw(turn).matrix(), [2.0, 0, 0])
    return poses


def isam_growth(n: int, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    gt = grid_drive(n, rng)
    pos = np.array([T[:3, 3] for T in gt])
    graph = PoseGraph(RobustKernel("cauchy"))
    odo = gt[0]
    rows = []
    for k in range(n):
        if k:
            step = relative(gt[k - 1], gt[k]) @ make_pose(gtsam.Rot3.Expmap(rng.normal(0, 0.002, 3)).matrix(),
                                                           rng.normal(0, 0.02, 3))
            odo = odo @ step
        graph.add_keyframe(odo)
        loop = None
        if k > 50:  # the closest old keyframe within 3 m closes a loop
            d = np.linalg.norm(pos[: k - 50] - pos[k], axis=1)
            i = int(np.argmin(d))
            if d[i] < 3.0 and k % 5 == 0:
                loop = LoopConstraint(i, k, relative(gt[i], gt[k]), LOOP_INFO, 50, 1.0)
                graph.add_loop(loop)
        t0 = time.perf_counter()
        graph.update()
        rows.append((k + 1, time.perf_counter() - t0, loop is not None))
    sizes = [100, 500, 1000, 2000, 3000, 5000, 10000]
    report = {"keyframes": n, "loops": int(sum(r[2] for r in rows)), "by_size": []}
    for s in sizes:
        if s > n:
            break
        window = [r for r in rows if s - 100 < r[0] <= s]
        odo_only = [r[1] for r in window if not r[2]]
        with_loop = [r[1] for r in window if r[2]]
        report["by_size"].append({
            "graph_keyframes": s,
            "update_ms_median": round(1000 * float(np.median(odo_only)), 3) if odo_only else None,
            "update_with_loop_ms_median": round(1000 * float(np.median(with_loop)), 3) if with_loop else None,
            "update_with_loop_ms_max": round(1000 * float(np.max(with_loop)), 3) if with_loop else None,
        })
    report["total_s"] = round(sum(r[1] for r in rows), 2)
    return report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, help="a `loopclosure slam` result folder (for the stage costs)")
    ap.add_argument("--keyframes", type=int, default=5000)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "slam_performance.json")
    args = ap.parse_args()
    report = {}
    if args.run:
        report["stages"] = stage_costs(args.run)
        print(json.dumps(report["stages"], indent=1))
    report["isam2_growth"] = isam_growth(args.keyframes)
    print(json.dumps(report["isam2_growth"], indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main()
