"""What separates true from wrong pairs in verification: inliers and the share of the matches they are, on every pair.

    python benchmarks/verification_pairs.py --features xfeat --out benchmarks/results/verification_pairs.json

Every pair of the RTAB-Map sample images (``../shared/data/rtabmap_samples``) more than four images
apart is matched and verified as the detector does (the features plugin's defaults, its ``auto``
matcher, ratio 0.8, MAGSAC fundamental matrix at 0.3% of the diagonal), at 512x384 and resized to
160x120. A pair is true where the ground truth says so, and wrong where the ground truth has no
match within two images of it and the two are at least ten images apart (nearer ones are often the
same place seen from the same run, which the detector's recent window never offers). For each
size: the inliers and inlier shares of both, and, for each share, the most inliers a wrong pair
reached with at least that share: the count a loop accepted on that share needs to stay above.
About 2.5 minutes per size for XFeat on one core.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data" / "rtabmap_samples"
SHARES = (0.55, 0.6, 0.65, 0.7, 0.75)


def verify_all(features: str, size: tuple[int, int] | None) -> list[dict]:
    import cv2

    from loopclosure import plugins
    from loopclosure.detector import resolve_plugin_name
    from loopclosure.groundtruth.loops import read_bmp
    from loopclosure.verify import epipolar_threshold, verify_epipolar

    truth = read_bmp(DATA / "samples_GT.bmp").matrix.toarray()
    extractor = plugins.create("features", features)
    matcher = plugins.create("matcher", resolve_plugin_name("matcher", "auto", extractor.descriptor_kind))
    paths = sorted((DATA / "samples").glob("*.jpg"), key=lambda p: int(p.stem))
    images = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths]
    if size is not None:
        images = [cv2.resize(g, size, interpolation=cv2.INTER_AREA) for g in images]
    feats = [extractor.extract(g) for g in images]
    threshold = epipolar_threshold(None, images[0].shape)
    pairs = []
    for i in range(len(images)):
        for j in range(i - 4):
            v = verify_epipolar(feats[i], feats[j], matcher, 0.8, threshold)
            near = bool(truth[i, max(0, j - 2):j + 3].any())
            pairs.append({"query": i, "match": j, "true": bool(truth[i, j]), "wrong": not near and i - j >= 10,
                          "inliers": v.inliers, "matches": v.matches})
    return pairs


def summary(pairs: list[dict]) -> dict:
    true = [p for p in pairs if p["true"]]
    wrong = [p for p in pairs if p["wrong"]]

    def share(p: dict) -> float:
        return p["inliers"] / p["matches"] if p["matches"] else 0.0

    out = {"true_pairs": len(true), "wrong_pairs": len(wrong),
           "true_inliers_median": float(np.median([p["inliers"] for p in true])),
           "wrong_inliers_most": max(p["inliers"] for p in wrong),
           "true_share_median": round(float(np.median([share(p) for p in true])), 3),
           "wrong_share_most_with_60_inliers": round(max((share(p) for p in wrong if p["inliers"] >= 60),
                                                         default=0.0), 3),
           "by_share": []}
    for s in SHARES:
        out["by_share"].append({"share": s,
                                "wrong_most_inliers": max((p["inliers"] for p in wrong if share(p) >= s), default=0),
                                "true_pairs": sum(1 for p in true if share(p) >= s),
                                "true_pairs_with_100_inliers": sum(1 for p in true if share(p) >= s
                                                                   and p["inliers"] >= 100)})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--features", default="xfeat")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "verification_pairs.json")
    args = ap.parse_args(argv)
    if not (DATA / "samples_GT.bmp").is_file():
        print(f"error: {DATA}: the RTAB-Map samples are not there", file=sys.stderr)
        return 1
    os.environ.setdefault("LOOPCLOSURE_TORCH_THREADS", "1")

    from loopclosure.io import atomic_write_text

    result = {"benchmark": "verification_pairs", "features": args.features, "sizes": {}}
    for name, size in (("512x384", None), ("160x120", (160, 120))):
        result["sizes"][name] = summary(verify_all(args.features, size))
        s = result["sizes"][name]
        print(f"{name}: true pairs {s['true_pairs']} median {s['true_inliers_median']:.0f} inliers "
              f"(share {s['true_share_median']}); wrong pairs {s['wrong_pairs']} at most {s['wrong_inliers_most']}, "
              f"share at most {s['wrong_share_most_with_60_inliers']} with 60 or more", file=sys.stderr, flush=True)
    atomic_write_text(args.out, json.dumps(result, indent=2) + "\n")
    lines = ["| size | inlier share at least | wrong pairs' most inliers | true pairs | of them with 100 inliers |",
             "|---|---|---|---|---|"]
    for name, s in result["sizes"].items():
        for row in s["by_share"]:
            lines.append(f"| {name} | {row['share']} | {row['wrong_most_inliers']} | {row['true_pairs']} | "
                         f"{row['true_pairs_with_100_inliers']} |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
