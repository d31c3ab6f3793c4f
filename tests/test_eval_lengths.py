"""A ground truth must cover the run's frames; eval says what it replaces; a new run drops the old scores."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from conftest import textured_image

FRAMES = 6


def cli(capsys, *args: str) -> tuple[int, str]:
    from loopclosure.cli import main

    with pytest.raises(SystemExit) as exc:
        main(list(args))
    return exc.value.code, capsys.readouterr().err.strip()


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("images")
    for k in range(FRAMES):
        cv2.imwrite(str(folder / f"{k}.png"), textured_image(k % 3))
    return folder


def loops_file(path: Path, rows: int) -> Path:
    """An HTMap loops.txt of ``rows`` images: images 3.. revisit images 0.."""
    path.write_text("".join(f"{i - 3}\n" if i >= 3 else "\n" for i in range(rows)))
    return path


@pytest.fixture
def run_dir(images, tmp_path, capsys) -> Path:
    out = tmp_path / "run"
    code, err = cli(capsys, "run", str(images), "--out", str(out), "--set", "recent_window=2", "--set", "t_inliers=20")
    assert code == 0, err
    return out


def test_a_longer_or_shorter_ground_truth_is_one_line_and_writes_nothing(run_dir, tmp_path, capsys):
    longer, shorter = loops_file(tmp_path / "long.txt", FRAMES + 2), loops_file(tmp_path / "short.txt", FRAMES - 2)
    code, err = cli(capsys, "eval", str(run_dir), "--gt", str(longer))
    assert code == 1 and len(err.splitlines()) == 1
    assert f"has {FRAMES} frames but the ground truth {longer} has {FRAMES + 2} images" in err and "--prefix" in err
    code, err = cli(capsys, "eval", str(run_dir), "--gt", str(shorter))
    assert code == 1 and f"has {FRAMES - 2} images" in err and "--prefix" not in err
    assert not (run_dir / "eval.json").exists()


def test_prefix_scores_the_first_images_and_says_so(run_dir, tmp_path, capsys):
    longer = loops_file(tmp_path / "long.txt", FRAMES + 2)
    code, err = cli(capsys, "eval", str(run_dir), "--gt", str(longer), "--prefix")
    assert code == 0 and f"against the first {FRAMES} of the ground truth's {FRAMES + 2} images" in err
    result = json.loads((run_dir / "eval.json").read_text())
    assert result["ground_truth_prefix"] is True and result["ground_truth_images"] == FRAMES
    assert result["ground_truth_queries_with_loops"] == FRAMES - 3  # the loops of the two extra images are cut
    assert result["tp"] == 3 and result["fp"] == 0  # images 3, 4, 5 revisit 0, 1, 2 (textures k % 3)


def test_eval_says_which_score_it_replaces(run_dir, tmp_path, capsys):
    first, second = loops_file(tmp_path / "a.txt", FRAMES), loops_file(tmp_path / "b.txt", FRAMES)
    code, err = cli(capsys, "eval", str(run_dir), "--gt", str(first))
    assert code == 0 and "replacing" not in err
    code, err = cli(capsys, "eval", str(run_dir), "--gt", str(second), "--margin", "0")
    assert code == 0 and f"replacing {run_dir / 'eval.json'} (it scored --gt {first} --margin 10)" in err
    assert json.loads((run_dir / "eval.json").read_text())["settings"]["gt"] == str(second)


def test_a_new_run_into_the_folder_removes_the_previous_scores(run_dir, images, tmp_path, capsys):
    code, err = cli(capsys, "eval", str(run_dir), "--gt", str(loops_file(tmp_path / "gt.txt", FRAMES)))
    assert code == 0, err
    (run_dir / "analysis.json").write_text("{}\n")
    (run_dir / "analysis").mkdir()
    (run_dir / "analysis" / "index.html").write_text("<html></html>\n")
    code, err = cli(capsys, "run", str(images), "--out", str(run_dir), "--set", "recent_window=3")
    assert code == 0, err
    assert not (run_dir / "eval.json").exists() and not (run_dir / "analysis.json").exists()
    assert not (run_dir / "analysis").exists() and (run_dir / "loops.txt").is_file()


def test_a_sweep_with_another_sequence_ground_truth_stops_before_any_run(images, tmp_path, capsys):
    gt = loops_file(tmp_path / "gt.txt", FRAMES + 1)
    out = tmp_path / "sweep"
    code, err = cli(capsys, "sweep", str(images), "--gt", str(gt), "-d", "phog", "--out", str(out))
    assert code == 1 and f"has {FRAMES} frames but the ground truth {gt} has {FRAMES + 1} images" in err
    assert not out.exists() or not any(out.iterdir())
