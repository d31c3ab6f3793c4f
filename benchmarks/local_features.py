"""ORB against XFeat on synthetic drives: recall under a strong appearance change, and time per stage at 640x480.

    python benchmarks/local_features.py --out benchmarks/results/local_features.json

For each ``--appearance`` level the same drive (``--frames`` 2,000, about 200 s; ``--seed``; 640x480) is rendered from
``sim:memory`` and run with the default configuration, once with ``orb`` and once with ``xfeat``
as the local features (everything else as the defaults choose it for those features: ``auto``
index and matcher, the features' own inlier thresholds). Level 1 is the world's default light
(exposure, sun and noise drifting over minutes); level 3 triples every swing, so a revisit minutes
later is seen at a very different exposure, sun angle and noise. Scoring is the drive's own ground
truth at margin 2; time is the median of each detector stage, one process, one thread.

The wall-time rows run the default pipeline over the first ``--timing-frames`` (1,000) frames of
the drive at the default light, rendered beforehand so that drawing the world is not counted:
one core (torch on one thread), torch on two threads, and the runner's ``ahead`` (the next frame
described on a second thread while this one is searched and verified; that thread takes the
describe stages that balance the two); the figure is the median interval between two finished
frames. ``--appearance`` with no level runs only these rows.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import machine  # benchmarks/machine.py, beside this script

ROOT = Path(__file__).resolve().parents[1]
MARGIN = 2


def measure(frames: int, seed: int, appearance: float, features: str, work: Path, ahead: bool = False) -> dict:
    from loopclosure.config import load_config
    from loopclosure.datasets import open_source
    from loopclosure.evaluation.runs import evaluate_run, read_run
    from loopclosure.runner import run, write_run

    source = open_source(f"sim:memory?frames={frames}&seed={seed}&appearance_change={appearance}")
    config = load_config(None, [f"features.name={features}"])
    folder = work / f"a{appearance}-{features}"
    result = run(source, config, ahead=ahead)
    summary = write_run(result, config, folder)
    ev = evaluate_run(read_run(folder), source.ground_truth(), margin=MARGIN)
    return {"appearance_change": appearance, "features": features, "ahead": ahead, "frames": summary["frames"],
            "locations": summary["locations"], "loops": summary["loops"], "tp": ev["tp"], "fp": ev["fp"],
            "precision": round(ev["precision"], 4), "recall": round(ev["recall"], 4),
            "per_frame_ms": {k: summary["per_frame_ms"][k] for k in ("median", "p95")},
            # the run's wall time, the rendering of the world's frames included
            "wall_ms_per_frame": round(1000 * result.runtime_s / summary["frames"], 1),
            "stage_ms": {k: v["median"] for k, v in summary["stage_ms"].items()}}


def wall_time(frames: list, features: str, ahead: bool, threads: int) -> dict:
    """Per-frame wall time of the default pipeline over frames rendered beforehand (so that drawing
    the world is not counted): the median interval between two finished frames, and stage medians."""
    from loopclosure.config import load_config
    from loopclosure.runner import run

    os.environ["LOOPCLOSURE_TORCH_THREADS"] = str(threads)
    config = load_config(None, [f"features.name={features}"])
    done: list[float] = []
    result = run(frames, config, ahead=ahead, on_frame=lambda *_: done.append(time.perf_counter()))
    intervals = 1000 * np.diff(done[len(done) // 10:])  # the first tenth warms up
    own = [r for r in result.frames if not r.skipped]
    stages = {k: round(float(np.median([r.timings_ms.get(k, 0.0) for r in own])), 1) for k in own[0].timings_ms}
    return {"features": features, "ahead": ahead, "torch_threads": threads, "frames": len(frames),
            "wall_ms_per_frame": {"median": round(float(np.median(intervals)), 1),
                                  "p95": round(float(np.percentile(intervals, 95)), 1)},
            "stage_ms": stages}


def markdown(columns: list[str], cells, rows: list[dict]) -> str:
    """A markdown table: ``columns`` then one per detector stage (median ms); ``cells(row)`` fills the first."""
    stages = sorted({s for r in rows for s in r["stage_ms"]})
    lines = ["| " + " | ".join(columns + stages) + " |", "|" + "---|" * (len(columns) + len(stages))]
    for r in rows:
        lines.append("| " + " | ".join(cells(r) + [f"{r['stage_ms'].get(s, 0.0):.1f}" for s in stages]) + " |")
    return "\n".join(lines) + "\n"


def table(rows: list[dict]) -> str:
    return markdown(["appearance change", "features", "loops (tp / fp)", "precision", "recall", "ms/frame median"],
                    lambda r: [f"{r['appearance_change']:g}", r["features"], f"{r['tp']} / {r['fp']}",
                               f"{r['precision']:.3f}", f"{r['recall']:.3f}", f"{r['per_frame_ms']['median']:.1f}"],
                    rows)


def wall_table(rows: list[dict]) -> str:
    return markdown(["features", "torch threads", "next frame described ahead", "wall ms/frame, median", "p95"],
                    lambda r: [r["features"], str(r["torch_threads"]), "yes" if r["ahead"] else "no",
                               f"{r['wall_ms_per_frame']['median']:.1f}", f"{r['wall_ms_per_frame']['p95']:.1f}"],
                    rows)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "local_features.json")
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--appearance", type=float, nargs="*", default=[1.0, 3.0],
                    help="appearance-change levels of the recall rows (none: only the wall-time rows)")
    ap.add_argument("--features", nargs="+", default=["orb", "xfeat"])
    ap.add_argument("--timing-frames", type=int, default=1000,
                    help="frames rendered beforehand for the wall-time rows (0: none)")
    args = ap.parse_args(argv)
    # one thread for torch as for faiss: the figures are per-core costs, and more threads than free
    # cores make torch's OpenMP workers spin (ten times slower per frame on a loaded machine)
    os.environ.setdefault("LOOPCLOSURE_TORCH_THREADS", "1")

    from loopclosure.io import atomic_write_text

    rows, t0 = [], time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        for appearance in args.appearance:
            for features in args.features:
                row = measure(args.frames, args.seed, appearance, features, Path(tmp))
                rows.append(row)
                print(f"appearance {appearance:g} {features:6s} tp {row['tp']:4d} fp {row['fp']:3d} "
                      f"precision {row['precision']:.3f} recall {row['recall']:.3f} "
                      f"{row['per_frame_ms']['median']:.1f} ms/frame", file=sys.stderr, flush=True)
    timing = []
    if args.timing_frames:
        from loopclosure.datasets import open_source

        source = open_source(f"sim:memory?frames={args.timing_frames}&seed={args.seed}")
        frames = [source[i] for i in range(len(source))]
        for features in args.features:
            # one core, then both: the second thread describes the next frame (runner's ``ahead``)
            for ahead, threads in ((False, 1), (False, 2), (True, 1)):
                row = wall_time(frames, features, ahead, threads)
                timing.append(row)
                print(f"{features:6s} ahead {ahead!s:5s} torch threads {threads}: "
                      f"{row['wall_ms_per_frame']['median']:.1f} ms/frame (wall, median)", file=sys.stderr, flush=True)
    result = {"benchmark": "local_features", "frames": args.frames, "seed": args.seed, "margin": MARGIN,
              "machine": platform.processor() or platform.machine(), "cpu": machine.cpu(), "cpus": os.cpu_count(),
              "load_average": [round(x, 2) for x in os.getloadavg()],
              "runtime_s": round(time.perf_counter() - t0, 1), "rows": rows, "wall_time": timing}
    atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
    if rows:
        print(table(rows))
    if timing:
        print(wall_table(timing))
    return 0


if __name__ == "__main__":
    sys.exit(main())
