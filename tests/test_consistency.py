"""Temporal consistency: weak matches become loops only when consecutive frames agree on the place."""

import cv2
import pytest

from loopclosure.config import load_config
from loopclosure.consistency import LoopConsistency
from loopclosure.datasets import open_source
from loopclosure.runner import run

STRONG, WEAK = 45, 20


def gate(**options) -> LoopConsistency:
    return LoopConsistency(WEAK, **{"min_agreeing": 3, "radius": 3, "max_gap": 2, **options})


def decide(c: LoopConsistency, frame: int, image: int, inliers: int) -> bool:
    accepted = c.accepts(frame, image, inliers, STRONG)
    c.record(frame, image, inliers, accepted)
    return accepted


def test_a_weak_revisit_is_accepted_once_consecutive_frames_agree():
    c = gate()
    assert [decide(c, 100 + k, 40 + k, 25) for k in range(5)] == [False, False, True, True, True]


def test_an_isolated_strong_match_is_accepted_alone():
    c = gate()
    assert decide(c, 7, 300, STRONG)
    assert not decide(c, 50, 10, WEAK + 5)  # and an isolated weak one is not


def test_a_weak_match_continuing_an_accepted_loop_needs_no_more_support():
    c = gate()
    assert decide(c, 10, 200, 80)  # the strong first frame of a revisit
    assert decide(c, 11, 201, WEAK)  # then weak frames that follow it
    assert decide(c, 13, 204, WEAK)  # one frame without a hypothesis is bridged (max_gap 2)


def test_a_run_of_wrong_weak_matches_that_disagree_is_rejected():
    c = gate()
    scattered = [(20, 3), (21, 57), (22, 12), (23, 80), (24, 31), (25, 66)]
    assert not any(decide(c, f, image, 30) for f, image in scattered)


def test_agreement_ends_with_a_long_gap_and_ignores_weaker_matches():
    c = gate()
    for f in (1, 2):
        decide(c, f, 10 + f, 25)
    assert not c.is_consistent(6, 16)  # four frames later: the revisit was lost
    c2 = gate()
    for f in (1, 2):
        decide(c2, f, 10 + f, WEAK - 1)  # below the weak count: not a hypothesis at all
    assert not decide(c2, 3, 13, 25)


def test_expected_window_follows_the_latest_hypothesis():
    c = gate()
    assert c.expected(5) is None
    decide(c, 5, 100, 30)
    assert c.expected(6) == (97, 103) and c.expected(7) == (94, 106) and c.expected(8) is None


def test_invalid_settings_are_refused():
    with pytest.raises(ValueError):
        LoopConsistency(0)


def rtabmap_loops(samples, overrides):
    truth = cv2.imread(str(samples / "samples_GT.bmp"), cv2.IMREAD_GRAYSCALE) > 0
    result = run(open_source(samples / "samples"), load_config(None, overrides))
    loops = [(r.index, r.loop.match) for r in result.frames if r.loop]
    # HTMap's PR.m scoring with margin 2: the match is right when a true one is within 2 images
    wrong = [(i, j) for i, j in loops if not truth[i, max(0, j - 2):j + 3].any()]
    return len(loops) - len(wrong), wrong


def test_consistency_closes_weak_real_loops_without_false_ones(rtabmap_samples):
    """On the real indoor sequence, accepting agreeing weak matches adds true loops and no false one."""
    alone, wrong_alone = rtabmap_loops(rtabmap_samples, ["consistency=false"])
    agreeing, wrong = rtabmap_loops(rtabmap_samples, [])
    assert not wrong and not wrong_alone
    assert agreeing >= alone + 3, (alone, agreeing)
