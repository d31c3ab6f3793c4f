"""Sweeps: a grid of descriptors x detector parameters, each point an independent run in its own folder.

``run_grid_point`` is a pure top-level function (picklable arguments in, one results row out) so
that any executor can run the grid: local processes here, a cluster elsewhere. A point whose
``result.json`` exists is not run again, so an interrupted sweep resumes where it stopped.
"""

from __future__ import annotations

import csv
import html
import io
import json
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from ..io import atomic_write_text
from .grid import GridPoint

COLUMNS = [
    "label", "descriptor", "oracle", "params", "t_nn", "t_inliers", "locations", "precision", "recall",
    "tp", "fp", "tn", "fn", "recall_at_100_precision", "t_inliers_at_100_precision", "fplc", "fplc_per_frame",
    "distinctiveness", "continuity_fraction_short", "t_ci", "locations_searched_per_frame", "runtime_s",
    "per_frame_ms", "frames", "run_dir",
]
FAILURES_FILE = "failures.json"


@dataclass(frozen=True)
class GridPointFailure:
    point: GridPoint
    error: str

    def __str__(self) -> str:
        return f"{self.point.label} {json.dumps(self.point.params, sort_keys=True)}: {self.error}"


@dataclass
class SweepOutcome:
    rows: list[dict] = field(default_factory=list)  # finished points, in grid order
    failures: list[GridPointFailure] = field(default_factory=list)


def run_grid_point(point: dict, source: str, gt: str, out: str, margin: int = 10,
                   base_config: dict | None = None, continuity: dict | None = None) -> dict:
    """Run one grid point into ``out/<point id>/`` and return its results row (or the saved one)."""
    from ..config import apply_override, validate
    from ..datasets import open_source
    from ..detector import LoopDetector
    from ..runner import run, write_run
    from .analysis import ContinuitySettings, continuity as continuity_of, distinctiveness
    from .groundtruth import load_ground_truth
    from .grid import descriptor_choice
    from .oracle import OracleProposer
    from .runs import evaluate_run, read_run

    p = GridPoint.from_dict(point)
    run_dir = Path(out) / p.id
    saved = run_dir / "result.json"
    if saved.is_file():
        return json.loads(saved.read_text())

    name, options = descriptor_choice(p.descriptor)
    data = json.loads(json.dumps(base_config or {}))
    data["descriptor"] = {"name": name, "options": options}
    for key, value in p.params.items():
        apply_override(data, f"{key}={json.dumps(value)}")
    config = validate(data, f"grid point {p.id}")
    frames = open_source(source)
    truth = load_ground_truth(gt)
    detector = LoopDetector(config, fps=frames.fps, sequence_length=len(frames),
                            proposer=OracleProposer(truth) if p.oracle else None)
    result = run(frames, config, detector=detector)
    write_run(result, config, run_dir, extra={"source": source, "ground_truth": gt, "grid_point": p.as_dict()})
    record = read_run(run_dir)
    evaluation = evaluate_run(record, truth, margin)
    settings = ContinuitySettings(**(continuity or {"fps": frames.fps or 10.0}))
    cont = continuity_of(record.image_location, settings)
    evaluation["continuity"] = cont
    evaluation["distinctiveness"] = distinctiveness(evaluation.get("fplc", 0))
    atomic_write_text(run_dir / "eval.json", json.dumps(evaluation, indent=2) + "\n")
    row = {
        "label": p.label, "descriptor": p.descriptor, "oracle": p.oracle, "params": json.dumps(p.params),
        "t_nn": result.t_nn, "t_inliers": config.detector.t_inliers, "frames": len(result.frames),
        "per_frame_ms": evaluation["runtime"]["per_frame_mean_ms"], "run_dir": str(run_dir),
        "continuity_fraction_short": cont["continuity_fraction_short"], "t_ci": cont["t_ci"],
        "distinctiveness": evaluation["distinctiveness"],
        **{k: evaluation.get(k) for k in ("locations", "precision", "recall", "tp", "fp", "tn", "fn",
                                          "recall_at_100_precision", "t_inliers_at_100_precision", "fplc",
                                          "fplc_per_frame", "locations_searched_per_frame", "runtime_s")},
    }
    atomic_write_text(saved, json.dumps(row, indent=2) + "\n")
    return row


