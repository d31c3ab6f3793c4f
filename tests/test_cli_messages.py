"""The command line explains itself: help on every option, at 80 columns without cutting; the dataset loaders
among the plugins; a misspelt or misplaced key names where it belongs; a plugin missing its options names
them; the progress bar's loop count ends at the summary's; ``analyze`` says the frame rate it assumes; the
install prints no deprecation of the package's own metadata; the README's output folders are ignored by git."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import warnings
from pathlib import Path

import cv2
import pytest
import yaml

from conftest import textured_image
from loopclosure.config import load_config
from loopclosure.errors import ConfigError, PluginError

REPO = Path(__file__).resolve().parents[1]


def run_cli(*args: str) -> int:
    from loopclosure.cli import main

    with pytest.raises(SystemExit) as exc:
        main(list(args))
    return exc.value.code


def commands() -> list[tuple[list[str], object]]:
    """Every command of the CLI, plugins' included, as (its words, the click command)."""
    import typer.main

    from loopclosure.cli import _register_commands, app

    _register_commands()
    found = []

    def walk(command, words):
        subcommands = getattr(command, "commands", None)
        if subcommands:
            for name, sub in subcommands.items():
                walk(sub, words + [name])
        else:
            found.append((words, command))

    walk(typer.main.get_command(app), [])
    return found


@pytest.fixture(scope="module")
def revisit(tmp_path_factory) -> Path:
    """Ten places, then the first two again: two loops, at frames 10 and 11."""
    folder = tmp_path_factory.mktemp("images")
    for i, k in enumerate(list(range(10)) + [0, 1]):
        cv2.imwrite(str(folder / f"{i:02d}.png"), textured_image(k))
    return folder


# a thumbnail descriptor and settings under which the revisit closes both loops, quickly
SETTINGS = ["--descriptor", "external?function=interrupting_descriptor:thumbnail&dim=48&t_nn=2.0",
            "--set", "recent_window=3", "--set", "t_inliers=30"]


def test_every_option_of_every_command_has_help():
    missing = [f"{' '.join(words)} {param.opts[0] if param.opts else param.name}"
               for words, command in commands() for param in command.params if not getattr(param, "help", None)]
    assert not missing, missing


def test_help_at_80_columns_cuts_nothing_and_shows_no_bool_type(monkeypatch, capsys):
    monkeypatch.setenv("COLUMNS", "80")
    assert run_cli("--help") == 0
    top = capsys.readouterr().out
    listing = top.split("Commands:")[1]
    assert "..." not in listing and "…" not in listing  # every command's summary whole
    for words, command in commands():
        assert run_cli(*words, "--help") == 0
        text = capsys.readouterr().out
        assert max(len(line) for line in text.splitlines()) <= 80, words
        assert "<bool>" not in text and "…" not in text, words
        for param in command.params:  # every option's name in full, e.g. --checkpoint-every
            for opt in param.opts + param.secondary_opts:
                if opt.startswith("-"):
                    assert re.search(rf"(^|[\s,/]){re.escape(opt)}(\s|$|,)", text, re.M), (words, opt)


def test_run_help_lists_every_dataset_kind(capsys):
    from loopclosure.datasets import BUILTIN

    for words in (["run"], ["sweep"], ["describe"]):
        assert run_cli(*words, "--help") == 0
        text = " ".join(capsys.readouterr().out.split())
        for kind in BUILTIN:
            assert re.search(rf"\b{kind}\b", text), (words, kind)


def test_plugins_lists_the_dataset_loaders(capsys):
    from loopclosure.datasets import BUILTIN

    assert run_cli("plugins", "--json") == 0
    listed = json.loads(capsys.readouterr().out)
    datasets = {p["name"]: p for p in listed if p["kind"] == "dataset"}
    assert set(BUILTIN) <= set(datasets)
    assert all(datasets[name]["distribution"] == "loopclosure" and datasets[name]["description"] for name in BUILTIN)
    assert datasets["kitti"]["module"] == "loopclosure.datasets.kitti"
    assert run_cli("plugins") == 0
    assert re.search(r"dataset\s+.*nordland", capsys.readouterr().out)


def test_a_misspelt_key_suggests_the_right_one(revisit, tmp_path, capsys):
    with pytest.raises(ConfigError, match=r"t_nnn: unknown key .*did you mean detector key 't_nn'\?"):
        load_config(None, ["t_nnn=0.3"])
    with pytest.raises(ConfigError, match=r"detector\.t_inlier: unknown detector key; did you mean detector\.t_inliers\?"):
        load_config(None, ["detector.t_inlier=30"])
    with pytest.raises(ConfigError, match=r"detecter: unknown key .*did you mean 'detector'\?"):
        load_config(None, ["detecter.t_nn=0.3"])
    assert run_cli("run", str(revisit), "--out", str(tmp_path / "run"), "--set", "t_nnn=0.3") == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "did you mean detector key 't_nn'?" in err


