"""``loopclosure demo``: generate a small drive, detect its loops, score them against the ground truth.

The demo is a list of steps run in order on one :class:`DemoContext`; each step returns the
keys it adds to ``summary.json``. Other subsystems extend the demo by adding a step
(``run_demo(..., steps=DEFAULT_STEPS + [my_step])``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from .config import Config
from .hookspecs import Progress
from .io import atomic_write_text
from .sim import groundtruth as gt
from .sim.demo_world import DEMO_DRIVE, DEMO_FRAMES, DEMO_LIDAR, DEMO_SEED, DEMO_WORLD
from .sim.sequence import SimConfig, SimSequence

MARGIN = 0  # the ground truth comes from exact poses and geometry: no tolerance around it


@dataclass
class DemoContext:
    out: Path
    sequence: SimSequence
    config: Config
    criterion: gt.LoopCriterion
    ground_truth: list[list[int]] = field(default_factory=list)
    run: object | None = None  # runner.RunResult once the detector has run
    summary: dict = field(default_factory=dict)
    on_frame: Callable | None = None
    frames: object | None = None  # what the detection reads: the sequence, or a feed over it


DemoStep = Callable[[DemoContext], dict]


def detect_step(ctx: DemoContext) -> dict:
    """Run the detector over the generated frames (rendered as they are needed)."""
    from .runner import run

    ctx.run = run(ctx.sequence if ctx.frames is None else ctx.frames, ctx.config, on_frame=ctx.on_frame)
    return {}


def score_step(ctx: DemoContext) -> dict:
    """Precision and recall of the detected loops against the ground truth of the generated views."""
    from .groundtruth.loops import GroundTruth
    from .evaluation.metrics import evaluate_loops

    truth = GroundTruth.from_rows(ctx.ground_truth, n=len(ctx.sequence), source="simulated views")
    counts = evaluate_loops(ctx.run.loops(), truth, margin=MARGIN)
    return {"precision": counts.precision, "recall": counts.recall, "tp": counts.tp, "fp": counts.fp,
            "fn": counts.fn, "tn": counts.tn, "margin": MARGIN, "ground_truth_queries": counts.tp + counts.fn,
            "ground_truth": gt.criterion_record(ctx.criterion)}


def plot_step(ctx: DemoContext) -> dict:
    from .sim.plot import plot_trajectory

    truth = [set(row) for row in ctx.ground_truth]
    loops = [(r.index, r.loop.match, r.loop.match in truth[r.index]) for r in ctx.run.frames if r.loop]
    tr = ctx.sequence.trajectory
    plot_trajectory(ctx.sequence.positions(), tr.t, [r.location for r in ctx.run.frames], loops,
                    ctx.out / "trajectory.png")
    return {"plot": "trajectory.png"}


DEFAULT_STEPS: list[DemoStep] = [detect_step, score_step, plot_step]


def run_demo(out: Path, frames: int = DEMO_FRAMES, seed: int = DEMO_SEED, width: int = 640, height: int = 480,
             config: Config | None = None, steps: Sequence[DemoStep] = DEFAULT_STEPS,
             on_frame: Callable | None = None, extras: bool = True, on_progress: Progress | None = None,
             beside: bool | None = False) -> dict:
    """Generate the demo drive, run ``steps`` (detect, score, plot), write the run folder into ``out``.

    With ``extras``, installed integrations also run their steps (the ``run_demo_extras`` hook),
    reporting through ``on_progress(task, done, total, info)``: ``beside`` the steps in a second
    process, or after them in this one (None: beside where ``demo_extras.can_run_beside``, as
    ``loopclosure demo`` runs it; see ``demo_extras.run_alongside``). A second process is spawned:
    a script that asks for one calls ``run_demo`` under ``if __name__ == "__main__":``."""
    from . import demo_extras
    from .runner import write_run

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    sim = SimConfig(frames=frames, seed=seed, width=width, height=height, world=DEMO_WORLD, drive=DEMO_DRIVE,
                    lidar=DEMO_LIDAR)
    ctx = DemoContext(out=out, sequence=SimSequence(sim), config=config or Config(), criterion=gt.LoopCriterion(),
                      on_frame=on_frame)
    ctx.ground_truth = ctx.sequence.ground_truth_loops(ctx.criterion)
    names = [f"{i:06d}.png" for i in range(frames)]
    atomic_write_text(out / "groundtruth" / "loops.txt", gt.format_htmap(ctx.ground_truth))
    atomic_write_text(out / "groundtruth" / "loops.csv", gt.format_csv(ctx.ground_truth, names, ctx.criterion))
    atomic_write_text(out / "world.json", json.dumps({"config": sim.as_dict(), "world": ctx.sequence.world.describe(),
                                                      "ground_truth": gt.criterion_record(ctx.criterion)}, indent=2) + "\n")
    extra: dict = {"source": f"sim demo (seed {seed}, {frames} frames, {width}x{height})"}
    progress = on_progress or (lambda task, done, total, info="": None)

    def own_steps(source) -> None:  # the sequence, or a feed over it that the extras read too
        ctx.frames = source
        for step in steps:
            extra.update(step(ctx))

    if extras:
        results = demo_extras.run_alongside(out, ctx.sequence, own_steps, progress, beside)
    else:
        own_steps(ctx.sequence)
        results = []
    for result in results:
        extra.update(result or {})
    extra["demo_runtime_s"] = round(time.perf_counter() - t0, 2)
    ctx.summary = write_run(ctx.run, ctx.config, out, extra=extra)
    _write_page(out, ctx.summary)
    return ctx.summary


def format_share(value: float | None) -> str:
    """A precision or recall to three places; n/a where nothing was found or there was nothing to find."""
    return "n/a" if value is None else f"{value:.3f}"


def _write_page(out: Path, summary: dict) -> None:
    """``out/index.html``: the demo's plots with its headline numbers."""
    from .evaluation.plots import write_page

    out = Path(out).resolve()  # the figures are linked relative to the page
    facts = [("precision", format_share(summary["precision"])), ("recall", format_share(summary["recall"])),
             ("loops found (true / false)", f"{summary['tp']} / {summary['fp']}"),
             ("locations of the hierarchy", str(summary["locations"])),
             ("per frame, median (ms)", f"{summary['per_frame_ms']['median']:.1f}")]
    figures = [(out / "trajectory.png", "the drive coloured by location, loops true (green) and false (red)")]
    slam = summary.get("slam") or {}
    if "ate_odometry_m" in slam:
        facts += [("ATE odometry / optimised (m)", f"{slam['ate_odometry_m']:.3f} / {slam['ate_optimized_m']:.3f}")]
        figures.append((out / "slam" / "trajectory.png", "SLAM: trajectories aligned to the ground truth"))
    facts.append(("whole demo (s)", f"{summary['demo_runtime_s']:.0f}"))
    intro = [f"{summary['source']}: the detector's loops scored against the world's own ground truth"
             + (", then the SLAM pipeline over the same drive." if slam else "."),
             "Every number is in summary.json (slam/summary.json for the SLAM run)."]
    write_page(out, "loopclosure demo", intro=intro, facts=facts, figures=[f for f in figures if f[0].is_file()])
