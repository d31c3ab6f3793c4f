"""Recall on every real sequence in ../shared/data, with the default configuration and each shipped descriptor.

    python benchmarks/real_recall.py --features orb xfeat --out benchmarks/results/real_recall.json --table docs/real_recall.md

Sets (each skipped, with the reason, when its folder is absent):

- ``rtabmap``: the 84 RTAB-Map sample images (512x384), 44 loop queries in ``samples_GT.bmp``;
- ``rtabmap-160``: the same images resized to 160x120 (``cv2.resize``, ``INTER_AREA``, written
  losslessly to a temporary folder);
- ``nordland``: two-season Nordland (every 10th frame, 716 frames, enlarged 4x: the loader's
  ``nordland:DIR?step=10&scale=4``), winter revisits summer, ground truth ``tolerance=1``;
- ``kitti07``: the 160 real KITTI 07 frames (1226x370): no revisit, so only time and the loops
  found (every one of them would be false).

Scoring is HTMap's ``PR.m`` with margin 2, as the peer's figures were scored. Each run is the
detector at its own operating point (``precision`` must be exactly 1.0); ``recall_at_100_precision``
sweeps ``t_inliers`` over the candidates' inliers. Per-frame time is the sum of the detector's
stages (median, p95) on this machine, one process, one thread; the peer's figures below were
measured on this machine too (iBoW-LCD, C++, built from its public source, default parameters,
three runs each) and are quoted, not rerun.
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
DATA = ROOT.parent / "shared" / "data"
DESCRIPTORS = ["phog", "dipvae-r64", "dipvae-r128", "netvlad", "netvlad-128", "gem"]
MARGIN = 2

# iBoW-LCD on this machine, same images, same scoring (quoted)
PEER = {
    "rtabmap": {"default": "43/44 (1-4 false loops), ~45 ms/img", "best_threshold": "43/44, 0 false"},
    "rtabmap-160": {"default": "34-36/44, 0 false, ~6 ms/img", "best_threshold": "37-39/44"},
    "kitti07": {"default": "~245 ms/img", "best_threshold": ""},
}


def sets(tmp: Path) -> dict[str, dict]:
    """name -> {source, ground truth, why skipped}; the 160x120 images are written into ``tmp``."""
    import cv2

    rt = DATA / "rtabmap_samples"
    nl = DATA / "nordland_64x32"
    k07 = DATA / "kitti07_image0_0-159"
    out: dict[str, dict] = {}
    if (rt / "samples").is_dir():
        small = tmp / "rtabmap-160"
        small.mkdir()
        for path in sorted((rt / "samples").glob("*.jpg")):
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            cv2.imwrite(str(small / f"{path.stem}.png"), cv2.resize(image, (160, 120), interpolation=cv2.INTER_AREA))
        gt = str(rt / "samples_GT.bmp")
        out["rtabmap"] = {"source": str(rt / "samples"), "gt": gt}
        out["rtabmap-160"] = {"source": str(small), "gt": gt}
    else:
        out["rtabmap"] = out["rtabmap-160"] = {"skipped": f"{rt} is absent"}
    out["nordland"] = ({"source": f"nordland:{nl}?step=10&scale=4", "gt": f"nordland:{nl}?step=10&tolerance=1"}
                       if nl.is_dir() else {"skipped": f"{nl} is absent"})
    out["kitti07"] = {"source": f"kitti:{k07}", "gt": None} if k07.is_dir() else {"skipped": f"{k07} is absent"}
    return out


def measure(name: str, spec: dict, descriptor: str, work: Path, features: str = "orb") -> dict:
    from loopclosure.config import load_config
    from loopclosure.datasets import open_source
    from loopclosure.evaluation.groundtruth import load_ground_truth
    from loopclosure.evaluation.runs import evaluate_run, read_run
    from loopclosure.runner import run, write_run

    import warnings

    from loopclosure.recent import RecentWindowWarning

    config = load_config(None, [f"descriptor.name={descriptor}", f"features.name={features}"])
    source = open_source(spec["source"])
    with warnings.catch_warnings():  # KITTI 07's 16 s lie inside the window by design: said in the table
        warnings.simplefilter("ignore", RecentWindowWarning)
        result = run(source, config)
    folder = work / f"{name}-{descriptor}-{features}"
    summary = write_run(result, config, folder)
    row = {"set": name, "descriptor": descriptor, "features": features, "frames": summary["frames"], "locations": summary["locations"],
           "loops": summary["loops"], "t_nn": summary["t_nn"],
           "per_frame_ms": {k: summary["per_frame_ms"][k] for k in ("median", "p95")},
           "stage_ms": {k: v["median"] for k, v in summary["stage_ms"].items()},
           "locations_searched_per_frame": round(summary["locations_searched_per_frame"], 2)}
    if spec["gt"] is None:  # no revisit: every loop found is a false one
        row.update(false_loops=summary["loops"], precision=None if not summary["loops"] else 0.0)
        return row
    ev = evaluate_run(read_run(folder), load_ground_truth(spec["gt"]), margin=MARGIN)
    row.update(queries_with_loops=ev["ground_truth_queries_with_loops"], found=ev["tp"], false_loops=ev["fp"],
               precision=ev["precision"], recall=round(ev["recall"], 4),
               recall_at_100_precision=round(ev["recall_at_100_precision"], 4),
               fplc_per_frame=round(ev.get("fplc_per_frame", 0.0), 2))
    return row


def table(rows: list[dict], skipped: dict[str, str]) -> str:
    lines = ["| set | descriptor | features | loop queries found | false loops | locations | ms/frame median | p95 | iBoW-LCD (quoted) |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        found = f"{r['found']}/{r['queries_with_loops']}" if "found" in r else "no revisit"
        peer = PEER.get(r["set"], {}).get("default", "") if (r["descriptor"], r["features"]) == ("phog", "orb") else ""
        lines.append(f"| {r['set']} | {r['descriptor']} | {r['features']} | {found} | {r['false_loops']} | {r['locations']} | "
                     f"{r['per_frame_ms']['median']:.1f} | {r['per_frame_ms']['p95']:.1f} | {peer} |")
    for name, why in skipped.items():
        lines.append(f"| {name} | (skipped: {why}) | | | | | | | |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "real_recall.json")
    ap.add_argument("--table", type=Path, default=None, help="also write the markdown table here")
    ap.add_argument("--sets", nargs="+", default=None, help="only these sets (rtabmap rtabmap-160 nordland kitti07)")
    ap.add_argument("--descriptors", nargs="+", default=DESCRIPTORS)
    ap.add_argument("--features", nargs="+", default=["orb"],
                    help="local features; each extra one runs with phog only (e.g. --features orb xfeat)")
    args = ap.parse_args(argv)
    # one thread for torch as for faiss: the figures are per-core costs, and more threads than free
    # cores make torch's OpenMP workers spin (ten times slower per frame on a loaded machine)
    os.environ.setdefault("LOOPCLOSURE_TORCH_THREADS", "1")

    from loopclosure.io import atomic_write_text

    rows, skipped = [], {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for name, spec in sets(tmp).items():
            if args.sets and name not in args.sets:
                continue
            if "skipped" in spec:
                skipped[name] = spec["skipped"]
                print(f"{name}: skipped ({spec['skipped']})", file=sys.stderr)
                continue
            runs = [(d, "orb") for d in args.descriptors if "orb" in args.features]
            runs += [("phog", f) for f in args.features if f != "orb"]
            for descriptor, features in runs:
                row = measure(name, spec, descriptor, tmp, features)
                rows.append(row)
                found = f"{row['found']}/{row['queries_with_loops']}" if "found" in row else "-"
                print(f"{name:12s} {descriptor:12s} {features:6s} found {found:6s} false {row['false_loops']:2d} "
                      f"locations {row['locations']:4d} {row['per_frame_ms']['median']:6.1f} ms/frame",
                      file=sys.stderr, flush=True)
    result = {"benchmark": "real_recall", "margin": MARGIN, "machine": platform.processor() or platform.machine(),
              "runtime_s": round(time.perf_counter() - t0, 1), "rows": rows, "skipped": skipped, "peer_quoted": PEER}
    atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
    text = table(rows, skipped)
    if args.table:
        features = f"--features {' '.join(args.features)} " if args.features != ["orb"] else ""
        atomic_write_text(args.table, "# Recall on the real sequences\n\nWritten by `python benchmarks/real_recall.py "
                          f"{features}--table {args.table}`; HTMap's PR.m scoring, margin {MARGIN}; the default "
                          "configuration with each shipped descriptor (ORB features), and with PHOG for each other "
                          "local feature. iBoW-LCD's figures were measured on the same machine and are quoted.\n\n"
                          + text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
