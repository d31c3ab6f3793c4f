"""The recent window of the online API: in seconds from the frames' timestamps, in frames otherwise,
and a warning when it hides every image; the README's Python example, run as written."""

from __future__ import annotations

import re
import subprocess
import sys
import warnings
from pathlib import Path

import cv2
import pytest

from conftest import textured_image
from loopclosure import Frame, LoopDetector, load_config
from loopclosure.evaluation.groundtruth import load_ground_truth
from loopclosure.evaluation.metrics import evaluate_loops
from loopclosure.recent import HIDDEN_WARNING_IMAGES, RecentWindow, RecentWindowWarning

ROOT = Path(__file__).resolve().parents[1]
PLACES = 10
CONFIG = ["t_inliers=30", "t_nn=10"]  # PHOG: one location, so that each revisit is searched


def revisits(seconds_apart: float, count: int = 30) -> list[Frame]:
    """Ten places and back: frame k shows place k % 10, ``seconds_apart`` after frame k - 1."""
    return [Frame(index=k, image=textured_image(k % PLACES), timestamp=k * seconds_apart) for k in range(count)]


def loops_of(detector: LoopDetector, frames: list[Frame]) -> dict[int, int]:
    found = {r.index: r.loop.match for r in map(detector.process, frames) if r.loop}
    assert all(match % PLACES == k % PLACES for k, match in found.items())  # each one the same place
    return found


def test_timestamps_measure_the_window_in_seconds_for_a_stream_of_unknown_rate():
    frames = revisits(seconds_apart=1.0)  # a slow camera: the second lap starts 10 s later
    with warnings.catch_warnings():
        warnings.simplefilter("error", RecentWindowWarning)
        found = loops_of(LoopDetector(load_config(None, CONFIG)), frames)
    # a place seen 20 s or more before is a candidate, a place seen 10 s before is not
    assert min(found) == 20 and len(found) >= 8 and all(match == k - 20 for k, match in found.items())


def test_the_same_stream_without_timestamps_hides_everything_behind_300_frames():
    frames = [Frame(index=f.index, image=f.image) for f in revisits(seconds_apart=1.0)]
    assert loops_of(LoopDetector(load_config(None, CONFIG)), frames) == {}


def test_process_takes_the_timestamp_of_a_plain_image():
    detector = LoopDetector(load_config(None, CONFIG))
    results = [detector.process(textured_image(k % PLACES), timestamp=float(k)) for k in range(30)]
    found = {r.index: r.loop.match for r in results if r.loop}
    assert min(found) == 20 and len(found) >= 8


def test_a_configured_window_stays_in_frames_even_with_timestamps():
    detector = LoopDetector(load_config(None, CONFIG + ["recent_window=5"]))
    found = loops_of(detector, revisits(seconds_apart=1.0))
    assert min(found) == 10 and len(found) >= 16  # 10 frames back is old enough at 5 frames, though only 10 s


def test_the_boundary_is_inclusive_and_timestamps_going_back_fall_back_to_frames():
    window = RecentWindow(frames=3, configured=False)
    ids = []
    for k in range(5):
        assert window.eligible(ids, 0, k, 10.0 * k) == (0 if k < 2 else k - 1)  # 20 s old: a candidate
        ids.append(k)
        window.add(10.0 * k)
    assert window.timed(50.0) and not window.timed(39.0)
    window.add(39.0)  # timestamps that go back in time say nothing about age
    ids.append(5)
    assert not window.timed(60.0) and window.eligible(ids, 0, 6, 60.0) == 4  # frames 0..3: 3 frames old


def test_a_stream_of_unknown_rate_and_length_warns_once_about_htmaps_window():
    detector = LoopDetector(load_config(None, ["t_inliers=30"]))  # neither rate nor length: 300 frames
    with pytest.warns(RecentWindowWarning) as caught:
        for k in range(HIDDEN_WARNING_IMAGES + 20):
            detector.process(textured_image(k % 7, size=(120, 160)))
    assert len(caught) == 1
    text = str(caught[0].message)
    assert f"has hidden all {HIDDEN_WARNING_IMAGES} images" in text and "300 frames" in text
    assert "timestamp=" in text and "sequence_length=" in text


def test_a_stream_at_a_known_rate_does_not_warn_before_its_window_has_passed():
    """A live camera at 10 Hz has no candidates for its first 20 s by design: nothing to warn about."""
    import warnings

    detector = LoopDetector(load_config(None, ["t_inliers=30"]), fps=10)  # 200 frames
    with warnings.catch_warnings():
        warnings.simplefilter("error", RecentWindowWarning)
        for k in range(HIDDEN_WARNING_IMAGES + 20):
            detector.process(textured_image(k % 7, size=(120, 160)))


def test_a_window_longer_than_the_sequence_warns_at_its_last_frame(tmp_path):
    for k in range(12):
        cv2.imwrite(str(tmp_path / f"{k}.png"), textured_image(k % 6))
    proc = subprocess.run([sys.executable, "-m", "loopclosure", "run", str(tmp_path), "--fps", "10",
                           "--out", str(tmp_path / "run")], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    warning = [line for line in proc.stderr.splitlines() if line.startswith("warning:")]
    assert warning == ["warning: the recent window (200 frames: 20 s at fps=10) hid every earlier image from each of "
                       "the 12 frames, so no loop could be searched; for a live camera give each frame's time, "
                       "process(image, timestamp=t), so the window is 20 s; for an image list give "
                       "LoopDetector(..., sequence_length=len(images)); or set detector.recent_window"]


def test_a_checkpoint_keeps_the_timestamps_and_resume_gives_the_same_loops(tmp_path):
    from loopclosure.persistence import load_map
    from loopclosure.runner import RunInterrupted, run

    class Stream(list):
        fps = None

    config = load_config(None, CONFIG)
    expected = run(Stream(revisits(seconds_apart=1.0)), config).loops()
    checkpoint = tmp_path / "map.lcmap"
    done: list[int] = []
    with pytest.raises(RunInterrupted):  # stopped in the middle of the revisit
        run(Stream(revisits(seconds_apart=1.0)), config, checkpoint=checkpoint, stop=lambda: len(done) == 24,
            on_frame=lambda finished, total, result: done.append(finished))
    restored, _ = load_map(checkpoint, config)
    assert restored.recent.stamps == [float(k) for k in range(24)] and restored.recent.timed(24.0)
    resumed = run(Stream(revisits(seconds_apart=1.0)), config, checkpoint=checkpoint, resume=True)
    assert resumed.loops() == expected and sum(map(bool, expected)) >= 8


def readme_python_example() -> str:
    text = (ROOT / "README.md").read_text()
    match = re.search(r"From Python.*?```python\n(.*?)```", text, re.S)
    assert match, "README.md has no Python example after 'From Python'"
    return match.group(1)


def test_the_readme_python_example_finds_the_rtabmap_loops(rtabmap_samples):
    code = readme_python_example()
    assert "../shared/data/rtabmap_samples/samples" in code  # the data it names is the data it runs on
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "RecentWindowWarning" not in proc.stderr
    lines = [line.split() for line in proc.stdout.splitlines()]
    assert all(words[1:5] == ["closes", "a", "loop", "with"] for words in lines), proc.stdout
    rows = [[] for _ in range(84)]
    for words in lines:
        rows[int(words[0])] = [int(words[5])]
    counts = evaluate_loops(rows, load_ground_truth(str(rtabmap_samples / "samples_GT.bmp")), margin=10)
    assert counts.tp >= 25 and counts.fp == 0  # 44 queries have a loop; every loop found is a true one
