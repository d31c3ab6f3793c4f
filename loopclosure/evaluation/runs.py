"""A run folder as the evaluation reads it, and its full evaluation (``eval.json``).

A folder written by ``loopclosure run`` holds loops.txt, frames.jsonl, img2loc.txt, summary.json
and config.yaml; a folder from another system may hold nothing but loops.txt, and is scored by
the same code (the location metrics and the PR curve then need what it lacks and are left out).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..detector import STAGES
from ..errors import InputError
from ..io import parse_loops
from ..groundtruth.loops import GroundTruth
from .metrics import evaluate_loops, false_positive_location_candidates, pr_curve


@dataclass
class RunRecord:
    root: Path
    loops: list[list[int]]
    frames: list[dict] | None = None
    image_location: np.ndarray | None = None  # frame -> location (-1 when skipped)
    summary: dict | None = None
    config: dict | None = None

    @property
    def n(self) -> int:
        return len(self.frames) if self.frames is not None else len(self.loops)


def read_run(run_dir: str | Path) -> RunRecord:
    import yaml

    root = Path(run_dir)
    loops_file = root / "loops.txt"
    if not loops_file.is_file():
        raise InputError(f"{root}: no loops.txt (not a run folder)")
    record = RunRecord(root, parse_loops(loops_file.read_text()))
    frames_file = root / "frames.jsonl"
    if frames_file.is_file():
        try:
            record.frames = [json.loads(line) for line in frames_file.read_text().splitlines() if line.strip()]
        except json.JSONDecodeError as exc:
            raise InputError(f"{frames_file}: not JSON lines ({exc})") from None
    img2loc = root / "img2loc.txt"
    if img2loc.is_file():
        pairs = np.loadtxt(img2loc, dtype=np.int64, ndmin=2)
        loc = np.full(int(pairs[:, 0].max()) + 1 if pairs.size else 0, -1, dtype=np.int64)
        if pairs.size:
            loc[pairs[:, 0]] = pairs[:, 1]
        record.image_location = loc
    if (root / "summary.json").is_file():
        record.summary = json.loads((root / "summary.json").read_text())
    if (root / "config.yaml").is_file():
        record.config = yaml.safe_load((root / "config.yaml").read_text())
    return record


def length_mismatch(frames: int, gt: GroundTruth, run: str) -> str | None:
    """What is wrong when a run and its ground truth cover different numbers of images; None when they agree.

    A ground truth of another length is nearly always another sequence's (or another ``step``'s):
    scored anyway, its loops fall on the wrong images and precision looks like 0.
    """
    if frames == gt.n:
        return None
    return f"{run} has {frames} frames but the ground truth {gt.source or '(unnamed)'} has {gt.n} images"


def evaluate_run(record: RunRecord, gt: GroundTruth, margin: int = 10, htmap_window: bool = False,
                 prefix: bool = False) -> dict:
    """Precision/recall (and TP/FP/TN/FN) of the run's loops; and, when the run recorded them, recall at
    100% precision over t_inliers, FPLC, locations searched per frame and runtime per stage.

    The ground truth must cover exactly the run's frames; with ``prefix`` a longer one is cut to the
    run's length, for a run over the first frames of a sequence (the result says so).
    """
    problem = length_mismatch(record.n, gt, str(record.root))
    if problem and prefix and gt.n > record.n:
        gt = gt.first(record.n)
    elif problem:
        hint = (f"; if the run covers the first {record.n} images of that sequence, score them with --prefix"
                if gt.n > record.n else "")
        raise InputError(problem + hint)
    loops = record.loops + [[] for _ in range(max(0, record.n - len(record.loops)))]
    counts = evaluate_loops(loops, gt, margin, htmap_window)
    out: dict = {"run": str(record.root), "ground_truth": gt.source, "margin": margin, "queries": len(loops),
                 "ground_truth_prefix": bool(problem),
                 "ground_truth_images": gt.n, "ground_truth_queries_with_loops": gt.queries_with_loops(),
                 **counts.as_dict()}
    if record.frames is not None:
        f = record.frames
        curve = pr_curve([r.get("candidate") for r in f], [int(r.get("candidate_inliers") or 0) for r in f],
                         gt, margin, htmap_window)
        best, threshold = curve.recall_at_full_precision()
        out["recall_at_100_precision"] = best
        out["t_inliers_at_100_precision"] = threshold
        out["pr_curve"] = curve.rows()
        searched = np.array([len(r.get("candidate_locations") or []) for r in f], dtype=float)
        out["locations_searched_per_frame"] = float(searched.mean()) if searched.size else 0.0
        out["runtime"] = runtime_breakdown(f)
    if record.frames is not None and record.image_location is not None:
        fplc = false_positive_location_candidates([r.get("candidate_locations") or [] for r in record.frames],
                                                  record.image_location, gt)
        out["fplc"] = int(fplc.sum())
        out["fplc_per_frame"] = float(fplc.mean()) if fplc.size else 0.0
    if record.summary is not None:
        out["locations"] = record.summary.get("locations")
        out["runtime_s"] = record.summary.get("runtime_s")
    return out


def runtime_breakdown(frames: list[dict]) -> dict:
    """Total and mean per-frame milliseconds of each stage, and of whole frames."""
    used = [r.get("timings_ms") or {} for r in frames if not r.get("skipped")]
    stages = {s: {"total_ms": round(float(sum(t.get(s, 0.0) for t in used)), 3),
                  "mean_ms": round(float(np.mean([t.get(s, 0.0) for t in used])) if used else 0.0, 3)}
              for s in STAGES}
    per_frame = [sum(t.values()) for t in used]
    return {"stages": stages, "total_ms": round(float(sum(per_frame)), 3),
            "per_frame_mean_ms": round(float(np.mean(per_frame)), 3) if per_frame else 0.0}