def _worker_init() -> None:
    import cv2

    cv2.setNumThreads(1)  # the parallelism is across runs; threads inside each would oversubscribe


def run_points(points: Sequence[GridPoint], source: str, gt: str, out: Path, jobs: int = 1, margin: int = 10,
               base_config: dict | None = None, continuity: dict | None = None,
               on_done: Callable[[dict], None] | None = None,
               on_failure: Callable[[GridPointFailure], None] | None = None) -> SweepOutcome:
    """Run every point (``jobs`` local processes; 1 = in this process); a failing point is recorded, the rest go on."""
    import multiprocessing

    args = [(p.as_dict(), source, gt, str(out), margin, base_config, continuity) for p in points]
    rows: list[dict | None] = [None] * len(points)
    failed: dict[int, GridPointFailure] = {}

    def finish(k: int, compute: Callable[[], dict]) -> None:
        try:
            rows[k] = compute()
        except Exception as exc:  # one bad point must not cost the others' hours
            failed[k] = GridPointFailure(points[k], " ".join(f"{type(exc).__name__}: {exc}".split()))
            if on_failure:
                on_failure(failed[k])
            return
        if on_done:
            on_done(rows[k])

    if jobs <= 1:
        for k, a in enumerate(args):
            finish(k, lambda a=a: run_grid_point(*a))
    else:
        with ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"),
                                 initializer=_worker_init) as pool:
            futures = {pool.submit(run_grid_point, *a): k for k, a in enumerate(args)}
            for fut in as_completed(futures):
                finish(futures[fut], fut.result)
    failures = [failed[k] for k in sorted(failed)]
    write_failures(failures, out)
    return SweepOutcome([r for r in rows if r is not None], failures)


def write_failures(failures: Sequence[GridPointFailure], out: Path) -> None:
    """``out/failures.json`` lists the failed points of the last run; none failed -> no file."""
    path = Path(out) / FAILURES_FILE
    if not failures:
        path.unlink(missing_ok=True)
        return
    atomic_write_text(path, json.dumps([{"point": f.point.as_dict(), "id": f.point.id, "error": f.error}
                                        for f in failures], indent=2) + "\n")


def write_results(rows: Sequence[dict], out: Path) -> Path:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=COLUMNS, extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in COLUMNS})
    path = Path(out) / "results.csv"
    atomic_write_text(path, buf.getvalue())
    return path


# the page's table: (column of results.csv, heading, what it means)
TABLE_COLUMNS = [
    ("label", "descriptor", "the global descriptor plugin (and its options); (oracle): ground-truth proposals"),
    ("t_nn", "t_nn (descriptor distance)", "the new-location threshold, in the descriptor's own distance"),
    ("locations", "locations", "locations the run made"),
    ("recall_at_100_precision", "recall at 100% precision", "fraction of loop queries closed at the right place "
                                                              "with t_inliers raised until no loop is false"),
    ("t_inliers_at_100_precision", "t_inliers for 100% precision (inliers)",
     "the lowest inlier threshold at which no accepted loop is false"),
    ("precision", "precision", "accepted loops that are true, at the run's t_inliers"),
    ("recall", "recall", "loop queries closed at the right place, at the run's t_inliers"),
    ("tp", "true loops (TP)", "queries whose accepted loop is true"),
    ("fp", "false loops (FP)", "queries whose accepted loop is false"),
    ("fn", "missed loops (FN)", "loop queries without a true accepted loop"),
    ("tn", "no loop, none found (TN)", "queries without a loop in the ground truth and none accepted"),
    ("fplc", "false location candidates (FPLC)", "proposed locations holding no true match, over the run"),
    ("fplc_per_frame", "FPLC per frame", "false location candidates per frame"),
    ("distinctiveness", "distinctiveness (1/FPLC)", "higher: fewer wrong locations proposed"),
    ("continuity_fraction_short", "locations under t_ci images (fraction)", "lower: a less fragmented map"),
    ("t_ci", "t_ci (images)", "images a location should hold at least"),
    ("locations_searched_per_frame", "locations searched per frame", "mean over the run"),
    ("per_frame_ms", "time per frame (ms)", "whole pipeline, mean over the run"),
    ("runtime_s", "run time (s)", "the whole sequence"),
    ("frames", "frames", "frames of the sequence"),
    ("t_inliers", "t_inliers (inliers)", "the run's inlier threshold for a loop on one frame's evidence"),
    ("run", "run folder", "the run's own files: loops.txt, summary.json, eval.json"),
]


