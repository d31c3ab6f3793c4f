"""``--descriptor NAME?key=value`` and ``--features NAME?key=value`` on ``run``, parsed as ``sweep`` parses them."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest
import yaml

from conftest import textured_image

SHIPPED_NETVLAD = Path(__file__).resolve().parents[1] / "plugins" / "loopclosure_plugins" / "descriptors" / "weights" / "netvlad_lite0.npz"


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("images")
    for k in range(5):
        cv2.imwrite(str(folder / f"{k}.png"), textured_image(k))
    return folder


def run_cli(*args: str) -> int:
    from loopclosure.cli import main

    with pytest.raises(SystemExit) as exc:
        main(list(args))
    return exc.value.code


def test_run_accepts_plugin_options_as_sweep_does(images, tmp_path):
    out = tmp_path / "run"
    code = run_cli("run", str(images), "--out", str(out), "--descriptor", "phog?levels=1",
                   "--features", "orb?n_keypoints=300", "--set", "recent_window=2")
    assert code == 0
    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["descriptor"] == {"name": "phog", "options": {"levels": 1}}
    assert saved["features"] == {"name": "orb", "options": {"n_keypoints": 300}}


def test_the_readme_netvlad_weights_form_runs(images, tmp_path):
    out = tmp_path / "run"
    code = run_cli("run", str(images), "--descriptor", f"netvlad?weights={SHIPPED_NETVLAD}", "--out", str(out))
    assert code == 0
    assert yaml.safe_load((out / "config.yaml").read_text())["descriptor"] == {
        "name": "netvlad", "options": {"weights": str(SHIPPED_NETVLAD)}}


def test_descriptor_replaces_the_file_choice_and_set_still_applies_on_top(images, tmp_path):
    config = tmp_path / "config.yaml"
    config.write_text("descriptor:\n  name: netvlad\n  options:\n    crop: 64\n")
    out = tmp_path / "run"
    code = run_cli("run", str(images), "--config", str(config), "--descriptor", "phog?levels=1",
                   "--set", "descriptor.options.bins=30", "--set", "recent_window=2", "--out", str(out))
    assert code == 0
    assert yaml.safe_load((out / "config.yaml").read_text())["descriptor"] == {
        "name": "phog", "options": {"levels": 1, "bins": 30}}


def test_an_unknown_option_names_the_plugin_and_the_option(images, tmp_path, capsys):
    code = run_cli("run", str(images), "--descriptor", "phog?no_such_option=1", "--out", str(tmp_path / "run"))
    err = capsys.readouterr().err
    assert code == 1 and "phog" in err and "no_such_option" in err and "Traceback" not in err
    assert not (tmp_path / "run" / "loops.txt").exists()
