"""Sweeps and descriptor extraction on a real local Ray cluster (2 CPUs), against the local executor.

One Ray session serves the whole module; the CLI test connects a second driver to it by address,
as a user does with a cluster started by ``ray start --head``.
"""

from __future__ import annotations

import csv
import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import faiss
import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'loopclosure[ray]')")

from conftest import write_revisit  # noqa: E402
from loopclosure import plugins  # noqa: E402
from loopclosure.datasets import open_source  # noqa: E402
from loopclosure.distributed.describe import describe_source, write_descriptors  # noqa: E402
from loopclosure.distributed.ray_backend import run_points_on_ray  # noqa: E402
from loopclosure.evaluation.grid import GridPoint, expand_grid  # noqa: E402
from loopclosure.evaluation.sweep import FAILURES_FILE, run_points, write_results  # noqa: E402

PLACES = 8
T_NN = [0.02, 0.05]  # one location per image, and one for the whole loop (PHOG distances are ~0.05 here)
BASE = {"detector": {"t_inliers": 20, "recent_window": 4}}
DETERMINISTIC = ["label", "descriptor", "params", "t_nn", "t_inliers", "frames", "locations", "precision", "recall",
                 "tp", "fp", "tn", "fn", "recall_at_100_precision", "fplc", "continuity_fraction_short"]


@pytest.fixture(scope="module")
def cluster():
    """A new Ray head on this machine (not a cluster someone started), 2 CPUs, a small object store."""
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if ray.is_initialized():
        pytest.skip("a Ray session is already open in this process")
    ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=100 * 2**20, logging_level=logging.WARNING)
    port = ray.get_runtime_context().gcs_address.rpartition(":")[2]
    yield f"127.0.0.1:{port}"
    ray.shutdown()


@pytest.fixture(scope="module")
def revisit(tmp_path_factory) -> tuple[Path, Path]:
    """Eight places seen twice (shifted by a few pixels the second time) and the ground truth."""
    return write_revisit(tmp_path_factory.mktemp("revisit"), PLACES)


def _deterministic(csv_path: Path) -> list[dict]:
    with open(csv_path, newline="") as fh:
        return [{k: r[k] for k in DETERMINISTIC} for r in csv.DictReader(fh)]


@pytest.fixture(scope="module")
def sweeps(cluster, revisit, tmp_path_factory):
    """The same two-point grid run on local processes and on Ray."""
    images, gt = revisit
    points = expand_grid(["phog"], {"t_nn": T_NN})
    local, on_ray = tmp_path_factory.mktemp("local"), tmp_path_factory.mktemp("ray")
    threads = faiss.omp_get_max_threads()
    faiss.omp_set_num_threads(1)  # as in the Ray workers (OMP_NUM_THREADS=1): OpenMP crawls on a busy machine
    try:
        write_results(run_points(points, str(images), str(gt), local, jobs=1, margin=0, base_config=BASE).rows, local)
    finally:
        faiss.omp_set_num_threads(threads)
    done = []
    outcome = run_points_on_ray(points, str(images), str(gt), on_ray, cluster, margin=0, base_config=BASE,
                                on_done=done.append)
    write_results(outcome.rows, on_ray)
    return points, local, on_ray, outcome, done


def test_ray_sweep_equals_the_local_sweep(sweeps):
    points, local, on_ray, outcome, done = sweeps
    assert not outcome.failures and len(done) == 2
    expected = _deterministic(local / "results.csv")
    assert _deterministic(on_ray / "results.csv") == expected
    assert [float(r["t_nn"]) for r in expected] == T_NN and expected[0]["locations"] != expected[1]["locations"]
    assert any(int(r["tp"]) > 0 for r in expected)  # a sweep that finds loops, not two empty runs
    for p in points:  # each task wrote its whole run folder
        assert {"loops.txt", "eval.json", "config.yaml", "result.json"} <= {f.name for f in (on_ray / p.id).iterdir()}


def test_a_failing_point_is_reported_and_the_rerun_skips_finished_points(sweeps, revisit, cluster):
    points, _, on_ray, _, _ = sweeps
    images, gt = revisit
    stamps = {p.id: (on_ray / p.id / "result.json").stat().st_mtime_ns for p in points}
    broken = GridPoint("phog?no_such_option=1", {"t_nn": T_NN[0]})
    fresh = GridPoint("phog", {"t_nn": 0.03})  # runs beside the failing task
    reported = []
    outcome = run_points_on_ray([points[0], broken, fresh, points[1]], str(images), str(gt), on_ray, cluster,
                                margin=0, base_config=BASE, on_failure=reported.append)
    assert [f.point for f in outcome.failures] == [broken] == [f.point for f in reported]
    assert "no_such_option" in outcome.failures[0].error and "phog?no_such_option=1" in str(outcome.failures[0])
    assert [r["t_nn"] for r in outcome.rows] == [T_NN[0], 0.03, T_NN[1]]
    assert (on_ray / fresh.id / "result.json").is_file()
    assert {p.id: (on_ray / p.id / "result.json").stat().st_mtime_ns for p in points} == stamps  # not run again
    saved = json.loads((on_ray / FAILURES_FILE).read_text())
    assert saved[0]["point"] == broken.as_dict() and "no_such_option" in saved[0]["error"]


def test_describe_on_ray_equals_describing_directly(cluster, revisit, tmp_path):
    images, _ = revisit
    result = describe_source(str(images), "phog", batch=3, address=cluster, shard_size=5)  # 4 shards, the last short
    info = write_descriptors(result, tmp_path / "d.npz", {"source": str(images)})
    read = plugins.create("descriptor", "precomputed", path=info["out"], metric=info["metric"], key="name")
    direct = plugins.create("descriptor", "phog")
    frames = open_source(str(images))
    assert result.names == [frames[k].name for k in range(len(frames))]
    expected = direct.describe_batch([frames[k] for k in range(len(frames))])
    np.testing.assert_array_equal(read.describe_batch([frames[k] for k in range(len(frames))]), expected)


@pytest.mark.slow
def test_sweep_command_through_a_running_cluster(sweeps, revisit, cluster):
    """``loopclosure sweep --ray HOST:PORT`` from another process: finished points skipped, a failure reported."""
    points, _, on_ray, _, _ = sweeps
    images, gt = revisit
    stamps = {p.id: (on_ray / p.id / "result.json").stat().st_mtime_ns for p in points}
    # options the plugin takes (so the sweep starts), naming a file that is not there (so each point fails)
    broken = f"precomputed?path={images.parent / 'missing.npy'}&metric=euclidean"
    cmd = [sys.executable, "-m", "loopclosure", "sweep", str(images), "--gt", str(gt), "-d", "phog",
           "-d", broken, "-p", "t_nn=" + ",".join(map(str, T_NN)), "--margin", "0", "--set", "t_inliers=20",
           "--set", "recent_window=4", "--out", str(on_ray), "--ray", cluster]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120,
                          env={**os.environ, "RAY_USAGE_STATS_ENABLED": "0"})
    assert proc.returncode == 1, proc.stderr
    said = "".join(proc.stderr.split())  # the console wraps long lines
    assert said.count(f"failed:{broken}") == 2 and "2of4gridpointsfailed" in said
    assert {p.id: (on_ray / p.id / "result.json").stat().st_mtime_ns for p in points} == stamps
    rows = _deterministic(on_ray / "results.csv")
    assert [r["descriptor"] for r in rows] == ["phog", "phog"] and (on_ray / "index.html").is_file()
