"""The ``sim`` and ``demo`` commands."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from ..errors import InputError


def parse_size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        size = (0, 0)
    if not sep or not (16 <= size[0] <= 4096 and 16 <= size[1] <= 4096):
        raise InputError(f"--size expects WIDTHxHEIGHT between 16 and 4096, e.g. 640x480, got {text!r}")
    return size


def register(app: typer.Typer) -> None:
    @app.command()
    def sim(
        out: Optional[Path] = typer.Option(None, "--out", "-o", help="folder to write (KITTI odometry layout)"),
        bag: Optional[Path] = typer.Option(None, "--bag", help="ROS bag to write, as well or instead: NAME.bag (ROS 1), "
                                           "NAME.mcap or NAME.db3 (ROS 2), or a ROS 2 bag folder"),
        compressed: bool = typer.Option(False, "--compressed", help="camera images in the bag as PNG CompressedImage"),
        frames: int = typer.Option(600, "--frames", "-n", min=1, help="number of frames (10 Hz)"),
        seed: int = typer.Option(0, "--seed", help="world and drive seed: the same seed gives the same bytes"),
        size: str = typer.Option("640x480", "--size", help="camera image size WIDTHxHEIGHT"),
        appearance: float = typer.Option(1.0, "--appearance-change", min=0.0, max=1.0,
                                         help="0: constant light; 1: exposure, sun and noise drift over minutes"),
        color: bool = typer.Option(True, "--color/--no-color", help="also write the colour camera (image_2)"),
        lidar: bool = typer.Option(True, "--lidar/--no-lidar", help="also write LiDAR scans (velodyne)"),
        workers: int = typer.Option(1, "--workers", "-j", min=1, help="processes rendering frames"),
        lidar_model: str = typer.Option("hdl64", "--lidar-model", help="beam pattern: hdl64 (KITTI's HDL-64E) or vlp16"),
        traffic: Optional[float] = typer.Option(None, "--traffic", min=0.0,
                                                help="moving cars per km of street in each direction, 0 for none "
                                                     "[default: 12, light city traffic]"),
    ) -> None:
        """Generate a synthetic drive in the KITTI layout.

        Camera, labels, LiDAR, poses and the ground-truth loops, seeded: the same seed gives the same bytes.
        """
        from ..cli import console, progress_bar
        from ..io import check_output_folder
        from .sequence import SimConfig, SimSequence
        from .writer import write_sequence

        if out is None and bag is None:
            raise InputError("give --out FOLDER (KITTI layout), --bag FILE (ROS bag), or both")
        if out is not None:
            check_output_folder(out)
        if bag is not None and bag.exists():
            raise InputError(f"--bag {bag}: already exists; choose another name or remove it")
        width, height = parse_size(size)
        from .lidar import LIDAR_MODELS, Lidar

        if lidar_model not in LIDAR_MODELS:
            raise InputError(f"--lidar-model {lidar_model!r} is not one of: {', '.join(LIDAR_MODELS)}")
        from .world import WorldParams

        world = WorldParams() if traffic is None else WorldParams(traffic_per_km=traffic)
        seq = SimSequence(SimConfig(frames=frames, seed=seed, width=width, height=height, appearance_change=appearance,
                                    lidar=Lidar(model=lidar_model), world=world))
        if bag is not None:
            from .bag import write_bag

            with progress_bar("writing bag") as bar:
                task = bar.add_task("frames", total=frames, info="")
                write_bag(seq, bag, color=color, lidar=lidar, compressed=compressed,
                          on_progress=lambda done, total: bar.update(task, completed=done))
            console().print(f"{frames} frames -> {bag}")
            if out is None:
                return
        try:
            with progress_bar("generating") as bar:
                task = bar.add_task("frames", total=frames, info="")
                root = write_sequence(seq, out, color=color, lidar=lidar, workers=workers,
                                      on_progress=lambda done, total: bar.update(task, completed=done))
        except KeyboardInterrupt:
            console().print(f"{out} is incomplete and marked so (no loader reads it); run the same command again "
                            "to write it whole (the same seed gives the same bytes)", highlight=False, soft_wrap=True)
            raise
        console().print(f"{frames} frames -> {root} (ground truth in {Path(out) / 'groundtruth'})")

    @app.command()
    def demo(
        out: Path = typer.Option(..., "--out", "-o", help="run folder to write"),
        frames: Optional[int] = typer.Option(None, "--frames", "-n", min=50, help="frames to generate (5 Hz) [default: 400]"),
        seed: Optional[int] = typer.Option(None, "--seed", help="world seed [default: the demo's]"),
        size: str = typer.Option("640x480", "--size", help="camera image size WIDTHxHEIGHT"),
        set_: Optional[List[str]] = typer.Option(None, "--set", metavar="KEY=VALUE", help="override a detector key, e.g. --set t_inliers=60"),
    ) -> None:
        """Detect and score the loops of a synthetic town.

        Writes summary.json and trajectory.png into OUT (and slam/ with the SLAM integration installed).
        """
        from ..cli import build_config, console, progress_bar
        from ..io import check_output_folder
        from .. import demo as demo_module

        check_output_folder(out)
        width, height = parse_size(size)
        cfg = build_config(None, None, None, set_)
        n = frames or demo_module.DEMO_FRAMES
        with progress_bar(None) as bar:
            task = bar.add_task("demo", total=n, info="")
            extra_tasks: dict = {}

            def on_frame(done, total, result):
                on_frame.loops += bool(result.loop)
                bar.update(task, completed=done, info=f"loops {on_frame.loops}")

            def on_progress(name, done, total, info=""):  # an integration's step, e.g. the SLAM run
                if name not in extra_tasks:
                    extra_tasks[name] = bar.add_task(name, total=total, info="")
                bar.update(extra_tasks[name], completed=done, total=total, info=info)

            on_frame.loops = 0
            summary = demo_module.run_demo(out, frames=n, seed=demo_module.DEMO_SEED if seed is None else seed,
                                           width=width, height=height, config=cfg, on_frame=on_frame,
                                           on_progress=on_progress, beside=None)
        share = demo_module.format_share
        console().print(f"{summary['frames']} frames, {summary['loops']} loops: precision {share(summary['precision'])}, "
                        f"recall {share(summary['recall'])}, {summary['demo_runtime_s']:.0f} s -> {out}")
