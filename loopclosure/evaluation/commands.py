"""``loopclosure eval``, ``sweep``, ``analyze`` and ``time-descriptors``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import List, Optional

import typer

from ..cli import SOURCE_HELP

def register(app: typer.Typer) -> None:
    app.command("eval")(eval_command)
    app.command("sweep")(sweep_command)
    app.command("analyze")(analyze_command)
    app.command("time-descriptors")(time_descriptors_command)


def eval_command(
    run_dir: Path = typer.Argument(..., help="a run folder, or any folder holding an HTMap-format loops.txt"),
    gt: str = typer.Option(..., "--gt", help="ground truth: .mat/.csv/.bmp/.txt file, poses:FILE?..., NAME:PATH?..."),
    margin: int = typer.Option(10, "--margin", "-m", help="frames of tolerance around a match (50 for St Lucia)"),
    htmap_window: bool = typer.Option(False, help="PR.m's window, one frame wider above the match"),
    prefix: bool = typer.Option(False, "--prefix", help="score a run over the first N frames of a sequence against "
                                "the first N images of its longer ground truth (otherwise a length mismatch is an error)"),
) -> None:
    """Score a run against a ground truth.

    Prints precision, recall, tp/fp/tn/fn, FPLC and runtime, and writes them to RUN_DIR/eval.json.
    """
    from ..cli import console
    from ..io import atomic_write_text
    from .groundtruth import load_ground_truth
    from .runs import evaluate_run, read_run

    record = read_run(run_dir)
    with console().status("loading ground truth"):
        truth = load_ground_truth(gt)
    result = evaluate_run(record, truth, margin, htmap_window, prefix=prefix)
    if result["ground_truth_prefix"]:
        console().print(f"[yellow]warning:[/yellow] scoring the run's {record.n} frames against the first "
                        f"{record.n} of the ground truth's {truth.n} images (--prefix)", highlight=False, soft_wrap=True)
    result["settings"] = {"gt": gt, "margin": margin, "htmap_window": htmap_window, "prefix": prefix}
    target = Path(run_dir) / "eval.json"
    previous = _previous_settings(target)
    if previous is not None:  # say what is replaced: an earlier score against another ground truth is lost
        console().print(f"replacing {target} (it scored {previous})", markup=False, highlight=False, soft_wrap=True)
    atomic_write_text(target, json.dumps(result, indent=2) + "\n")
    shown = {k: v for k, v in result.items() if k not in ("pr_curve", "runtime", "settings")}
    if "runtime" in result:
        shown["per_frame_mean_ms"] = result["runtime"]["per_frame_mean_ms"]
    typer.echo(json.dumps(shown, indent=2))


def _previous_settings(eval_file: Path) -> str | None:
    """The ground truth and margin an existing eval.json was scored with, in words; None when there is none."""
    if not eval_file.is_file():
        return None
    try:
        settings = json.loads(eval_file.read_text()).get("settings") or {}
    except (OSError, ValueError, AttributeError):
        return "unreadable"
    return f"--gt {settings.get('gt', '?')} --margin {settings.get('margin', '?')}"


def sweep_command(
    source: str = typer.Argument(..., help=SOURCE_HELP),
    gt: str = typer.Option(..., "--gt", help="ground truth of SOURCE (same frames)"),
    descriptor: List[str] = typer.Option(..., "--descriptor", "-d", help="descriptor, repeatable; options as NAME?k=v"),
    param: Optional[List[str]] = typer.Option(None, "--param", "-p",
                                              help="KEY=LIST | START:STOP:COUNT | auto:COUNT (t_nn), repeatable"),
    out: Path = typer.Option(..., "--out", "-o", help="sweep folder: one run folder per grid point, results.csv, plots"),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, help="runs in parallel (local processes)"),
    ray: Optional[str] = typer.Option(None, "--ray", help="run the grid points as tasks on a Ray cluster: HEAD:PORT, "
                                      "'auto' (the cluster started on this machine) or 'local'; needs loopclosure[ray]"),
    margin: int = typer.Option(10, "--margin", "-m", help="frames of tolerance around a match (50 for St Lucia)"),
    locations: str = typer.Option("10:250", help="LO:HI locations that t_nn=auto aims to span"),
    oracle: bool = typer.Option(False, help="also run each point with the ground-truth location proposals"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="base configuration (YAML/JSON file, or a shipped preset: htmap, large-scale)"),
    set_: Optional[List[str]] = typer.Option(None, "--set", metavar="KEY=VALUE", help="base configuration override key=value"),
) -> None:
    """Run a grid of descriptors x parameters.

    Writes one run folder per grid point, results.csv, the PNG plots and index.html into OUT.
    """
    import yaml

    from .. import plugins
    from ..cli import build_config, console, progress_bar
    from ..errors import ConfigError, InputError, LoopClosureError
    from ..io import atomic_write_text, check_output_folder
    from .grid import AutoRange, GridPoint, descriptor_choice, expand_grid, parse_param
    from .sweep import run_points, write_report

    check_output_folder(out)
    if ray:
        from ..distributed.session import require_ray

        require_ray()  # a missing extra is reported before any work
    base = json.loads(build_config(config, None, None, set_).model_dump_json())
    for spec in descriptor:  # an unknown descriptor, or one missing its options, before any run
        name, options = descriptor_choice(spec)
        plugins.check_options("descriptor", name, **options)
    from ..datasets import open_source
    from .groundtruth import load_ground_truth
    from .runs import length_mismatch

    # a bad source or ground truth, or one that is not the other's, is one line before any run
    problem = length_mismatch(len(open_source(source)), load_ground_truth(gt), source)
    if problem:
        raise InputError(problem)
    params = dict(parse_param(p) for p in (param or []))
    lo, _, hi = locations.partition(":")
    try:
        bounds = (int(lo), int(hi))
    except ValueError:
        raise ConfigError(f"--locations expects LO:HI, got {locations!r}") from None
    points: list[GridPoint] = []
    for d in descriptor:
        fixed = {k: v for k, v in params.items() if not isinstance(v, AutoRange)}
        if isinstance(params.get("t_nn"), AutoRange):
            with console().status(f"choosing t_nn bounds for {d}"):
                fixed["t_nn"] = _auto_t_nn(source, d, params["t_nn"].count, bounds, base)
            console().print(f"{d}: t_nn = {', '.join(f'{v:.4g}' for v in fixed['t_nn'])}")
        points += expand_grid([d], fixed, oracle)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "sweep.yaml", yaml.safe_dump({
        "source": source, "gt": gt, "descriptors": list(descriptor), "params": list(param or []),
        "grid": [p.as_dict() for p in points], "margin": margin, "jobs": jobs, "ray": ray, "locations": locations,
        "oracle": oracle, "base_config": base}, sort_keys=False))
    with progress_bar("sweep") as bar:
        task = bar.add_task("runs", total=len(points), info="")

        def done(row: dict) -> None:
            bar.advance(task)
            bar.update(task, info=f"{row['label']} t_nn={row['t_nn']:.3g}: R@100P={row['recall_at_100_precision']:.3f}")

        def failed(failure) -> None:
            bar.advance(task)
            bar.console.print(f"failed: {failure}", markup=False, highlight=False)

        if ray:  # Ray is an optional extra: imported only when asked for
            from ..distributed.ray_backend import run_points_on_ray

            outcome = run_points_on_ray(points, source, gt, out, ray, margin, base, on_done=done, on_failure=failed)
        else:
            outcome = run_points(points, source, gt, out, jobs, margin, base, on_done=done, on_failure=failed)
        rows, failures = outcome.rows, outcome.failures
    if rows:
        write_report(rows, out, source, gt, margin)
        console().print(f"{len(rows)} runs -> {out / 'results.csv'}, {out / 'index.html'}")
    if failures:
        raise LoopClosureError(f"{len(failures)} of {len(points)} grid points failed (listed in "
                               f"{out / 'failures.json'}); run the sweep again to retry them, finished points are kept")


def _auto_t_nn(source: str, descriptor: str, count: int, bounds: tuple[int, int], base: dict) -> list[float]:
    import numpy as np

    from .. import plugins
    from ..datasets import open_source
    from .grid import auto_t_nn, descriptor_choice

    name, options = descriptor_choice(descriptor)
    plugin = plugins.create("descriptor", name, **options)
    frames = open_source(source)
    batch = 32
    g = np.vstack([plugin.describe_batch([frames[k] for k in range(s, min(s + batch, len(frames)))])
                   for s in range(0, len(frames), batch)])
    return auto_t_nn(g, plugin.metric, count, bounds[0], bounds[1], base["detector"]["location_update"])


def analyze_command(
    run_dir: Path = typer.Argument(..., help="a run folder written by `loopclosure run`"),
    gt: Optional[str] = typer.Option(None, "--gt", help="ground truth, for FPLC and distinctiveness"),
    source: Optional[str] = typer.Option(None, help="the run's images (default: the source in summary.json)"),
    fps: Optional[float] = typer.Option(None, help="frame rate for t_ci [default: the source's, else 10]"),
    speed: float = typer.Option(10.0, help="platform speed in m/s, for t_ci"),
    extent: float = typer.Option(5.0, help="metres a location should cover, for t_ci"),
    t_ci: Optional[int] = typer.Option(None, "--t-ci", help="set t_ci directly"),
    max_images: int = typer.Option(400, help="images in the distance matrix and t-SNE (evenly subsampled)"),
) -> None:
    """Continuity and distinctiveness of a run, with plots.

    Writes RUN_DIR/analysis.json and RUN_DIR/analysis/ (images per location, distance matrix, t-SNE, index.html).
    """
    from ..cli import console
    from ..io import atomic_write_text
    from .analysis import ContinuitySettings
    from .report import analyze_run

    settings = ContinuitySettings(fps=fps or 10.0, speed=speed, extent=extent, t_ci=t_ci)
    report = analyze_run(run_dir, gt, source, settings, max_images, fps_given=fps is not None,
                         status=lambda text: console().print(text, highlight=False, soft_wrap=True))
    atomic_write_text(Path(run_dir) / "analysis.json", json.dumps(report, indent=2) + "\n")
    typer.echo(json.dumps({k: v for k, v in report.items() if k != "plots"}, indent=2))
    console().print(f"plots -> {Path(run_dir) / 'analysis' / 'index.html'}")


def time_descriptors_command(
    source: str = typer.Argument(..., help="images (a folder or NAME:PATH); the first one is described"),
    repeats: int = typer.Option(5, min=1, help="timed calls of describe per descriptor (half as many batches); "
                                "the median is reported"),
    batch: int = typer.Option(8, min=1, help="images per describe_batch call in the batched timing"),
    descriptor: Optional[List[str]] = typer.Option(None, "--descriptor", "-d", help="only these (default: all)"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="write the JSON here too"),
) -> None:
    """Time every installed global descriptor.

    Compute time per image, one image at a time and batched; printed as JSON.
    """
    from ..cli import console
    from ..datasets import open_source
    from ..io import atomic_write_text
    from .timing import time_all_descriptors

    frame = open_source(source)[0]
    with console().status("timing descriptors"):
        rows = time_all_descriptors(frame, repeats, batch, list(descriptor) if descriptor else None)
    text = json.dumps({"source": source, "image": frame.name, "shape": list(frame.image.shape), "descriptors": rows},
                      indent=2)
    if out:
        atomic_write_text(out, text + "\n")
    typer.echo(text)
