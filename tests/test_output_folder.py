"""Output folders: an unusable --out is one line before any work; written files get the usual modes."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from conftest import textured_image
from loopclosure.errors import InputError
from loopclosure.io import atomic_write_text, check_output_folder

COMMANDS = {  # each command with arguments that are otherwise valid enough to start work
    "run": lambda images: ["run", str(images)],
    "sim": lambda images: ["sim", "--frames", "3", "--size", "64x48", "--no-lidar", "--no-color"],
    "demo": lambda images: ["demo", "--frames", "50", "--size", "64x48"],
    "sweep": lambda images: ["sweep", str(images), "--gt", str(images / "gt.txt"), "-d", "phog"],
    "slam": lambda images: ["slam", str(images)],
}


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("images")
    for k in range(6):
        cv2.imwrite(str(folder / f"{k}.png"), textured_image(k % 3))
    (folder / "gt.txt").write_text("\n" * 6)
    return folder


def unusable_outputs(tmp_path: Path) -> dict[str, tuple[Path, str]]:
    """Each kind of unusable --out with the words its error must hold."""
    a_file = tmp_path / "a_file"
    a_file.write_text("not a folder\n")
    cases = {"existing file": (a_file, "is a file, not a folder"),
             "under a file": (a_file / "run", f"{a_file} is a file")}
    if Path("/proc/self").is_dir():  # a place nobody can write, root included
        cases["unwritable place"] = (Path("/proc/loopclosure-out"), "cannot write in /proc")
    return cases


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_an_unusable_out_is_one_line_before_any_work(command, images, tmp_path, capsys):
    from loopclosure.cli import main

    for case, (out, words) in unusable_outputs(tmp_path).items():
        with pytest.raises(SystemExit) as exc:
            main(COMMANDS[command](images) + ["--out", str(out)])
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 1, (case, err)
        assert words in err and "--out" in err and len(err.splitlines()) == 1, (case, err)
        assert "detecting" not in err and "generating" not in err  # no progress bar: nothing was started
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write in a read-only folder")
def test_a_read_only_folder_is_refused(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o555)
    with pytest.raises(InputError, match="cannot write in"):
        check_output_folder(locked / "run")


def test_a_usable_out_is_accepted_and_left_as_it_was(tmp_path):
    check_output_folder(tmp_path / "new" / "run")
    check_output_folder(tmp_path)
    assert list(tmp_path.iterdir()) == []  # the check creates nothing


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o027, 0o640)])
def test_atomic_writes_respect_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        atomic_write_text(tmp_path / "summary.json", "{}\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "summary.json").stat().st_mode) == mode


def _modes(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): stat.S_IMODE(p.stat().st_mode) for p in root.rglob("*") if p.is_file()}


def _cli_with_umask(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "loopclosure", *args], capture_output=True, text=True,
                          timeout=300, preexec_fn=lambda: os.umask(0o022))


def test_every_file_of_run_eval_sim_and_sweep_is_0644_under_umask_022(images, tmp_path):
    run_dir, sim_dir, sweep_dir = tmp_path / "run", tmp_path / "sim", tmp_path / "sweep"
    for args in (["run", str(images), "--out", str(run_dir), "--set", "recent_window=2", "--save-map"],
                 ["eval", str(run_dir), "--gt", str(images / "gt.txt")],
                 ["sim", "--frames", "3", "--size", "64x48", "--no-lidar", "--out", str(sim_dir)],
                 ["sweep", str(images), "--gt", str(images / "gt.txt"), "-d", "phog", "-p", "t_nn=0.3",
                  "--set", "recent_window=2", "--out", str(sweep_dir)]):
        proc = _cli_with_umask(*args)
        assert proc.returncode == 0, (args[0], proc.stderr)
    modes = {**{f"run/{k}": v for k, v in _modes(run_dir).items()}, **{f"sim/{k}": v for k, v in _modes(sim_dir).items()},
             **{f"sweep/{k}": v for k, v in _modes(sweep_dir).items()}}
    for name in ("run/summary.json", "run/loops.txt", "run/eval.json", "run/map.lcmap/manifest.json", "sim/world.json",
                 "sim/sequences/00/calib.txt", "sim/sequences/00/image_0/000000.png", "sweep/index.html"):
        assert name in modes, name
    assert any(k.startswith("sweep/") and k.endswith(".png") for k in modes)
    assert {k: v for k, v in modes.items() if v != 0o644} == {}
