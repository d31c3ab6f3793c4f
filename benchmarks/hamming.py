"""The compiled Hamming searches against faiss's, on the ORB descriptors of a synthetic drive.

    python benchmarks/hamming.py --out benchmarks/results/hamming.json

Times, one thread, the three exact searches the large-scale preset makes per frame:
the assignment of a frame's descriptors to their two nearest of the 1,024 shared words (and to
four, as an index search asks), the mutual matching of two frames (each query's two nearest
and each train descriptor's nearest query: faiss makes a forward search and a backward one of
the matched train descriptors, as the bruteforce matcher did), and checks that both give the
same neighbours. Frames are ORB's 1,000 keypoints on 640x480 frames of the seed-0 drive, pairs
of frames 5 apart (a matched pair) and 2,000 apart (an unrelated one).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

import machine  # benchmarks/machine.py, beside this script

ROOT = Path(__file__).resolve().parents[1]


def _descriptors(frames: int) -> list[np.ndarray]:
    from loopclosure import plugins
    from loopclosure.sim.sequence import SimConfig, SimSequence

    seq = SimSequence(SimConfig(frames=frames, seed=0, width=640, height=480))
    orb = plugins.create("features", "orb")
    step = max(1, frames // 12)
    return [orb.extract(np.asarray(seq[i].image)).descriptors for i in range(0, frames - 5, step)] + \
        [orb.extract(np.asarray(seq[i + 5].image)).descriptors for i in range(0, frames - 5, step)]


def _best_ms(fn, repeats: int) -> float:
    """The fastest of ``repeats`` calls, in ms: the cost with the least interference of a shared host."""
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times) * 1000.0


def _faiss_mutual(queries, codes):
    """The bruteforce matcher's two faiss searches: forward, then the ratio test's survivors back."""
    from loopclosure.hamming import faiss_knn

    dist, nearest = faiss_knn(queries, codes, 2)
    matched = np.unique(nearest[dist[:, 0] < 0.8 * dist[:, 1], 0])
    _, back = faiss_knn(codes[matched], queries, 1)
    return dist, nearest, matched, back[:, 0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=2400, help="frames of the drive the descriptors come from")
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "hamming.json")
    args = ap.parse_args(argv)
    import faiss

    from loopclosure import hamming
    from loopclosure_plugins.indexes.binary_centroids import load_centroids

    if not hamming.compiled():
        print("loopclosure._hamming is not built here: nothing to compare faiss with", file=sys.stderr)
        return 1
    faiss.omp_set_num_threads(1)
    load_before = os.getloadavg()
    frames = _descriptors(args.frames)
    half = len(frames) // 2
    centroids = load_centroids("orb1024")
    rows: dict[str, dict] = {}
    for k in (2, 4):
        compiled = [_best_ms(lambda d=d: hamming.knn(d, centroids, k), args.repeats) for d in frames]
        by_faiss = [_best_ms(lambda d=d: hamming.faiss_knn(d, centroids, k), args.repeats) for d in frames]
        same = all(np.array_equal(hamming.knn(d, centroids, k)[1], hamming.faiss_knn(d, centroids, k)[1]) for d in frames)
        rows[f"shared words, {k} nearest of 1,024"] = {
            "compiled_ms": round(float(np.median(compiled)), 3), "faiss_ms": round(float(np.median(by_faiss)), 3),
            "same_neighbours": same}
    for name, pairs in (("matching a revisit (frames 5 apart)", [(frames[i], frames[half + i]) for i in range(half)]),
                        ("matching unrelated frames", [(frames[i], frames[(i + half // 2) % half]) for i in range(half)])):
        compiled = [_best_ms(lambda a=a, b=b: hamming.mutual_knn(a, b), args.repeats) for a, b in pairs]
        by_faiss = [_best_ms(lambda a=a, b=b: _faiss_mutual(a, b), args.repeats) for a, b in pairs]
        same = True
        for a, b in pairs:
            dist, nearest, nearest_query = hamming.mutual_knn(a, b)
            want_dist, want_nearest, matched, back = _faiss_mutual(a, b)
            same &= np.array_equal(nearest, want_nearest) and np.array_equal(nearest_query[matched], back)
        rows[name] = {"compiled_ms": round(float(np.median(compiled)), 3), "faiss_ms": round(float(np.median(by_faiss)), 3),
                      "same_neighbours": bool(same)}
    result = {"command": "python benchmarks/hamming.py " + " ".join(argv if argv is not None else sys.argv[1:]),
              "descriptors": f"ORB, 1,000 keypoints, {len(frames)} frames of the seed-0 drive (640x480)",
              "timing": f"median over the frames of the fastest of {args.repeats} calls, one thread",
              "searches": rows,
              "machine": {"cpu": machine.cpu(), "platform": platform.platform(), "load_average_before": list(load_before),
                          "load_average_after": list(os.getloadavg())}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    for name, row in rows.items():
        print(f"{name}: {row['compiled_ms']} ms compiled, {row['faiss_ms']} ms faiss, "
              f"same neighbours: {row['same_neighbours']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
