"""Why the hierarchy misses a loop: for each missed ground-truth query, was its place searched, and if not, how far down did the proposals rank it?

    python benchmarks/scale_misses.py --frames 10000 --config large-scale \\
        --out benchmarks/results/scale_misses_seed0.json

The detector runs, one frame at a time, over the first ``--frames`` frames of the drive that
``benchmarks/scale.py`` renders (the same raw frame cache, ``--sequence`` frames long, seed
``--seed``; rendered here if it is missing). Before each frame is processed, every location is
ranked as the proposals rank them: by the distance of the frame's global descriptor to the
location's nearest old-enough image, and by the cosine of the bags of shared words (with
``detector.word_proposals``). A query the detector misses (no loop within ``MARGIN`` images of a
true match) is then one of:

- ``searched``: a true match's location was among the searched ones, and verification found no
  loop there: the candidate was right but had too few inliers, the candidate was another image,
  or a wrong loop was accepted;
- ``not_searched``: no location of a true match was searched; its best rank by descriptor and
  by words is counted in buckets (0-9, 10-49, 50 and more, none).

Only what the detector does is timed by ``scale.py``; this script measures no time.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np

from scale import MARGIN, _sequence, cache_path, make_config, read_frame, render_cache

ROOT = Path(__file__).resolve().parents[1]
RANK_BUCKETS = ((0, 10, "0-9"), (10, 50, "10-49"), (50, None, "50+"))


def bucket(rank: int | None) -> str:
    if rank is None:
        return "none"
    return next(name for lo, hi, name in RANK_BUCKETS if rank >= lo and (hi is None or rank < hi))


def best_rank(order: np.ndarray | list[int], locations: set[int]) -> int | None:
    """The best position in ``order`` of any of ``locations`` (None: none is ranked)."""
    where = [i for i, loc in enumerate(order) if int(loc) in locations]
    return where[0] if where else None


def run(frames: int, sequence: int, seed: int, cache: Path, config: str | None, overrides: list[str]) -> dict:
    from loopclosure.detector import LoopDetector
    from loopclosure.types import Frame

    path = cache_path(cache, sequence, seed)
    render_cache(path, sequence, seed)
    gt = _sequence(sequence, seed).ground_truth()
    det = LoopDetector(make_config("dipvae-r64", "obindex-ivf", False, overrides, config), fps=10.0)
    found, missed = 0, []
    with open(path, "rb") as fh:
        for i in range(frames):
            frame = Frame(index=i, image=read_frame(fh, i), name=f"{i:06d}")
            described = det.describe(frame)
            # the rankings the proposals see, taken before the frame changes the map
            eligible = det._eligible(frame)
            truth = gt.matches(i)
            truth = truth[truth < eligible]
            places = {int(det.map.image_location[j]) for j in truth}
            desc_rank = word_rank = None
            if places and described.skipped is None and len(det.map):
                d = det.map.nearest_image_distances(described.descriptor, eligible)
                order = np.argsort(d, kind="stable")
                desc_rank = best_rank(order[np.isfinite(d[order])], places)
                if det.words is not None:
                    det.words.admit(eligible)
                    words = det._word_source.shared_words(described.features.descriptors)
                    word_rank = best_rank(det.words.most_similar(words, len(det.map)), places)
            r = det.process(frame, described=described)
            if (i + 1) % 1000 == 0:
                print(f"{i + 1}/{frames}: {found} found, {len(missed)} missed", file=sys.stderr, flush=True)
            if not gt.has_loop(i):
                continue
            if r.loop is not None and np.any(np.abs(gt.matches(i) - r.loop.match) <= MARGIN):
                found += 1
                continue
            candidate_right = r.candidate is not None and bool(np.any(np.abs(gt.matches(i) - r.candidate) <= MARGIN))
            searched = bool(places & set(r.candidate_locations))
            if not searched:
                kind = "not_searched"
            elif r.loop is not None:
                kind = "wrong_loop"
            elif candidate_right:
                kind = "right_candidate_too_few_inliers"
            else:
                kind = "other_candidate" if r.candidate is not None else "no_candidate"
            missed.append({"frame": i, "kind": kind, "candidate": None if r.candidate is None else int(r.candidate), "inliers": int(r.candidate_inliers or 0),
                           "descriptor_rank": desc_rank, "word_rank": word_rank, "locations": len(det.map)})
    not_searched = [m for m in missed if m["kind"] == "not_searched"]
    return {
        "queries": found + len(missed), "found": found, "missed": len(missed),
        "missed_by_kind": dict(collections.Counter(m["kind"] for m in missed).most_common()),
        "not_searched_descriptor_rank": dict(collections.Counter(bucket(m["descriptor_rank"]) for m in not_searched)),
        "not_searched_word_rank": dict(collections.Counter(bucket(m["word_rank"]) for m in not_searched)),
        "not_searched_either_rank_under_10": sum(
            1 for m in not_searched if any(r is not None and r < 10 for r in (m["descriptor_rank"], m["word_rank"]))),
        "rows": missed,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=10000)
    ap.add_argument("--sequence", type=int, default=21815, help="frames of the cached drive (scale.py's --sequence)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cache", type=Path, default=Path("/tmp/loopclosure-scale-cache"))
    ap.add_argument("--config", default="large-scale")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "scale_misses.json")
    args = ap.parse_args()
    if args.frames > args.sequence:
        ap.error(f"--frames {args.frames} is more than the drive's --sequence {args.sequence}")
    result = {"command": "python benchmarks/scale_misses.py " + " ".join(sys.argv[1:]), "seed": args.seed,
              "frames": args.frames, "sequence": args.sequence, "config": args.config, "margin": MARGIN,
              **run(args.frames, args.sequence, args.seed, args.cache, args.config, args.overrides)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(args.out)
    print(json.dumps({k: v for k, v in result.items() if k != "rows"}, indent=1))


if __name__ == "__main__":
    main()
