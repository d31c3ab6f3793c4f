"""Entry point of the SLAM integration: adds ``loopclosure slam`` (and the demo's SLAM step)."""

from __future__ import annotations

from loopclosure.hookspecs import hookimpl


@hookimpl
def register_commands(cli) -> None:
    from .commands import slam

    cli.command("slam")(slam)


@hookimpl
def run_demo_extras(out, sequence) -> dict:
    """The SLAM pipeline on the demo's drive, written to ``out/slam``."""
    from pathlib import Path

    from loopclosure.cli import progress_bar

    from .pipeline import run_sequence
    from .sources import SimSource

    with progress_bar("slam") as bar:
        task = bar.add_task("frames", total=len(sequence), info="")

        def on_frame(done: int, total: int, info: dict) -> None:
            bar.update(task, completed=done, info=f"keyframes {info['keyframes']} loops {info['loops']}")

        result = run_sequence(SimSource(sequence), Path(out) / "slam", on_frame=on_frame)
    keys = ("keyframes", "loops_accepted", "loops_rejected", "ate_odometry_m", "ate_optimized_m",
            "ate_odometry_scale_corrected_m", "ate_optimized_scale_corrected_m", "loop_error")
    return {"slam": {k: result.summary[k] for k in keys if k in result.summary} | {"folder": "slam"}}