def test_a_yaml_key_in_the_wrong_section_names_the_section_that_holds_it(tmp_path):
    path = tmp_path / "config.yaml"
    path.write_text(yaml.safe_dump({"features": {"name": "orb", "t_inliers": 40}, "t_llc": 0.5,
                                    "detector": {"name": "phog"}, "descriptor": {"name": "phog", "levels": 1}}))
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    message = str(exc.value)
    assert "\n" not in message and message.startswith(str(path))
    assert "features.t_inliers: t_inliers is a detector key: detector.t_inliers" in message
    assert "t_llc: not a section; t_llc is a detector key, set it as detector.t_llc" in message
    assert "detector.name: the plugins are chosen in the descriptor, features, index, matcher sections" in message
    assert "descriptor.levels: a descriptor section holds only name and options; a plugin option goes under " \
           "descriptor.options.levels" in message


def test_a_plugin_without_its_required_options_names_them_before_any_work(revisit, tmp_path, capsys):
    from loopclosure import plugins

    with pytest.raises(PluginError, match=r"^descriptor plugin 'precomputed' needs the options path and metric: "
                                          r"give precomputed\?path=\.\.\.&metric=\.\.\.$"):
        plugins.create("descriptor", "precomputed")
    with pytest.raises(PluginError, match=r"needs the option metric: give precomputed\?metric=\.\.\.$"):
        plugins.create("descriptor", "precomputed", path="x.npz")
    out = tmp_path / "run"
    assert run_cli("run", str(revisit), "--out", str(out), "--descriptor", "precomputed") == 1
    err = capsys.readouterr().err.strip()
    assert err == "error: descriptor plugin 'precomputed' needs the options path and metric: give " \
                  "precomputed?path=...&metric=..."  # one line, no Python signature, no progress bar
    assert not out.exists()


def _bar_loops(stderr: str) -> int:
    """The loop count on the progress bar's last line."""
    return int(re.findall(r"loops (\d+)", stderr)[-1])


def test_the_progress_bar_loop_count_ends_at_the_summary_also_after_resume(revisit, tmp_path, capsys):
    from loopclosure.cli import build_config
    from loopclosure.datasets import open_source
    from loopclosure.runner import MAP_FILE, RunInterrupted, run

    out = tmp_path / "whole"
    assert run_cli("run", str(revisit), "--out", str(out), *SETTINGS) == 0
    loops = json.loads((out / "summary.json").read_text())["loops"]
    assert loops == 2 and _bar_loops(capsys.readouterr().err) == loops

    # stopped after frame 10's loop, then resumed by the command line: the bar counts the checkpoint's loop too
    resumed = tmp_path / "resumed"
    resumed.mkdir()
    config = build_config(None, SETTINGS[1], None, SETTINGS[3::2])
    frames = open_source(str(revisit))
    done = [0]
    with pytest.raises(RunInterrupted):
        run(frames, config, checkpoint=resumed / MAP_FILE, stop=lambda: done[0] >= 11,
            on_frame=lambda finished, total, result: done.__setitem__(0, finished))
    assert run_cli("run", str(revisit), "--out", str(resumed), "--resume", *SETTINGS) == 0
    err = capsys.readouterr().err
    assert "resuming from frame 11 of 12" in err
    assert json.loads((resumed / "summary.json").read_text())["loops"] == 2 and _bar_loops(err) == 2


def test_analyze_says_which_frame_rate_it_assumes(revisit, tmp_path, capsys):
    out = tmp_path / "run"
    assert run_cli("run", str(revisit), "--out", str(out), *SETTINGS) == 0
    capsys.readouterr()
    assert run_cli("analyze", str(out), "--max-images", "12") == 0
    err = capsys.readouterr().err
    assert f"no frame rate known for {revisit}: t_ci assumes 10 frames/s (--fps sets it)" in err
    assert json.loads((out / "analysis.json").read_text())["fps"] == {"value": 10.0, "from": "assumed"}
    assert "10 frames/s (assumed" in (out / "analysis" / "index.html").read_text()
    assert run_cli("analyze", str(out), "--fps", "20", "--max-images", "12") == 0
    assert "assumes" not in capsys.readouterr().err
    report = json.loads((out / "analysis.json").read_text())
    assert report["fps"] == {"value": 20.0, "from": "--fps"} and report["continuity"]["t_ci"] == 10


def test_the_package_metadata_builds_without_a_deprecation_warning():
    from setuptools.config.pyprojecttoml import apply_configuration
    from setuptools.dist import Distribution

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        dist = apply_configuration(Distribution(), REPO / "pyproject.toml")
    assert not [str(w.message) for w in caught], [str(w.message).splitlines()[0] for w in caught]
    assert dist.metadata.license_expression == "MIT"


def test_the_readmes_output_folders_are_ignored_by_git():
    if shutil.which("git") is None or not (REPO / ".git").exists():
        pytest.skip("not a git checkout: .gitignore is not in effect")
    paths = ["sims/drive3000/sequences/00/poses.txt", "runs/demo/summary.json"]
    proc = subprocess.run(["git", "-C", str(REPO), "check-ignore", *paths], capture_output=True, text=True)
    assert proc.stdout.split() == paths, proc.stderr
