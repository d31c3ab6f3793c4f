"""Ground-truth loop closures from poses, in HTMap's sparse loop file and the 2023 study's CSV."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io import format_loops


@dataclass(frozen=True)
class LoopCriterion:
    """Image j closes a loop with a later image i when both see the same place the same way.

    A forward camera with an 81 degree field of view shares most of a street's facades with a
    view 10 m behind it or turned 45 degrees into a corner, so those count as the same place.
    """

    radius: float = 10.0  # metres between the camera positions
    max_angle: float = 45.0  # degrees between the viewing directions
    exclude_s: float = 20.0  # images this recent are never loops (the detector's default window)


def loops_from_poses(positions: np.ndarray, yaw: np.ndarray, t: np.ndarray,
                     criterion: LoopCriterion = LoopCriterion()) -> list[list[int]]:
    """For each image i, the earlier images j (ascending) that are true loop closures of i."""
    from scipy.spatial import cKDTree

    tree = cKDTree(positions)
    cos_max = np.cos(np.radians(criterion.max_angle))
    heading = np.stack([np.cos(yaw), np.sin(yaw)], axis=1)
    out: list[list[int]] = []
    for i, near in enumerate(tree.query_ball_point(positions, criterion.radius)):
        j = np.asarray(near, dtype=np.int64)
        j = j[(t[j] <= t[i] - criterion.exclude_s)]
        j = j[heading[j] @ heading[i] >= cos_max]
        out.append(sorted(int(v) for v in j))
    return out


def format_ranges(indices: list[int]) -> str:
    """``3,4,5,9`` as ``3:5;9`` (inclusive ranges, ``;`` between them)."""
    parts = []
    k = 0
    while k < len(indices):
        end = k
        while end + 1 < len(indices) and indices[end + 1] == indices[end] + 1:
            end += 1
        parts.append(str(indices[k]) if end == k else f"{indices[k]}:{indices[end]}")
        k = end + 1
    return ";".join(parts)


def format_csv(loops: list[list[int]], names: list[str], criterion: LoopCriterion) -> str:
    """The ``img,index,loops`` CSV of the 2023 study (anchor not included, ranges inclusive)."""
    lines = [
        "# CSV Comma Separated; Lists Semicolon Separated; Ranges Colon Separated Both Inclusive",
        "# Ground Truth Loop Closure File. Does not include anchor as positive",
        f"# Generated from simulated poses: within {criterion.radius} m, viewing directions within "
        f"{criterion.max_angle} degrees, at least {criterion.exclude_s} s apart",
        "img,index,loops",
    ]
    lines += [f"{name},{i},{format_ranges(row)}" for i, (name, row) in enumerate(zip(names, loops))]
    return "\n".join(lines) + "\n"


def format_htmap(loops: list[list[int]]) -> str:
    """HTMap's sparse loop file: line i holds every image that image i truly closes a loop with."""
    return format_loops(loops)
