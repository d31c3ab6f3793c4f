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


def write_trajectories(out: Path, odometry: np.ndarray, optimized: np.ndarray, stamps: np.ndarray) -> None:
    atomic_write_text(out / "odometry.kitti.txt", kitti_text(odometry))
    atomic_write_text(out / "odometry.tum.txt", tum_text(odometry, stamps))
    atomic_write_text(out / "optimized.kitti.txt", kitti_text(optimized))
    atomic_write_text(out / "optimized.tum.txt", tum_text(optimized, stamps))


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
    """Top view (x, z for camera-frame KITTI poses) of the trajectories with the loop constraints."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def xy(poses):
        return poses[:, 0, 3], poses[:, 2, 3]

    fig, ax = plt.subplots(figsize=(7, 7))
    if ground_truth is not None:
        ax.plot(*xy(ground_truth), color="0.6", lw=2.5, label="ground truth")
    ax.plot(*xy(odometry), color="tab:red", lw=1.2, label="odometry (KISS-ICP)")
    ax.plot(*xy(optimized), color="tab:blue", lw=1.2, label="optimised")
    for n, c in enumerate(loops):
        a, b = optimized[c.i], optimized[c.j]
        ax.plot([a[0, 3], b[0, 3]], [a[2, 3], b[2, 3]], color="tab:green", lw=0.8,
                label="loop constraints" if n == 0 else None)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_title(title)
    ax.legend(loc="best")
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
