"""Each location's nearest image by numpy's passes, the compiled pass, and the half-precision bounds.

    python benchmarks/nearest_images.py /tmp/loopclosure-scale-cache/hierarchy-seed7-dipvae-r64-auto-large-scale-50000-of-50000.50000.lcmap \\
        --out benchmarks/results/nearest_images_seed7.json

The map's image descriptors (a map that ``scale.py`` saved) are appended to three stores of
image descriptors: one with ``loopclosure._nearest`` hidden (numpy's six passes), one with its
one-pass loop, one with its two stages (rows bounded in half precision first, where the CPU has
F16C). Each of ``--queries`` images among the map's last 2,000 is a query against the images
older than it by 300 (30 s at 10 Hz, too recent to be candidates), ``--repeats`` times, each way
over every query before the next way: the median time of each, one thread, alone; and whether all
three give the same floats.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from loopclosure import locations
from loopclosure.locations import ImageDescriptors
from loopclosure.persistence import load_map

import machine  # benchmarks/machine.py, beside this script

RECENT = 300


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("map", type=Path, help="a map folder (.lcmap) whose detector compares nearest images")
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    if locations._nearest is None:
        ap.error("loopclosure._nearest is not built here: reinstall the package with a C compiler")
    det, _ = load_map(args.map, fps=10.0)
    stored = det.map.images
    if stored is None:
        ap.error(f"{args.map}: its detector compares location descriptors, not nearest images")
    n, count = stored.n, len(det.map)

    def filled() -> ImageDescriptors:
        images = ImageDescriptors(stored.metric)
        for i in range(n):
            images.append(stored._rows[i], int(stored.location[i]))
        return images

    compiled = locations._nearest
    locations._nearest = None
    ways = {"numpy": filled()}
    locations._nearest = compiled
    ways["one_pass"], ways["half_precision_bounds"] = filled(), filled()
    ways["one_pass"]._halves = False
    if not ways["half_precision_bounds"]._halves:
        del ways["half_precision_bounds"]  # this CPU has no F16C, or the metric is not Euclidean
    queries = np.linspace(max(RECENT + 1, n - 2000), n - 1, args.queries).astype(int)
    times = {name: [] for name in ways}
    found = {name: [] for name in ways}
    for name, images in ways.items():  # each way over every query in turn, so none evicts another's rows
        locations._nearest = None if name == "numpy" else compiled
        for q in queries:
            for _ in range(args.repeats):
                t = time.perf_counter()
                d = images.nearest_per_location(stored._rows[q], q - RECENT, count)
                times[name].append((time.perf_counter() - t) * 1e3)
            found[name].append(d)
    locations._nearest = compiled
    same = {name: sum(bool(np.array_equal(a, b)) for a, b in zip(found[name], found["numpy"]))
            for name in ways if name != "numpy"}
    result = {"command": "python benchmarks/nearest_images.py " + " ".join(sys.argv[1:]), "machine": machine.cpu(),
              "images": n, "dimensions": int(stored._rows.shape[1]), "metric": stored.metric, "locations": count,
              "runs": len(stored._run_starts), "queries": len(queries),
              **{f"{name}_ms_median": round(float(np.median(v)), 3) for name, v in times.items()},
              **{f"{name}_same_floats_as_numpy": f"{k} of {len(queries)}" for name, k in same.items()}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
