"""Where the image words rank a loop query's true place: by fine words alone, and with signatures.

    python benchmarks/image_word_ranks.py --seed 0 --max-hamming none 12 16 20 \\
        --out benchmarks/results/image_word_ranks_seed0.json

It reads what ``benchmarks/scale.py`` left in its cache for the drive (``--seed``, ``--sequence``
frames): the hierarchy's map at its last frame (``--map``: the ``large-scale`` preset's run with
two candidates, kept by ``--load-at``) and the per-frame records of that run and of the flat
search (``--hierarchy``, ``--flat``). From the map's stored words and descriptors it builds the
image words of every image once per ``--max-hamming`` value (``none``: every shared fine word
counts), admits the images as the detector would (those at least ``RECENT`` frames old), and for
each loop query ranks every location by its best image's score (``ImageWords.scores``, each
descriptor's own fine word, as ``image_word_assignments: 1``). A query's rank is that of the best
location holding a true match (the ground truth's matches, no margin), ``None`` where no location
does yet. Counted per query set: the queries whose true place ranks first or second (the two
image word proposals of the preset) and in the first five.

The sets: loop queries the flat search found and the hierarchy missed; every query the hierarchy
missed; and ``--sample`` queries the hierarchy found (seeded), to see that signatures do not rank
its own finds lower. A query is found when its loop lies within ``MARGIN`` images of a true match.
No time is measured (about a minute for two values on this machine, the map load included).
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np

from scale import MARGIN, _sequence

ROOT = Path(__file__).resolve().parents[1]
RECENT = 200  # the recent window at 10 Hz: images younger than 20 s are never candidates
PRESET_RUN = "hierarchy-seed{seed}-dipvae-r64-auto-large-scale-verify_candidates=2-{n}-of-{n}"
FLAT_RUN = "flat-seed{seed}-dipvae-r64-auto-large-scale-verify_candidates=2-{n}-of-{n}"


def query_sets(hierarchy, flat, gt, frames: int, sample: int, seed: int) -> dict[str, list[int]]:
    def found(rec, i: int) -> bool:
        return rec["loop"][i] >= 0 and bool(np.any(np.abs(gt.matches(i) - rec["loop"][i]) <= MARGIN))

    queries = [i for i in range(frames) if gt.has_loop(i)]
    missed = [i for i in queries if not found(hierarchy, i)]
    kept = sorted(set(queries) - set(missed))
    rng = np.random.default_rng(seed)
    return {"found by flat, missed by the hierarchy": [i for i in missed if found(flat, i)],
            "missed by the hierarchy": missed,
            f"found by the hierarchy (a sample of {sample})": sorted(rng.choice(kept, sample, replace=False).tolist())}


def ranks(det, gt, queries: list[int], max_hamming: int | None) -> dict[int, int | None]:
    """Each query's best rank of a location holding a true match, the images admitted as the detector does."""
    from loopclosure.image_words import ImageWords

    words = det.image_features.words
    iw = ImageWords(det.image_words.vocabulary_size, max_hamming=max_hamming)
    location = np.asarray(det.map.image_location)
    for image, loc in enumerate(location):
        iw.add(int(loc), words(image), det.image_features[image].descriptors)
    out = {}
    for i in sorted(queries):
        eligible = max(0, i - RECENT)
        iw.admit(eligible)
        truth = {int(location[m]) for m in gt.matches(i) if m < eligible}
        if not truth:
            out[i] = None
            continue
        best = np.zeros(int(location.max()) + 1)
        np.maximum.at(best, location[:eligible], iw.scores(words(i), det.image_features[i].descriptors))
        order = np.argsort(-best, kind="stable")
        rank = np.empty_like(order)
        rank[order] = np.arange(order.size)
        out[i] = int(min(rank[loc] for loc in truth))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sequence", type=int, default=21815)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/loopclosure-scale-cache"))
    ap.add_argument("--map", type=Path, help="the map folder (default: the preset's run kept at its last frame)")
    ap.add_argument("--hierarchy", type=Path, help="the hierarchy's records (default: that run's)")
    ap.add_argument("--flat", type=Path, help="the flat search's records (default: its run with two candidates)")
    ap.add_argument("--max-hamming", nargs="+", default=["none", "12"], metavar="BITS")
    ap.add_argument("--sample", type=int, default=400)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "image_word_ranks.json")
    args = ap.parse_args()
    from loopclosure.config import load_config
    from loopclosure.persistence import load_map

    n = args.sequence
    run = args.cache / PRESET_RUN.format(seed=args.seed, n=n)
    paths = {"map": args.map or run.with_suffix(f".{n}.lcmap"), "hierarchy": args.hierarchy or run.with_suffix(".npz"),
             "flat": args.flat or (args.cache / FLAT_RUN.format(seed=args.seed, n=n)).with_suffix(".npz")}
    for what, path in paths.items():
        if not path.exists():
            sys.exit(f"error: {path} ({what}) is missing: run benchmarks/scale.py for seed {args.seed} first "
                     "(docs/scale.md gives the commands)")
    det, _ = load_map(paths["map"], load_config("large-scale", ["descriptor.name=dipvae-r64"]), fps=10.0)
    gt = _sequence(n, args.seed).ground_truth()
    sets = query_sets(np.load(paths["hierarchy"]), np.load(paths["flat"]), gt, len(det), args.sample, args.seed)
    rows = []
    for value in args.max_hamming:
        max_hamming = None if value.lower() == "none" else int(value)
        print(f"max_hamming {value}", file=sys.stderr, flush=True)
        got = ranks(det, gt, sorted(set().union(*sets.values())), max_hamming)
        for name, queries in sets.items():
            ranked = [got[i] for i in queries if got[i] is not None]
            rows.append({"max_hamming": max_hamming, "queries": name, "count": len(queries), "ranked": len(ranked),
                         "first_or_second": sum(r < 2 for r in ranked), "first_five": sum(r < 5 for r in ranked)})
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"command": "python benchmarks/image_word_ranks.py " + shlex.join(sys.argv[1:]),
                                    "inputs": {k: str(v) for k, v in paths.items()}, "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
