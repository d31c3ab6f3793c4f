"""``analyze``: continuity and distinctiveness of one run, and its plots in ``RUN_DIR/analysis/``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from .analysis import (ContinuitySettings, continuity, cumulative_histogram, distance_matrix, distinctiveness,
                       images_per_location, tsne_embedding)
from .runs import read_run


def analyze_run(run_dir: str | Path, gt: str | None, source: str | None, settings: ContinuitySettings,
                max_images: int = 400, fps_given: bool = False,
                status: Callable[[str], None] = lambda text: None) -> dict:
    from .. import plugins
    from ..datasets import open_source
    from .groundtruth import load_ground_truth
    from .metrics import false_positive_location_candidates
    from .plots import plot_distance_matrix, plot_images_per_location, plot_tsne, write_html

    run_dir = Path(run_dir)
    record = read_run(run_dir)
    if record.image_location is None or record.frames is None:
        raise InputError(f"{run_dir}: needs img2loc.txt and frames.jsonl (a folder written by `loopclosure run`)")
    source = source or (record.summary or {}).get("source")
    frames = open_source(source) if source else None
    if frames is not None and not fps_given and frames.fps:
        settings = replace(settings, fps=float(frames.fps))
    out = run_dir / "analysis"
    report: dict = {"run": str(run_dir), "source": source, "continuity": continuity(record.image_location, settings)}
    if gt:
        truth = load_ground_truth(gt)
        fplc = false_positive_location_candidates([r.get("candidate_locations") or [] for r in record.frames],
                                                  record.image_location, truth)
        report["fplc"] = int(fplc.sum())
        report["distinctiveness"] = distinctiveness(int(fplc.sum()))
    sizes = images_per_location(record.image_location)
    ks, frac = cumulative_histogram(sizes)
    plots = [plot_images_per_location(ks, frac, report["continuity"]["t_ci"], out / "images_per_location.png")]
    if frames is None:
        status("no source recorded or given (--source): skipping the descriptor plots")
    else:
        choice = (record.config or {}).get("descriptor") or {"name": "phog", "options": {}}
        descriptor = plugins.create("descriptor", choice["name"], **(choice.get("options") or {}))
        n = min(len(frames), len(record.image_location))
        keep = np.unique(np.linspace(0, n - 1, min(n, max_images)).astype(int))
        status(f"describing {keep.size} images with {choice['name']}")
        g = np.vstack([descriptor.describe_batch([frames[int(k)] for k in keep[s:s + 32]])
                       for s in range(0, keep.size, 32)])
        plots.append(plot_distance_matrix(distance_matrix(g, descriptor.metric), out / "distance_matrix.png",
                                          f"{choice['name']} distances ({keep.size} images)"))
        status("t-SNE")
        plots.append(plot_tsne(tsne_embedding(g, record.image_location[keep]), out / "tsne.png",
                               f"t-SNE of {choice['name']} images and locations"))
    write_html(out, f"analysis of {run_dir}", plots)
    report["plots"] = [str(p) for p in plots]
    return report
