"""The metric code on loop files with known outcomes (HTMap's PR.m protocol)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from loopclosure.errors import InputError
from loopclosure.groundtruth.loops import GroundTruth
from loopclosure.evaluation.metrics import (evaluate_loops, false_positive_location_candidates, pr_curve)
from loopclosure.evaluation.runs import evaluate_run, read_run
from loopclosure.io import format_loops


def small_gt() -> GroundTruth:
    rows = [[] for _ in range(30)]
    rows[20] = [5, 6, 7]
    rows[21] = [6, 7, 8]
    rows[25] = [10]
    rows[27] = [12]
    return GroundTruth.from_rows(rows, 30)


def test_counts_follow_pr_m():
    gt = small_gt()
    loops = [[] for _ in range(30)]
    loops[20] = [9]       # 7 lies within [9-2, 9+2]: TP
    loops[21] = [0, 7]    # only the first candidate counts: 0 is FP although 7 is right
    loops[25] = [14]      # 10 is outside [12, 16]: FP (the query has loops elsewhere, still not an FN)
    loops[28] = [3]       # no ground truth at all: FP
    # 27 has ground truth and no detection: FN; the other 25 queries: TN
    c = evaluate_loops(loops, gt, margin=2)
    assert (c.tp, c.fp, c.tn, c.fn) == (1, 3, 25, 1)
    assert c.precision == pytest.approx(0.25)
    assert c.recall == pytest.approx(0.5)


def test_margin_window_is_inclusive_and_pr_m_window_is_one_wider_above():
    gt = small_gt()
    loops = [[] for _ in range(26)]
    loops[25] = [8]  # 10 = 8 + 2: inside [j - m, j + m]
    assert evaluate_loops(loops, gt, margin=2).tp == 1
    loops[25] = [7]  # 10 = 7 + 3: outside, but inside PR.m's j - m : j + m + 1
    assert evaluate_loops(loops, gt, margin=2).tp == 0
    assert evaluate_loops(loops, gt, margin=2, htmap_window=True).tp == 1
    loops[25] = [13]  # 10 = 13 - 3: outside on the lower side in both windows
    assert evaluate_loops(loops, gt, margin=2, htmap_window=True).tp == 0


def test_no_detection_gives_undefined_precision_and_zero_recall():
    c = evaluate_loops([[] for _ in range(30)], small_gt(), margin=10)
    assert (c.tp, c.fp, c.tn, c.fn) == (0, 0, 26, 4)
    assert c.precision is None and c.recall == 0.0


def test_more_queries_than_ground_truth_is_an_input_error():
    with pytest.raises(InputError, match="covers only 30"):
        evaluate_loops([[] for _ in range(31)], small_gt())


def test_pr_curve_and_recall_at_full_precision_exact():
    gt = small_gt()
    candidates = [None] * 30
    inliers = [0] * 30
    candidates[20], inliers[20] = 6, 80   # TP at every threshold up to 80
    candidates[21], inliers[21] = 8, 30   # TP up to 30
    candidates[25], inliers[25] = 25 - 20, 50  # 5 is far from 10: FP up to 50
    candidates[27], inliers[27] = 12, 20  # TP up to 20
    candidates[29], inliers[29] = 1, 10   # FP (no ground truth) up to 10
    curve = pr_curve(candidates, inliers, gt, margin=0)
    assert curve.thresholds.tolist() == [10, 20, 30, 50, 80, 81]
    assert curve.tp.tolist() == [3, 3, 2, 1, 1, 0]
    assert curve.fp.tolist() == [2, 1, 1, 1, 0, 0]
    # a wrong detection at 25 (which has loops) is an FP, not also an FN, as in PR.m
    assert curve.fn.tolist() == [0, 0, 1, 2, 3, 4]
    assert curve.tn.tolist() == [25, 26, 26, 26, 26, 26]
    best, t = curve.recall_at_full_precision()
    assert best == pytest.approx(0.25) and t == 80
    assert curve.rows()[-1]["precision"] is None
    only_wrong = pr_curve([None] * 29 + [1], [0] * 29 + [50], gt, margin=0)
    assert only_wrong.recall_at_full_precision() == (0.0, None)


def test_fplc_counts_proposed_locations_without_a_true_match():
    gt = small_gt()
    image_location = np.array([0] * 5 + [1] * 5 + [2] * 5 + [3] * 15)  # images 5..9 are in location 1
    proposals = [[] for _ in range(30)]
    proposals[20] = [0, 1, 3]  # 1 holds 5, 6, 7: two false
    proposals[25] = [2]        # 10 is in location 2: none false
    proposals[28] = [0, 1]     # no ground truth: both false
    fplc = false_positive_location_candidates(proposals, image_location, gt)
    assert fplc[20] == 2 and fplc[25] == 0 and fplc[28] == 2 and fplc.sum() == 4


def test_evaluate_a_folder_holding_only_another_systems_loops(tmp_path):
    loops = [[] for _ in range(30)]
    loops[20] = [7]
    loops[27] = [12]
    (tmp_path / "loops.txt").write_text(format_loops(loops))
    out = evaluate_run(read_run(tmp_path), small_gt(), margin=0)
    assert (out["tp"], out["fp"], out["tn"], out["fn"]) == (2, 0, 26, 2)
    assert "fplc" not in out and "recall_at_100_precision" not in out
    json.dumps(out)


def test_evaluate_run_uses_frames_for_the_curve_and_fplc(tmp_path):
    frames = []
    for i in range(30):
        cand, inl, locs = None, 0, []
        if i == 20:
            cand, inl, locs = 7, 60, [1, 3]
        if i == 25:
            cand, inl, locs = 2, 40, [0]
        frames.append({"index": i, "candidate": cand, "candidate_inliers": inl, "candidate_locations": locs,
                       "timings_ms": {"search": 1.0, "descriptor": 2.0}, "skipped": None})
    loops = [[] for _ in range(30)]
    loops[20] = [7]
    loops[25] = [2]
    (tmp_path / "loops.txt").write_text(format_loops(loops))
    (tmp_path / "frames.jsonl").write_text("\n".join(json.dumps(f) for f in frames) + "\n")
    locations = [0] * 5 + [1] * 5 + [2] * 20
    (tmp_path / "img2loc.txt").write_text("".join(f"{i}\t{loc}\n" for i, loc in enumerate(locations)))
    out = evaluate_run(read_run(tmp_path), small_gt(), margin=0)
    assert (out["tp"], out["fp"]) == (1, 1)
    assert out["recall_at_100_precision"] == pytest.approx(0.25) and out["t_inliers_at_100_precision"] == 60
    assert out["fplc"] == 2  # 20: location 3 is false; 25: location 0 holds no match of 25 (10 is in 2)
    assert out["locations_searched_per_frame"] == pytest.approx(3 / 30)
    assert out["runtime"]["stages"]["search"]["total_ms"] == pytest.approx(30.0)
