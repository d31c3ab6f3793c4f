"""The demo's picture: the ground-truth drive coloured by location, and the detected loops."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np

from ..io import atomic_write_bytes


def plot_trajectory(xy: np.ndarray, t: np.ndarray, locations: Sequence[int | None], loops: Sequence[tuple[int, int, bool]],
                    path: Path, title: str = "") -> Path:
    """Top view (left) and the drive against time (right); loops join query and match, red when wrong."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    loc = np.array([-1 if v is None else v for v in locations])
    fig = plt.figure(figsize=(15, 6))
    ax = fig.add_subplot(1, 2, 1)
    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ok = loc >= 0
    cmap = plt.get_cmap("tab20")
    colours = cmap(np.mod(loc[ok], 20))
    ax.plot(xy[:, 0], xy[:, 1], color="0.8", lw=0.8, zorder=1)
    ax.scatter(xy[ok, 0], xy[ok, 1], c=colours, s=6, zorder=2)
    ax3.scatter(xy[ok, 0], xy[ok, 1], t[ok], c=colours, s=3)
    ids, counts = np.unique(loc[ok], return_counts=True)
    for k, n in zip(ids[:30], counts[:30]):  # one legend entry per location (colours repeat after 20)
        ax.scatter([], [], color=cmap(int(k) % 20), s=20, label=f"location {k} ({n} images)")
    if len(ids) > 30:
        ax.scatter([], [], color="white", s=0, label=f"... {len(ids) - 30} more")
    for q, m, correct in loops:
        colour = "tab:green" if correct else "tab:red"
        ax.plot(*zip(xy[q], xy[m]), color=colour, lw=1.2, zorder=3)
        ax.scatter(*xy[q], marker="x", color=colour, s=14, zorder=4)
        ax3.plot([xy[q, 0], xy[m, 0]], [xy[q, 1], xy[m, 1]], [t[q], t[m]], color=colour, lw=0.8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.plot([], [], color="tab:green", lw=1.2, label="loop (true)")
    ax.plot([], [], color="tab:red", lw=1.2, label="loop (false)")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7, ncol=1 + len(ids) // 16, frameon=False)
    ax.set_title(title or f"ground truth drive, coloured by location ({len(ids)} locations); loops")
    ax3.set_xlabel("x (m)")
    ax3.set_ylabel("y (m)")
    ax3.set_zlabel("time (s)")
    ax3.set_title("the same against time: a loop joins two passes")
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)
