"""Loop-closure metrics as the HTMap (``PR.m``) and iBoW-LCD evaluations define them.

For each query image i (one row of the loop file): a detection is its *first* listed match j.
A detection is a true positive when the ground truth of i has a positive within [j - m, j + m]
(the margin m absorbs the ground truth's coarse extent); otherwise a false positive, whether or
not i has loops elsewhere. Without a detection, i is a false negative when its ground-truth row
has any positive, else a true negative. Precision = TP / (TP + FP), recall = TP / (TP + FN).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Sequence

import numpy as np

from ..errors import InputError
from ..groundtruth.loops import GroundTruth

# PR.m's window is loop_candidate-m : loop_candidate+(m+1) (1-based, inclusive), one wider above
# than the documented [j - m, j + m]; htmap_window=True reproduces that exactly.


@dataclass(frozen=True)
class Counts:
    tp: int
    fp: int
    tn: int
    fn: int

    @property
    def precision(self) -> float | None:
        """TP / (TP + FP); None when nothing was detected (PR.m gives NaN)."""
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else None

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0

    def as_dict(self) -> dict:
        return {"precision": self.precision, "recall": self.recall, **asdict(self)}


def _check_size(n_queries: int, gt: GroundTruth) -> None:
    if n_queries > gt.n:
        raise InputError(f"{n_queries} query images but the ground truth {gt.source or ''} covers only {gt.n}: "
                         "wrong ground truth, or a subsampled run (add ?step=K to the ground truth)")


def detection_hits(detections: Sequence[int | None], gt: GroundTruth, margin: int = 10,
                   htmap_window: bool = False) -> np.ndarray:
    """Per query: whether its detection j (None = no detection) has a ground-truth positive within the margin."""
    _check_size(len(detections), gt)
    upper = margin + (1 if htmap_window else 0)
    return np.array([j is not None and gt.any_within(i, j - margin, j + upper) for i, j in enumerate(detections)],
                    dtype=bool)


def has_loops(gt: GroundTruth, n_queries: int) -> np.ndarray:
    return np.diff(gt.matrix.indptr)[:n_queries] > 0


def evaluate_loops(loops: Sequence[Sequence[int]], gt: GroundTruth, margin: int = 10,
                   htmap_window: bool = False) -> Counts:
    """TP/FP/TN/FN of a loop file (row i = the matches of query i; only the first one counts)."""
    detections = [int(row[0]) if len(row) else None for row in loops]
    hits = detection_hits(detections, gt, margin, htmap_window)
    detected = np.array([d is not None for d in detections], dtype=bool)
    positive = has_loops(gt, len(detections))
    return Counts(tp=int(np.sum(detected & hits)), fp=int(np.sum(detected & ~hits)),
                  tn=int(np.sum(~detected & ~positive)), fn=int(np.sum(~detected & positive)))


@dataclass(frozen=True)
class PRCurve:
    """Counts at each inlier threshold (a query is detected when its candidate has >= t inliers)."""

    thresholds: np.ndarray
    tp: np.ndarray
    fp: np.ndarray
    tn: np.ndarray
    fn: np.ndarray

    @property
    def precision(self) -> np.ndarray:
        det = self.tp + self.fp
        return np.where(det > 0, self.tp / np.maximum(det, 1), np.nan)

    @property
    def recall(self) -> np.ndarray:
        pos = self.tp + self.fn
        return np.where(pos > 0, self.tp / np.maximum(pos, 1), 0.0)

    def recall_at_full_precision(self) -> tuple[float, int | None]:
        """The best recall with zero false positives, and the smallest threshold that gives it
        (None when no threshold detects a true loop without a false one)."""
        ok = self.fp == 0
        if not ok.any():
            return 0.0, None
        rec = np.where(ok, self.recall, -1.0)
        best = float(rec.max())
        if best <= 0.0:  # only "detect nothing" is free of false positives: no threshold to recommend
            return 0.0, None
        k = int(np.flatnonzero(rec == best)[0])  # thresholds ascend: the least strict one
        return best, int(self.thresholds[k])

    def rows(self) -> list[dict]:
        p = self.precision
        return [{"t_inliers": int(t), "tp": int(a), "fp": int(b), "tn": int(c), "fn": int(d),
                 "precision": None if np.isnan(pp) else float(pp), "recall": float(r)}
                for t, a, b, c, d, pp, r in zip(self.thresholds, self.tp, self.fp, self.tn, self.fn, p, self.recall)]


def pr_curve(candidates: Sequence[int | None], inliers: Sequence[int], gt: GroundTruth, margin: int = 10,
             htmap_window: bool = False) -> PRCurve:
    """The PR curve of one run from each query's best candidate and its inlier count.

    Every threshold among the recorded inlier counts (plus one above the largest, where nothing is
    detected) is evaluated at once, so a single run yields the whole curve.
    """
    inl = np.asarray(inliers, dtype=np.int64)
    cand = list(candidates)
    hits = detection_hits(cand, gt, margin, htmap_window)
    has_cand = np.array([c is not None for c in cand], dtype=bool)
    positive = has_loops(gt, len(cand))
    thresholds = np.unique(np.concatenate([inl[has_cand], [int(inl.max(initial=0)) + 1]]))
    thresholds = thresholds[thresholds > 0]
    detected = has_cand[None, :] & (inl[None, :] >= thresholds[:, None])
    tp = np.sum(detected & hits, axis=1)
    fp = np.sum(detected & ~hits, axis=1)
    tn = np.sum(~detected & ~positive, axis=1)
    fn = np.sum(~detected & positive, axis=1)
    return PRCurve(thresholds, tp, fp, tn, fn)


def false_positive_location_candidates(candidate_locations: Sequence[Sequence[int]], image_location: np.ndarray,
                                       gt: GroundTruth) -> np.ndarray:
    """Per query: how many proposed locations hold no ground-truth match of the query (FPLC)."""
    _check_size(len(candidate_locations), gt)
    out = np.zeros(len(candidate_locations), dtype=np.int64)
    for i, proposals in enumerate(candidate_locations):
        if not len(proposals):
            continue
        matches = gt.matches(i)
        matches = matches[matches < len(image_location)]
        true_locations = set(image_location[matches].tolist()) - {-1}
        out[i] = sum(1 for loc in proposals if loc not in true_locations)
    return out