def write_report(rows: Sequence[dict], out: Path, source: str, gt: str | None = None,
                 margin: int | None = None) -> list[Path]:
    """results.csv, the sweep plots, the PR curves of each label's best run, and index.html."""
    from .plots import SWEEP_PLOTS, Link, plot_pr_curves, plot_sweep, write_page

    out = Path(out)
    write_results(rows, out)
    images = plot_sweep(rows, out)
    captions = [text for _, _, text in SWEEP_PLOTS.values()]
    best: dict[str, dict] = {}
    for r in rows:
        score = r.get("recall_at_100_precision") or 0.0
        if r["label"] not in best or score > (best[r["label"]].get("recall_at_100_precision") or 0.0):
            best[r["label"]] = r
    curves = {}
    for label, r in best.items():
        ev = json.loads((Path(r["run_dir"]) / "eval.json").read_text())
        curves[f"{label}, t_nn={r['t_nn']:.3g}"] = ev.get("pr_curve", [])
    images.append(plot_pr_curves(curves, out / "pr_curves.png",
                                 "Precision-recall over t_inliers: each descriptor's best run"))
    captions.append("Precision against recall as the verification threshold t_inliers varies, for each "
                    "descriptor's best run only (the highest recall at 100% precision; its t_nn in the legend). "
                    "Every run's curve is in the pr_curve of its folder's eval.json.")
    labels = list(dict.fromkeys(str(r["label"]) for r in rows))
    meta = [f"source <code>{html.escape(source)}</code>"]
    if gt:
        meta.append(f"ground truth <code>{html.escape(gt)}</code>")
    meta.append(f"{len(rows)} runs" + (f"; a detected loop counts as true within {margin} frames of a true match"
                                       if margin is not None else ""))
    intro = [
        "Each point of these plots is one run of the loop-closure detector over the whole sequence, with one "
        "global descriptor and one value of t_nn, the descriptor distance at which a new location opens (the "
        "number beside each point). A larger t_nn makes fewer, longer locations, so each frame searches more "
        "images. Compared at the same number of locations, the better descriptor has the higher recall at 100% "
        "precision, the fewer false location candidates (FPLC) and the fewer very short locations.",
    ]
    # a run folder is OUT/<grid point id>, wherever the sweep ran (locally or on a cluster)
    table = [{**r, "run": Link(Path(str(r["run_dir"])).name, f"{Path(str(r['run_dir'])).name}/summary.json")}
             for r in rows]
    write_page(out, f"Descriptor sweep: {', '.join(labels)} on {_short_source(source)}", meta, intro,
               figures=list(zip(images, captions)), table=table, columns=TABLE_COLUMNS, table_title="Every run",
               table_note="One row per run; hover over a heading for what it counts. The same numbers are in "
                          "results.csv.")
    return images


_GENERIC_FOLDERS = {"samples", "images", "sequences", "image_0", "image_2", "left", "right", "data"}


def _short_source(source: str) -> str:
    """A readable name for a source spec: the layout and the last two parts of its path."""
    from ..datasets.options import parse_spec

    head, options = parse_spec(source)
    kind, sep, path = head.partition(":")
    if not sep or len(kind) <= 1 or Path(head).exists():
        kind, path = "", head
    parts = [p for p in Path(path).parts if p not in ("..", ".")]
    keep = 1  # the folder's name, with its parents while it is a layout's generic one ("samples", "00")
    while keep < len(parts) and (parts[-keep] in _GENERIC_FOLDERS or parts[-keep].isdigit()):
        keep += 1
    name = "/".join(parts[-keep:]) or path
    extra = ", ".join(f"{k}={v}" for k, v in options.items())
    return f"{kind + ' ' if kind else ''}{name}{f' ({extra})' if extra else ''}"
