"""``loopclosure slam SOURCE --out DIR``: the pipeline on a KITTI-layout sequence or a ROS bag."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from loopclosure.errors import ConfigError

from .posegraph import BATCH_METHODS as SOLVERS
from .posegraph import DEFAULT_BATCH, KERNELS

BATCH_METHODS = SOLVERS + ("none",)


def slam(
    source: str = typer.Argument(..., help="KITTI-layout sequence folder (image_0|image_2, velodyne, calib.txt), or "
                                 "bag:PATH?image=/TOPIC&points=/TOPIC&info=/TOPIC"),
    out: Path = typer.Option(..., "--out", "-o", help="result folder to write"),
    bag: Optional[Path] = typer.Option(None, "--bag", help="also write the result as a ROS bag: optimised nav_msgs/Path, "
                                       "loops as visualization_msgs/MarkerArray (NAME.bag, NAME.mcap or NAME.db3)"),
    kernel: str = typer.Option("cauchy", help=f"robust kernel of loop factors: {', '.join(KERNELS)}"),
    kernel_param: Optional[float] = typer.Option(None, help="kernel parameter (whitened units) [default per kernel]"),
    batch: str = typer.Option(DEFAULT_BATCH, help="final batch solve: pcm (consistent loops, then truncated least "
                              "squares), lm, gnc or none (iSAM2 estimate only)"),
    keyframe_distance: float = typer.Option(2.0, help="new keyframe after this travel [m]"),
    keyframe_rotation: float = typer.Option(10.0, help="new keyframe after this turn [deg]"),
    voxel_size: float = typer.Option(1.0, help="voxel size of odometry and loop registration [m]"),
    max_range: float = typer.Option(100.0, help="LiDAR points beyond this range are dropped [m]"),
    local_map: int = typer.Option(1, help="loop target = scan plus this many neighbouring keyframes per side"),
    max_frames: Optional[int] = typer.Option(None, help="stop after this many frames"),
    deskew: Optional[bool] = typer.Option(None, "--deskew/--no-deskew", help="motion-compensate each scan with its "
                                          "points' azimuth times [default: where the source says its scans are raw]"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="detector YAML/JSON configuration, or a shipped preset: htmap, large-scale"),
    set_: Optional[List[str]] = typer.Option(None, "--set", metavar="KEY=VALUE", help="override a detector key, e.g. --set t_inliers=30"),
) -> None:
    """Loop-closing SLAM on a KITTI-layout folder.

    KISS-ICP odometry, HTMap visual loops verified by ICP, a GTSAM iSAM2 pose graph; results in OUT.
    """
    from dataclasses import replace

    from loopclosure.cli import build_config, console, progress_bar
    from loopclosure.io import check_output_folder

    from .constraints import RegistrationParams
    from loopclosure.errors import InputError

    from .odometry import KeyframePolicy
    from .pipeline import SlamParams, run_sequence
    from .sources import open_sensors

    check_output_folder(out)
    if bag is not None and bag.exists():
        raise InputError(f"--bag {bag}: already exists; choose another name or remove it")
    if kernel not in KERNELS:
        raise ConfigError(f"--kernel {kernel!r} is not one of: {', '.join(KERNELS)}")
    if batch not in BATCH_METHODS:
        raise ConfigError(f"--batch {batch!r} is not one of: {', '.join(BATCH_METHODS)}")
    if voxel_size <= 0 or max_range <= 0 or keyframe_distance <= 0 or keyframe_rotation <= 0 or local_map < 0:
        raise ConfigError("--voxel-size, --max-range, --keyframe-distance and --keyframe-rotation must be "
                          "positive and --local-map non-negative")
    cfg = build_config(config, None, None, set_)
    params = SlamParams(keyframes=KeyframePolicy(keyframe_distance, keyframe_rotation),
                        registration=replace(RegistrationParams(), voxel_size=voxel_size, max_range=max_range),
                        kernel=kernel, kernel_param=kernel_param, local_map_keyframes=local_map, batch=batch,
                        max_range_m=max_range, max_frames=max_frames, deskew=deskew)
    sequence = open_sensors(source)  # a bad folder or bag is reported before any progress is drawn
    position = getattr(sequence, "position", None)
    with progress_bar("slam") as bar:
        task = bar.add_task("frames", total=None, info="")

        def on_frame(done: int, total: int, info: dict) -> None:
            where = f" {position(done - 1)}" if position else ""
            bar.update(task, completed=done, total=total,
                       info=f"keyframes {info['keyframes']} loops {info['loops']}{where}")

        result = run_sequence(sequence, out, params, cfg, on_frame=on_frame)
    if bag is not None:
        from .result_bag import write_result_bag

        write_result_bag(bag, result.stamps, result.odometry, result.optimized, result.loops)
    s = result.summary
    line = (f"{s['keyframes']} keyframes, loops {s['loops_accepted']} accepted / {s['loops_rejected']} rejected")
    if "ate_optimized_m" in s:
        line += (f", ATE odometry {s['ate_odometry_m']:.3f} m -> optimised {s['ate_optimized_m']:.3f} m "
                 f"(scale-corrected {s['ate_odometry_scale_corrected_m']:.3f} -> "
                 f"{s['ate_optimized_scale_corrected_m']:.3f} m)")
    console().print(f"{line} -> {out}" + (f" and {bag}" if bag is not None else ""))
