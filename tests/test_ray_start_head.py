"""A Ray head started with ``ray start --head`` as the README tells a user (token first), and a sweep
run against it from another process; a driver without the head's token gets one line.

The head runs in its own session (``--block``, a new process group, a private temp dir, HOME and
ports), so it neither sees nor disturbs another Ray on the machine, and it is stopped at the end.
"""

from __future__ import annotations

import csv
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'loopclosure[ray]')")

from conftest import write_revisit  # noqa: E402
from loopclosure.evaluation.grid import expand_grid  # noqa: E402
from loopclosure.evaluation.sweep import run_points, write_results  # noqa: E402

pytestmark = pytest.mark.slow

RAY = Path(sys.executable).with_name("ray")
PLACES = 6
T_NN = [0.02, 0.05]
SETTINGS = ["--set", "t_inliers=20", "--set", "recent_window=4"]
DETERMINISTIC = ["label", "t_nn", "frames", "locations", "precision", "recall", "tp", "fp", "fn",
                 "recall_at_100_precision"]
START_TIMEOUT_S = 120


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def user_env(home: Path, **extra: str) -> dict[str, str]:
    """The environment of a user whose home is ``home``: Ray reads and writes its token there."""
    env = {k: v for k, v in os.environ.items() if k not in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH", "RAY_AUTH_MODE",
                                                             "RAY_ADDRESS")}
    return {**env, "HOME": str(home), "RAY_USAGE_STATS_ENABLED": "0", **extra}


def start_command(temp_dir: str, port: int) -> list[str]:
    return [str(RAY), "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false",
            "--object-store-memory=100000000", f"--temp-dir={temp_dir}", f"--dashboard-port={free_port()}",
            f"--dashboard-agent-listen-port={free_port()}", f"--ray-client-server-port={free_port()}", "--block"]


def stop(proc: subprocess.Popen) -> None:
    """SIGTERM to ``ray start --block`` shuts its head down; its process group is what is left, if anything."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    """A head as a user starts it: ``ray get-auth-token --generate``, then ``ray start --head``."""
    if not RAY.is_file():
        pytest.skip(f"no `ray` command beside {sys.executable}")
    home = tmp_path_factory.mktemp("home")
    temp_dir = tempfile.mkdtemp(prefix="lcray")  # short: Ray's socket paths live under it
    token = subprocess.run([str(RAY), "get-auth-token", "--generate"], capture_output=True, text=True,
                           timeout=120, env=user_env(home))
    assert token.returncode == 0 and (home / ".ray" / "auth_token").is_file(), token.stderr
    port = free_port()
    log = tmp_path_factory.mktemp("head") / "ray_start.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(start_command(temp_dir, port), stdout=out, stderr=subprocess.STDOUT,
                                env=user_env(home), start_new_session=True)
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while "Ray runtime started" not in log.read_text():
            if proc.poll() is not None or time.monotonic() > deadline:
                tail = " / ".join(log.read_text().strip().splitlines()[-3:])
                pytest.skip(f"Ray cannot start a head on this machine: {tail or 'no output'}")
            time.sleep(0.5)
        yield {"address": f"127.0.0.1:{port}", "home": home, "token": (home / ".ray" / "auth_token").read_text()}
    finally:
        stop(proc)
        shutil.rmtree(temp_dir, ignore_errors=True)


@pytest.fixture(scope="module")
def revisit(tmp_path_factory) -> tuple[Path, Path]:
    """Six places seen twice (shifted by a few pixels the second time) and the ground truth."""
    return write_revisit(tmp_path_factory.mktemp("revisit"), PLACES)


def sweep(revisit, out: Path, address: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    images, gt = revisit
    cmd = [sys.executable, "-m", "loopclosure", "sweep", str(images), "--gt", str(gt), "-d", "phog",
           "-p", "t_nn=" + ",".join(map(str, T_NN)), "--margin", "0", *SETTINGS, "--out", str(out), "--ray", address]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)


def rows_of(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return [{k: r[k] for k in DETERMINISTIC} for r in csv.DictReader(fh)]


def test_ray_start_without_a_token_is_refused_as_the_readme_says(tmp_path):
    if not RAY.is_file():
        pytest.skip(f"no `ray` command beside {sys.executable}")
    temp_dir = tempfile.mkdtemp(prefix="lcray")
    with open(tmp_path / "log", "w") as out:
        proc = subprocess.Popen(start_command(temp_dir, free_port()), stdout=out, stderr=subprocess.STDOUT,
                                env=user_env(tmp_path), start_new_session=True)
    try:
        proc.wait(timeout=START_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        stop(proc)
        pytest.skip("this Ray starts a head without a token (token authentication is off here)")
    finally:
        shutil.rmtree(temp_dir, ignore_errors=True)
    assert proc.returncode != 0 and "ray get-auth-token --generate" in (tmp_path / "log").read_text()


def test_a_sweep_against_the_head_equals_the_local_sweep(head, revisit, tmp_path):
    images, gt = revisit
    local = tmp_path / "local"
    base = {"detector": {"t_inliers": 20, "recent_window": 4}}
    write_results(run_points(expand_grid(["phog"], {"t_nn": T_NN}), str(images), str(gt), local, jobs=1, margin=0,
                             base_config=base).rows, local)
    proc = sweep(revisit, tmp_path / "on_ray", head["address"], user_env(head["home"]))
    assert proc.returncode == 0, proc.stderr
    expected = rows_of(local / "results.csv")
    assert rows_of(tmp_path / "on_ray" / "results.csv") == expected
    assert any(int(r["tp"]) > 0 for r in expected) and [float(r["t_nn"]) for r in expected] == T_NN


def test_a_driver_without_the_token_gets_one_line_saying_where_to_put_it(head, revisit, tmp_path):
    empty_home = tmp_path / "home"
    empty_home.mkdir()
    proc = sweep(revisit, tmp_path / "sweep", head["address"], user_env(empty_home))
    err = proc.stderr.strip()
    assert proc.returncode == 1 and "Traceback" not in err
    assert err.splitlines()[-1] == (
        f"error: --ray {head['address']}: the cluster uses token authentication and this machine has no token; "
        "copy the head's token (`ray get-auth-token` on the head) to ~/.ray/auth_token on this machine, "
        "or set RAY_AUTH_TOKEN")
    assert not (tmp_path / "sweep" / "results.csv").exists()


def test_a_driver_with_another_token_is_told_it_was_refused(head, revisit, tmp_path):
    wrong = "0" * len(head["token"].strip())
    proc = sweep(revisit, tmp_path / "sweep", head["address"], user_env(tmp_path, RAY_AUTH_TOKEN=wrong))
    err = proc.stderr.strip()
    assert proc.returncode == 1 and "Traceback" not in err
    assert "the cluster refused this machine's token (RAY_AUTH_TOKEN)" in err.splitlines()[-1]


def test_the_token_in_the_environment_is_enough(head, revisit, tmp_path):
    proc = sweep(revisit, tmp_path / "sweep", head["address"], user_env(tmp_path, RAY_AUTH_TOKEN=head["token"].strip()))
    assert proc.returncode == 0, proc.stderr
    assert len(rows_of(tmp_path / "sweep" / "results.csv")) == len(T_NN)
