import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import textured_image


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "loopclosure", *map(str, args)], capture_output=True,
                          text=True, timeout=300, cwd=cwd)


@pytest.fixture(scope="module")
def image_folder(tmp_path_factory) -> Path:
    """Twelve images named so that natural order differs from string order; two revisit the first two."""
    folder = tmp_path_factory.mktemp("images")
    images = [textured_image(k) for k in range(10)] + [textured_image(0), textured_image(1)]
    for i, img in enumerate(images):
        cv2.imwrite(str(folder / f"{i + 1}.png"), img)
    return folder


def test_run_writes_the_run_folder(image_folder, tmp_path):
    out = tmp_path / "run"
    proc = cli("run", image_folder, "--out", out, "--set", "recent_window=3")
    assert proc.returncode == 0, proc.stderr
    loops = (out / "loops.txt").read_text().split("\n")[:-1]
    assert len(loops) == 12
    # natural order: 11.png and 12.png are the revisits of 1.png and 2.png
    assert loops[10] == "0" and loops[11] == "1"
    assert all(line == "" for line in loops[:10])
    img2loc = [line.split("\t") for line in (out / "img2loc.txt").read_text().splitlines()]
    assert [int(i) for i, _ in img2loc] == list(range(12))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == 12 and summary["loops"] == 2
    assert {"median", "p95"} <= set(summary["per_frame_ms"]) and summary["runtime_s"] > 0
    assert summary["locations"] == len({loc for _, loc in img2loc})
    assert "recent_window: 3" in (out / "config.yaml").read_text()


def test_config_file_and_overrides(image_folder, tmp_path):
    cfg = tmp_path / "cfg.yaml"
    cfg.write_text("detector:\n  t_inliers: 60\n  recent_window: 3\nfeatures:\n  name: fast-teblid\n")
    out = tmp_path / "run"
    proc = cli("run", image_folder, "--out", out, "--config", cfg, "--set", "t_llc=0.5")
    assert proc.returncode == 0, proc.stderr
    saved = (out / "config.yaml").read_text()
    assert "t_inliers: 60" in saved and "t_llc: 0.5" in saved and "name: fast-teblid" in saved


def test_shipped_preset_by_name_and_a_missing_one_lists_them(image_folder, tmp_path):
    out = tmp_path / "run"
    proc = cli("run", image_folder, "--out", out, "--config", "large-scale", "--set", "max_proposals=2")
    assert proc.returncode == 0, proc.stderr
    saved = (out / "config.yaml").read_text()
    assert "follow_belief: 5" in saved and "location_update: members" in saved and "max_proposals: 2" in saved
    proc = cli("run", image_folder, "--out", tmp_path / "other", "--config", "no-such-preset")
    assert proc.returncode == 1 and "no-such-preset" in proc.stderr and "large-scale" in proc.stderr


@pytest.mark.parametrize("args, message", [
    (["--set", "t_llc=2"], "detector.t_llc"),
    (["--set", "no_such_key=1"], "no_such_key"),
    (["--set", "t_inliers=many"], "detector.t_inliers"),
    (["--descriptor", "nope"], "unknown descriptor plugin 'nope'"),
    (["--features", "orb", "--set", "features.options.n_keypoints=0"], "features plugin 'orb'"),
])
def test_bad_configuration_is_one_line_and_exit_1(image_folder, tmp_path, args, message):
    proc = cli("run", image_folder, "--out", tmp_path / "run", *args)
    assert proc.returncode == 1
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "run" / "loops.txt").exists()


@pytest.mark.parametrize("args, message", [
    (["run", "{images}", "--descriptor", "nope", "--out", "{out}"], "unknown descriptor plugin 'nope'"),
    (["sweep", "{absent}", "--gt", "{absent}", "-d", "phog", "--out", "{out}"], "no such folder"),
    (["sweep", "{images}", "--gt", "{absent}.bmp", "-d", "phog", "--out", "{out}"], "ground truth"),
    (["describe", "{absent}", "-d", "phog", "--out", "{out}/d.npz"], "no such folder"),
    (["train", "dipvae", "--images", "{absent}", "--out", "{out}/w.pt"], "no such folder"),
    (["train", "netvlad", "--images", "{absent}", "--out", "{out}/w.npz"], "no such folder"),
])
def test_bad_input_is_reported_before_any_work(image_folder, tmp_path, args, message):
    """One line, exit 1, no progress bar drawn and no output folder made."""
    names = {"images": image_folder, "absent": tmp_path / "absent", "out": tmp_path / "out"}
    proc = cli(*[a.format(**names) for a in args])
    assert proc.returncode == 1 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == [proc.stderr.strip()] and message in proc.stderr
    assert not (tmp_path / "out").exists()


def test_missing_and_empty_folders(tmp_path):
    proc = cli("run", tmp_path / "absent", "--out", tmp_path / "run")
    assert proc.returncode == 1 and "no such folder" in proc.stderr and "Traceback" not in proc.stderr
    (tmp_path / "empty").mkdir()
    proc = cli("run", tmp_path / "empty", "--out", tmp_path / "run")
    assert proc.returncode == 1 and "no images" in proc.stderr


def test_unreadable_and_blank_images_are_skipped_and_recorded(image_folder, tmp_path):
    folder = tmp_path / "mixed"
    folder.mkdir()
    for i in range(4):
        (folder / f"{i}.png").write_bytes((image_folder / f"{i + 1}.png").read_bytes())
    (folder / "4.png").write_text("not an image")
    (folder / "5.png").write_bytes(b"")
    cv2.imwrite(str(folder / "6.png"), np.zeros((240, 320), np.uint8))
    out = tmp_path / "run"
    proc = cli("run", folder, "--out", out)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    reasons = {s["index"]: s["reason"] for s in summary["skipped"]}
    assert set(reasons) == {4, 5, 6}
    assert "4.png" in reasons[4] and "not a readable image" in reasons[4]
    assert "empty file" in reasons[5] and reasons[6] == "no keypoints"
    assert len((out / "loops.txt").read_text().split("\n")[:-1]) == 7
    proc = cli("run", folder, "--out", tmp_path / "strict", "--strict")
    assert proc.returncode == 1 and "4.png" in proc.stderr


def test_plugins_table():
    proc = cli("plugins")
    assert proc.returncode == 0 and "phog" in proc.stdout
