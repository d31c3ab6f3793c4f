"""A SLAM result as a ROS bag (``slam --bag result.mcap``) for Foxglove or rviz.

    /slam/path          nav_msgs/Path: the optimised keyframe poses (camera frame, KITTI convention)
    /slam/odometry_path nav_msgs/Path: the odometry's, before the loops
    /slam/loops         visualization_msgs/MarkerArray: a line between the two keyframes of each accepted loop

All in frame ``map`` (the first camera's frame), stamped with the keyframes' times.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from loopclosure.bags.writer import BagWriter

FRAME = "map"


def write_result_bag(path: str | Path, stamps_s: np.ndarray, odometry: np.ndarray, optimized: np.ndarray,
                     loops: list[tuple[int, int]]) -> Path:
    """``loops``: (i, j) keyframe indices of the accepted loop constraints."""
    stamps = [int(round(float(t) * 1e9)) for t in stamps_s]
    end = stamps[-1] if stamps else 0
    with BagWriter(path) as bag:
        m = bag.messages
        bag.write("/slam/path", m.path(end, FRAME, stamps, optimized), end)
        bag.write("/slam/odometry_path", m.path(end, FRAME, stamps, odometry), end)
        segments = [(optimized[i][:3, 3], optimized[j][:3, 3]) for i, j in loops]
        bag.write("/slam/loops", m.line_markers(end, FRAME, "loops", segments), end)
    return Path(path)
