"""The HNSW graph of the image descriptors against the exact search, on a map that scale.py saved.

    python benchmarks/image_graph.py /tmp/loopclosure-scale-cache/hierarchy-seed0-dipvae-r64-auto-large-scale-50000-of-50000.50000.lcmap \\
        --out benchmarks/results/image_graph_seed0.json

The map's image descriptors are inserted into a graph (``loopclosure/image_graph.py``) one at a
time, as a run inserts them; then each of ``--queries`` images among the map's last 2,000 is
a query, with the 300 images before it too recent to be candidates (30 s at 10 Hz). For each, the
``--limit`` locations whose nearest images are nearest, by the graph and by the distance to every
image: how often the two agree, and the time of each (one thread, alone; the insertion time here
is with the graph hot in cache, where the detector's is not).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from loopclosure.locations import ImageDescriptors
from loopclosure.persistence import load_map

import machine  # benchmarks/machine.py, beside this script

RECENT = 300


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("map", type=Path, help="a map folder (.lcmap) whose detector compares nearest images")
    ap.add_argument("--queries", type=int, default=400)
    ap.add_argument("--limit", type=int, default=3)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    det, _ = load_map(args.map, fps=10.0)
    stored = det.map.images
    if stored is None:
        ap.error(f"{args.map}: its detector compares location descriptors, not nearest images")
    n, locations = stored.n, len(det.map)
    exact, graph = ImageDescriptors(stored.metric, "exact"), ImageDescriptors(stored.metric, "hnsw")
    seconds = {}
    for name, images in (("exact", exact), ("graph", graph)):
        t0 = time.perf_counter()
        for i in range(n):
            images.append(stored._rows[i], int(stored.location[i]))
        seconds[name] = time.perf_counter() - t0
    insert_ms = (seconds["graph"] - seconds["exact"]) / n * 1e3  # what the graph adds to keeping the rows
    queries = np.linspace(max(RECENT + 1, n - 2000), n - 1, args.queries).astype(int)
    same = top = 0
    times = {"graph": [], "exact": []}
    for q in queries:
        g = stored._rows[q]
        found = {}
        for name, images in (("graph", graph), ("exact", exact)):
            t = time.perf_counter()
            found[name] = images.nearest_locations(g, q - RECENT, locations, args.limit)
            times[name].append((time.perf_counter() - t) * 1e3)
        same += found["graph"] == found["exact"]
        top += bool(found["exact"]) and found["graph"][:1] == found["exact"][:1]
    result = {"command": "python benchmarks/image_graph.py " + " ".join(sys.argv[1:]), "machine": machine.cpu(),
              "images": n, "locations": locations, "queries": len(queries), "limit": args.limit,
              "same_locations": same, "same_nearest_location": top, "insert_ms_per_image": round(insert_ms, 4),
              **{f"{name}_ms_median": round(float(np.median(v)), 3) for name, v in times.items()}}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
