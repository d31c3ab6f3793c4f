"""Ctrl-C during ``run`` keeps the state and says how to resume; ``--resume`` says where it starts;
an interrupted ``sim`` leaves a sequence that every loader refuses with one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import cv2
import pytest
import yaml

from conftest import textured_image

TESTS = Path(__file__).resolve().parent
FRAMES = 12
SIGINT_AT = 5  # the descriptor call that presses Ctrl-C: frame 4 finishes, frame 5 is where the run stops


@pytest.fixture(scope="module")
def images(tmp_path_factory) -> Path:
    """Ten places, then the first two again."""
    folder = tmp_path_factory.mktemp("images")
    for i, k in enumerate(list(range(10)) + [0, 1]):
        cv2.imwrite(str(folder / f"{i:02d}.png"), textured_image(k))
    return folder


@pytest.fixture(scope="module")
def config(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("config") / "config.yaml"
    path.write_text(yaml.safe_dump({
        "descriptor": {"name": "external", "options": {"function": "interrupting_descriptor:thumbnail", "dim": 48,
                                                       "t_nn": 2.0}},  # one location
        "detector": {"recent_window": 3, "t_inliers": 30}}))
    return path


def run_cli(*args: str, sigint_at: int = 0) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]),
           "LOOPCLOSURE_TEST_SIGINT_AT": str(sigint_at)}
    return subprocess.run([sys.executable, "-m", "loopclosure", *args], capture_output=True, text=True,
                          timeout=300, env=env)


@pytest.mark.parametrize("reading", [(), ("--ahead",)])
def test_ctrl_c_keeps_the_state_and_resume_gives_the_uninterrupted_loops(images, config, tmp_path, reading):
    reference = tmp_path / "reference"
    proc = run_cli("run", str(images), "--config", str(config), "--out", str(reference))
    assert proc.returncode == 0, proc.stderr
    expected = (reference / "loops.txt").read_text()
    assert expected.split("\n")[10:12] == ["0", "1"]  # the run finds the two revisits

    out = tmp_path / "run"
    proc = run_cli("run", str(images), "--config", str(config), "--out", str(out), *reading, sigint_at=SIGINT_AT)
    assert proc.returncode == 130, proc.stderr
    assert "stopping after this frame" in proc.stderr and "Traceback" not in proc.stderr
    said = proc.stderr.strip().splitlines()[-1]
    at = SIGINT_AT
    if "--ahead" in reading:
        # that descriptor call is made a frame early, while the main thread processes the frame
        # before it or has just finished it: which one is up to the scheduler
        at = int(said.split("interrupted before frame ")[1].split(" ")[0]) if said.startswith("interrupted") else -1
        assert at in (SIGINT_AT - 1, SIGINT_AT), said
    assert said == (f"interrupted before frame {at} of {FRAMES}: the state after {at} frames is kept "
                    f"in {out / 'map.lcmap'}; run the same command with --resume to continue from frame {at}")
    assert not (out / "loops.txt").exists()  # no run folder that looks finished

    proc = run_cli("run", str(images), "--config", str(config), "--out", str(out), "--resume", *reading)
    assert proc.returncode == 0, proc.stderr
    assert f"resuming from frame {at} of {FRAMES} ({out / 'map.lcmap'})" in proc.stderr
    assert (out / "loops.txt").read_text() == expected
    assert json.loads((out / "summary.json").read_text())["frames"] == FRAMES


def test_a_second_ctrl_c_stops_at_once():
    from loopclosure.cli import stop_on_ctrl_c

    class Quiet:
        def print(self, *args, **kwargs) -> None:
            pass

    before = signal.getsignal(signal.SIGINT)
    with stop_on_ctrl_c(Quiet()) as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.is_set()
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is before  # Ctrl-C means what it meant before


def test_an_interrupted_sim_is_refused_by_every_loader_until_rerun(tmp_path, monkeypatch, capsys):
    from loopclosure.cli import main
    from loopclosure.sim.sequence import SimSequence

    render = SimSequence.image

    def render_then_interrupt(self, i, *args, **kwargs):
        if i == 2:
            raise KeyboardInterrupt  # Ctrl-C while the third frame renders
        return render(self, i, *args, **kwargs)

    out = tmp_path / "sim"
    args = ["sim", "--frames", "4", "--size", "320x240", "--no-lidar", "--no-color", "--out", str(out)]
    monkeypatch.setattr(SimSequence, "image", render_then_interrupt)
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 130
    err = capsys.readouterr().err
    assert f"{out} is incomplete" in err and "run the same command again" in err
    assert len(list((out / "sequences" / "00" / "image_0").glob("*.png"))) == 2

    sequence = out / "sequences" / "00"
    for command, source in [("run", f"kitti:{sequence}"), ("run", str(sequence / "image_0")), ("run", f"sim:{out}"),
                            ("slam", str(out))]:
        with pytest.raises(SystemExit) as exc:
            main([command, source, "--out", str(tmp_path / "run")])
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 1 and len(err.splitlines()) == 1, (source, err)
        assert f"{out} is incomplete" in err and f"loopclosure sim --out {out}" in err, (source, err)

    monkeypatch.setattr(SimSequence, "image", render)
    with pytest.raises(SystemExit) as exc:
        main(args)
    assert exc.value.code == 0
    with pytest.raises(SystemExit) as exc:
        main(["run", f"kitti:{sequence}", "--out", str(tmp_path / "run"), "--set", "recent_window=1"])
    assert exc.value.code == 0, capsys.readouterr().err
    assert len((tmp_path / "run" / "loops.txt").read_text().split("\n")[:-1]) == 4
