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
    from .plots import plot_distance_matrix, plot_images_per_location, plot_tsne

    run_dir = Path(run_dir)
    record = read_run(run_dir)
    if record.image_location is None or record.frames is None:
        raise InputError(f"{run_dir}: needs img2loc.txt and frames.jsonl (a folder written by `loopclosure run`)")
    source = source or (record.summary or {}).get("source")
    frames = open_source(source) if source else None
    fps_from = "--fps" if fps_given else "assumed"
    if frames is not None and not fps_given and frames.fps:
        settings = replace(settings, fps=float(frames.fps))
        fps_from = "the source"
    if fps_from == "assumed" and settings.t_ci is None:
        status(f"no frame rate known for {source or run_dir}: t_ci assumes {settings.fps:g} frames/s (--fps sets it)")
    out = run_dir / "analysis"
    report: dict = {"run": str(run_dir), "source": source, "continuity": continuity(record.image_location, settings),
                    "fps": {"value": settings.fps, "from": fps_from}}
    if gt:
        truth = load_ground_truth(gt)
        fplc = false_positive_location_candidates([r.get("candidate_locations") or [] for r in record.frames],
                                                  record.image_location, truth)
        report["fplc"] = int(fplc.sum())
        report["fplc_per_frame"] = float(fplc.mean()) if fplc.size else 0.0
        report["distinctiveness"] = distinctiveness(int(fplc.sum()))
    sizes = images_per_location(record.image_location)
    ks, frac = cumulative_histogram(sizes)
    t_ci = report["continuity"]["t_ci"]
    figures = [(plot_images_per_location(ks, frac, t_ci, out / "images_per_location.png"),
                "Cumulative fraction of the locations that hold at most k images; the dashed line is t_ci. "
                "A curve that rises late means long, continuous locations.")]
    choice = (record.config or {}).get("descriptor") or {"name": "phog", "options": {}}
    if frames is None:
        status("no source recorded or given (--source): skipping the descriptor plots")
    else:
        descriptor = plugins.create("descriptor", choice["name"], **(choice.get("options") or {}))
        n = min(len(frames), len(record.image_location))
        keep = np.unique(np.linspace(0, n - 1, min(n, max_images)).astype(int))
        status(f"describing {keep.size} images with {choice['name']}")
        g = np.vstack([descriptor.describe_batch([frames[int(k)] for k in keep[s:s + 32]])
                       for s in range(0, keep.size, 32)])
        figures.append((plot_distance_matrix(distance_matrix(g, descriptor.metric), out / "distance_matrix.png",
                                             f"{choice['name']} distances ({keep.size} images)"),
                        f"The {choice['name']} distance between every pair of {keep.size} images in sequence order "
                        f"(evenly subsampled); dark is close. A revisit shows as a dark line off the diagonal."))
        status("t-SNE")
        figures.append((plot_tsne(tsne_embedding(g, record.image_location[keep]), out / "tsne.png",
                                  f"t-SNE of {choice['name']} images and locations"),
                        "A 2-D t-SNE map of the same image descriptors, coloured by location, with a cross at each "
                        "location's mean descriptor: the images of one location should lie together."))
    write_analysis_page(out, run_dir, report, choice["name"], len(record.image_location), figures)
    report["plots"] = [str(p) for p, _ in figures]
    return report


def write_analysis_page(out: Path, run_dir: Path, report: dict, descriptor: str, images: int,
                        figures: list[tuple[Path, str]]) -> Path:
    """``analysis/index.html``: the report's numbers and plots, each explained."""
    import html

    from .plots import write_page

    c = report["continuity"]
    s = c["settings"]
    if s.get("t_ci") is not None:
        t_ci_why = "set with --t-ci"
    else:
        rate = {"assumed": "assumed, the source gives no frame rate; --fps sets it", "--fps": "given with --fps",
                "the source": "the source's"}[report["fps"]["from"]]
        t_ci_why = (f"a location should span {s['extent']:g} m at {s['speed']:g} m/s, at {s['fps']:g} frames/s "
                    f"({rate})")
    facts = [("descriptor", descriptor), ("images", str(images)), ("locations", str(c["locations"])),
             ("images per location (median)", f"{c['images_per_location_median']:g}"),
             ("t_ci", f"{c['t_ci']} images: {t_ci_why}"),
             ("continuity: locations under t_ci images",
              f"{c['short_locations']} of {c['locations']} ({c['continuity_fraction_short']:.1%}); lower is better")]
    if "fplc" in report:
        d = report["distinctiveness"]
        facts += [("false location candidates (FPLC)",
                   f"{report['fplc']} over the run, {report['fplc_per_frame']:.2f} per frame; lower is better"),
                  ("distinctiveness (1 / FPLC)",
                   "none: no false location was proposed" if d is None else f"{d:.4g}; higher is better")]
    else:
        facts.append(("FPLC and distinctiveness", "not measured: give the ground truth with --gt"))
    intro = [
        "How this run grouped its images into locations (stretches of consecutive images that the detector "
        "proposes and searches as one), and how well its global descriptor told the places apart. Continuity is "
        "the share of locations shorter than t_ci images: a fragmented map has many. The false location "
        "candidates (FPLC) count the proposed locations that hold no true match of the frame, and "
        "distinctiveness is their inverse.",
    ]
    meta = [f"run folder <code>{html.escape(str(run_dir))}</code>"]
    if report.get("source"):
        meta.append(f"source <code>{html.escape(str(report['source']))}</code>")
    return write_page(out, f"Analysis of the run {run_dir.resolve().name}: {descriptor}", meta, intro, facts, figures)
