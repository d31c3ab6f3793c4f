"""ORB against XFeat on synthetic drives: recall under a strong appearance change, and time per stage at 640x480.

    python benchmarks/local_features.py --out benchmarks/results/local_features.json

For each ``--appearance`` level the same drive (``--frames`` 2,000, about 200 s; ``--seed``; 640x480) is rendered from
``sim:memory`` and run with the default configuration, once with ``orb`` and once with ``xfeat``
as the local features (everything else as the defaults choose it for those features: ``auto``
index and matcher, the features' own inlier thresholds). Level 1 is the world's default light
(exposure, sun and noise drifting over minutes); level 3 triples every swing, so a revisit minutes
later is seen at a very different exposure, sun angle and noise. Scoring is the drive's own ground
truth at margin 2; time is the median of each detector stage, one process, one thread.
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

ROOT = Path(__file__).resolve().parents[1]
MARGIN = 2


def measure(frames: int, seed: int, appearance: float, features: str, work: Path) -> dict:
    from loopclosure.config import load_config
    from loopclosure.datasets import open_source
    from loopclosure.evaluation.runs import evaluate_run, read_run
    from loopclosure.runner import run, write_run

    source = open_source(f"sim:memory?frames={frames}&seed={seed}&appearance_change={appearance}")
    config = load_config(None, [f"features.name={features}"])
    folder = work / f"a{appearance}-{features}"
    summary = write_run(run(source, config), config, folder)
    ev = evaluate_run(read_run(folder), source.ground_truth(), margin=MARGIN)
    return {"appearance_change": appearance, "features": features, "frames": summary["frames"],
            "locations": summary["locations"], "loops": summary["loops"], "tp": ev["tp"], "fp": ev["fp"],
            "precision": round(ev["precision"], 4), "recall": round(ev["recall"], 4),
            "per_frame_ms": {k: summary["per_frame_ms"][k] for k in ("median", "p95")},
            "stage_ms": {k: v["median"] for k, v in summary["stage_ms"].items()}}


def table(rows: list[dict]) -> str:
    stages = sorted({s for r in rows for s in r["stage_ms"]})
    lines = ["| appearance change | features | loops (tp / fp) | precision | recall | ms/frame median | "
             + " | ".join(stages) + " |", "|---|---|---|---|---|---|" + "---|" * len(stages)]
    for r in rows:
        lines.append(f"| {r['appearance_change']:g} | {r['features']} | {r['tp']} / {r['fp']} | {r['precision']:.3f} | "
                     f"{r['recall']:.3f} | {r['per_frame_ms']['median']:.1f} | "
                     + " | ".join(f"{r['stage_ms'].get(s, 0.0):.1f}" for s in stages) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "local_features.json")
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--appearance", type=float, nargs="+", default=[1.0, 3.0])
    ap.add_argument("--features", nargs="+", default=["orb", "xfeat"])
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
    result = {"benchmark": "local_features", "frames": args.frames, "seed": args.seed, "margin": MARGIN,
              "machine": platform.processor() or platform.machine(),
              "load_average": [round(x, 2) for x in os.getloadavg()],
              "runtime_s": round(time.perf_counter() - t0, 1), "rows": rows}
    atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
    print(table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
