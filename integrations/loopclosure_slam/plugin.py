"""Entry point of the SLAM integration: adds ``loopclosure slam`` (and the demo's SLAM step)."""

from __future__ import annotations

from loopclosure.hookspecs import hookimpl


@hookimpl
def register_commands(cli) -> None:
    from .commands import slam

    cli.command("slam")(slam)


@hookimpl
def run_demo_extras(out, sequence, progress) -> dict:
    """The SLAM pipeline on the demo's drive, written to ``out/slam``."""
    from pathlib import Path

    from .pipeline import run_sequence
    from .sources import SimSource

    def on_frame(done: int, total: int, info: dict) -> None:
        progress("slam", done, total, f"keyframes {info['keyframes']} loops {info['loops']}")

    result = run_sequence(SimSource(sequence), Path(out) / "slam", on_frame=on_frame)
    keys = ("keyframes", "loops_accepted", "loops_rejected", "ate_odometry_m", "ate_optimized_m",
            "ate_odometry_scale_corrected_m", "ate_optimized_scale_corrected_m", "loop_error",
            "loop_pairs_odometry_error", "loop_pairs_optimized_error")
    return {"slam": {k: result.summary[k] for k in keys if k in result.summary} | {"folder": "slam"}}
