"""Skipped frames carry their file's name; a run where no frame is usable fails with one line."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from conftest import textured_image


def cli(capsys, *args: str) -> tuple[int, str]:
    from loopclosure.cli import main

    with pytest.raises(SystemExit) as exc:
        main(list(args))
    return exc.value.code, capsys.readouterr().err.strip()


@pytest.mark.parametrize("reading", [(), ("--ahead",), ("--ahead", "--batch", "2")])
def test_skipped_unreadable_files_are_named_in_the_summary(tmp_path, capsys, reading):
    folder = tmp_path / "mixed"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i}.png"), textured_image(i))
    (folder / "3.png").write_text("not an image")
    (folder / "4.jpg").write_bytes(b"")
    cv2.imwrite(str(folder / "5.png"), np.zeros((240, 320), np.uint8))  # readable, but no keypoints
    code, err = cli(capsys, "run", str(folder), "--out", str(tmp_path / "run"), *reading)
    assert code == 0, err
    skipped = json.loads((tmp_path / "run" / "summary.json").read_text())["skipped"]
    assert [(s["index"], s["name"]) for s in skipped] == [(3, "3.png"), (4, "4.jpg"), (5, "5.png")]
    frames = [json.loads(line) for line in (tmp_path / "run" / "frames.jsonl").read_text().splitlines()]
    assert [f["name"] for f in frames] == ["0.png", "1.png", "2.png", "3.png", "4.jpg", "5.png"]


def test_a_run_where_every_frame_is_unreadable_fails_naming_the_first(tmp_path, capsys):
    folder = tmp_path / "broken"
    folder.mkdir()
    for i in range(4):
        (folder / f"{i}.png").write_bytes(b"\x89PNG truncated")
    out = tmp_path / "run"
    code, err = cli(capsys, "run", str(folder), "--out", str(out))
    assert code == 1 and "Traceback" not in err
    assert err.count("skipped frame") == 4  # each said as it happened, on a line of its own
    error = err.splitlines()[-1]
    assert error.startswith("error:") and "none of its 4 frames could be used" in error
    assert "0.png: not a readable image" in error
    assert str(out / "summary.json") in error  # the reasons are kept for the user to read
    skipped = json.loads((out / "summary.json").read_text())["skipped"]
    assert [s["name"] for s in skipped] == ["0.png", "1.png", "2.png", "3.png"]
