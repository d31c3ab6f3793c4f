"""Result files of a SLAM run: trajectories (KITTI, TUM), g2o, loops, a plot; all written atomically."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from loopclosure.io import atomic_write_bytes, atomic_write_text

from .constraints import LoopConstraint, Rejection


def kitti_text(poses: np.ndarray) -> str:
    """KITTI odometry format: the top 3x4 of each pose, row-major, one line per pose."""
    return "".join(" ".join(f"{v:.9e}" for v in T[:3].ravel()) + "\n" for T in poses)


def tum_text(poses: np.ndarray, stamps: np.ndarray) -> str:
    """TUM format: ``timestamp tx ty tz qx qy qz qw`` per line."""
    lines = []
    for t, T in zip(stamps, poses):
        q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x, y, z, w
        lines.append(" ".join(f"{v:.9f}" for v in (t, *T[:3, 3], *q)) + "\n")
    return "".join(lines)


def write_trajectories(out: Path, odometry: np.ndarray, optimized: np.ndarray, stamps: np.ndarray,
                       ground_truth: np.ndarray | None = None) -> None:
    """Keyframe camera poses in KITTI and TUM formats (with the ground truth's when there is one)."""
    pairs = [("odometry", odometry), ("optimized", optimized)]
    if ground_truth is not None:
        pairs.append(("ground_truth", ground_truth))
    for name, poses in pairs:
        atomic_write_text(out / f"{name}.kitti.txt", kitti_text(poses))
        atomic_write_text(out / f"{name}.tum.txt", tum_text(poses, stamps))


def write_loops(out: Path, keyframe_frames: list[int], accepted: list[LoopConstraint],
                rejected: list[Rejection]) -> None:
    """``loops.jsonl``: one JSON object per visual loop, accepted or rejected, with frame indices."""
    lines = []
    for c in accepted:
        lines.append({"status": "accepted", "frame_i": keyframe_frames[c.i], "frame_j": keyframe_frames[c.j],
                      **c.as_dict()})
    for r in rejected:
        lines.append({"status": "rejected", "frame_i": keyframe_frames[r.i], "frame_j": keyframe_frames[r.j],
                      **r.as_dict()})
    lines.sort(key=lambda d: (d["j"], d["i"]))
    atomic_write_text(out / "loops.jsonl", "".join(json.dumps(d) + "\n" for d in lines))


def write_plot(path: Path, odometry: np.ndarray, optimized: np.ndarray, ground_truth: np.ndarray | None,
               loops: list[LoopConstraint], title: str) -> None:
    """The trajectories seen from above (x, z of camera-frame KITTI poses), each aligned to the
    ground truth as the ATE is (the best rigid motion, as evo's ``-a``): odometry and optimised
    with the loop constraints between their two poses, the error along each trajectory in colour,
    and the error against the distance driven beside each trajectory's error between the two
    keyframes of every loop (what the loops correct)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    from .geometry import align_rigid, pair_errors, transform_points

    odo = odometry[:, :3, 3]
    opt = optimized[:, :3, 3]
    if ground_truth is not None:
        gt = ground_truth[:, :3, 3]
        odo = transform_points(align_rigid(odo, gt), odo)
        opt = transform_points(align_rigid(opt, gt), opt)
        fig, axes = plt.subplots(2, 2, figsize=(13, 12))
        ax = axes[0, 0]
    else:
        fig, ax = plt.subplots(figsize=(7, 7))

    def top(p):
        return p[:, 0], p[:, 2]

    if ground_truth is not None:
        ax.plot(*top(gt), color="0.55", lw=3.0, label="ground truth", zorder=1)
    ax.plot(*top(odo), color="tab:red", lw=1.3, ls="--", label="odometry (KISS-ICP)", zorder=2)
    ax.plot(*top(opt), color="tab:blue", lw=1.3, label="optimised", zorder=3)
    for n, c in enumerate(loops):
        a, b = opt[c.i], opt[c.j]
        ax.plot([a[0], b[0]], [a[2], b[2]], color="tab:green", lw=0.8, zorder=4,
                label="loop constraints" if n == 0 else None)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(title + ("\n(aligned to the ground truth as the ATE)" if ground_truth is not None else ""), fontsize=10)
    ax.legend(loc="best", fontsize=8)
    if ground_truth is not None:
        err_odo = np.linalg.norm(odo - gt, axis=1)
        err_opt = np.linalg.norm(opt - gt, axis=1)
        ate_odo, ate_opt = (float(np.sqrt(np.mean(err**2))) for err in (err_odo, err_opt))
        vmax = float(max(err_odo.max(), err_opt.max(), 1e-6))
        for axis, points, err, ate, name in ((axes[1, 0], odo, err_odo, ate_odo, "odometry"),
                                             (axes[1, 1], opt, err_opt, ate_opt, "optimised")):
            axis.plot(*top(gt), color="0.85", lw=3.0, zorder=1)
            xy = np.stack(top(points), axis=1)
            segments = np.stack([xy[:-1], xy[1:]], axis=1)
            lines = LineCollection(segments, cmap="inferno_r", norm=plt.Normalize(0, vmax), lw=2.5, zorder=2)
            lines.set_array(0.5 * (err[:-1] + err[1:]))
            axis.add_collection(lines)
            axis.autoscale()
            axis.set_aspect("equal", adjustable="datalim")
            axis.set_title(f"{name}: position error along the trajectory (ATE {ate:.3f} m)")
            axis.set_xlabel("x [m]")
            axis.set_ylabel("z [m]")
            fig.colorbar(lines, ax=axis, label="error [m]", shrink=0.8)
        driven = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(gt, axis=0), axis=1))])
        e = axes[0, 1]
        e.plot(driven, err_odo, color="tab:red", ls="--", label=f"odometry (ATE {ate_odo:.3f} m)")
        e.plot(driven, err_opt, color="tab:blue", label=f"optimised (ATE {ate_opt:.3f} m)")
        for c in loops:
            e.axvline(driven[c.j], color="tab:green", lw=0.3, alpha=0.4)
        if loops:  # what the loops correct: the error between the two visits of each place
            pairs = [(c.i, c.j) for c in loops]
            at = driven[[j for _, j in pairs]]
            for traj, style, name in ((odometry, dict(color="tab:red", marker="x"), "odometry"),
                                      (optimized, dict(edgecolors="tab:blue", marker="o", facecolors="none"), "optimised")):
                between = [t for t, _ in pair_errors(pairs, traj, ground_truth)]
                e.scatter(at, between, s=22, lw=1.0, zorder=5, **style,
                          label=f"{name}, between a loop's two keyframes (median {np.median(between):.3f} m)")
        e.set_xlabel("distance driven [m]")
        e.set_ylabel("error [m]")
        e.set_title("position error after alignment against distance (green: keyframes that closed a loop)\n"
                    "markers: each trajectory's error between the two keyframes of a loop", fontsize=10)
        e.legend(loc="best", fontsize=8)
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def write_slam_page(out: Path, name: str, summary: dict) -> Path:
    """``out/index.html``: the plot and the summary's numbers, for someone who opens the folder in a browser."""
    from loopclosure.evaluation.plots import write_page

    out = Path(out).resolve()  # the plot is linked relative to the page
    facts = [("keyframes", str(summary["keyframes"])),
             ("loops accepted / rejected", f"{summary['loops_accepted']} / {summary['loops_rejected']}")]
    if "ate_odometry_m" in summary:
        facts += [("ATE odometry (m, after rigid alignment)", f"{summary['ate_odometry_m']:.3f}"),
                  ("ATE optimised (m, after rigid alignment)", f"{summary['ate_optimized_m']:.3f}"),
                  ("ATE odometry / optimised with a uniform scale removed (m)",
                   f"{summary['ate_odometry_scale_corrected_m']:.3f} / {summary['ate_optimized_scale_corrected_m']:.3f}")]
    if "loop_pairs_odometry_error" in summary:
        facts += [("between the two keyframes of each accepted loop, odometry / optimised (m, median)",
                   f"{summary['loop_pairs_odometry_error']['median_m']:.3f} / "
                   f"{summary['loop_pairs_optimized_error']['median_m']:.3f}")]
    intro = ["LiDAR odometry (KISS-ICP) between keyframes, visual loop closures verified by ICP, both in a "
             "GTSAM pose graph. The plot shows the trajectories from above"
             + (", aligned to the ground truth as the ATE is, with the error along each one." if "ate_odometry_m" in summary
                else "."), "Every number is in summary.json; the trajectories are in KITTI and TUM form beside it."]
    return write_page(out, f"SLAM on {name}", intro=intro, facts=facts,
                      figures=[(out / "trajectory.png", "trajectories and loop constraints")])
