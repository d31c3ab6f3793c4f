"""Loops found with other proposal settings, over the first frames of the scale benchmark's drive.

    python benchmarks/proposal_variants.py --seed 0 --frames 10000 \\
        --variant "word_proposals=2 image_word_proposals=0" \\
        --variant "word_proposals=2 image_word_proposals=2" \\
        --variant "word_proposals=0 image_word_proposals=2" --out benchmarks/results/proposal_variants_seed0.json

Each variant is the ``large-scale`` preset (``--config``) with its ``KEY=VALUE`` overrides, run by
``scale.py``'s own per-mode runner (``run_mode``, without checkpoints) over the first ``--frames``
frames of the cached drive (``--sequence`` frames long, seed ``--seed``; rendered if missing), in a
child process of its own. A query is found when the loop lies within ``MARGIN`` images of a true
match; a false loop is one accepted away from every true match. Per variant: loop queries, missed,
false, and the median images searched and stage times over the last 1,000 frames (times only
compare between variants run on the same machine, alone).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

from loopclosure.detector import STAGES
from scale import MARGIN, _sequence, cache_path, render_cache, run_mode

ROOT = Path(__file__).resolve().parents[1]


def score(records, gt, frames: int) -> dict:
    """Loop queries, missed and false loops of one run's per-frame records."""
    queries = [i for i in range(frames) if gt.has_loop(i)]

    def right(i: int) -> bool:
        return bool(np.any(np.abs(gt.matches(i) - records["loop"][i]) <= MARGIN))

    loops = [i for i in range(frames) if records["loop"][i] >= 0]
    found = sum(1 for i in loops if gt.has_loop(i) and right(i))
    last = slice(max(0, frames - 1000), frames)
    return {"queries": len(queries), "missed": len(queries) - found,
            "false": sum(1 for i in loops if not (gt.has_loop(i) and right(i))),
            "images_searched_median_last_1000": float(np.median(records["images_searched"][last])),
            "median_ms_last_1000": round(float(np.median(records["wall_ms"][last])), 2),
            "stages_median_ms_last_1000": {k: round(float(np.median(records[k][last])), 2) for k in STAGES}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--sequence", type=int, default=21815, help="frames of the cached drive (scale.py's --sequence)")
    ap.add_argument("--cache", type=Path, default=Path("/tmp/loopclosure-scale-cache"))
    ap.add_argument("--config", default="large-scale")
    ap.add_argument("--variant", action="append", required=True, metavar='"KEY=VALUE ..."')
    ap.add_argument("--worker", nargs=2, metavar=("VARIANT", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "proposal_variants.json")
    args = ap.parse_args()
    path = cache_path(args.cache, args.sequence, args.seed)
    if args.worker:
        variant, out = args.worker
        run_mode(path, args.frames, args.sequence, args.seed, False, "dipvae-r64", "obindex-ivf", Path(out),
                 variant.split(), args.config)
        return
    render_cache(path, args.sequence, args.seed)
    gt = _sequence(args.sequence, args.seed).ground_truth()
    rows = []
    for k, variant in enumerate(args.variant):
        # named by the variant, so that invocations run side by side do not share a records file
        tag = hashlib.sha1(f"{args.config} {variant}".encode()).hexdigest()[:10]
        out = args.cache / f"variant-seed{args.seed}-{args.frames}-{tag}.npz"
        print(f"variant {k + 1}/{len(args.variant)}: {variant}", file=sys.stderr, flush=True)
        subprocess.run([sys.executable, __file__, "--seed", str(args.seed), "--frames", str(args.frames),
                        "--sequence", str(args.sequence), "--cache", str(args.cache), "--config", args.config,
                        "--variant", variant, "--worker", variant, str(out)], check=True)
        rows.append({"variant": variant, **score(np.load(out), gt, args.frames)})
        print(json.dumps(rows[-1]), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    command = "python benchmarks/proposal_variants.py " + shlex.join(sys.argv[1:])  # as given, like scale.py's
    args.out.write_text(json.dumps({"command": command, "config": args.config, "margin": MARGIN, "rows": rows},
                                   indent=2) + "\n")


if __name__ == "__main__":
    main()
