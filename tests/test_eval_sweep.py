"""Sweeps, the oracle mode, analysis and the evaluation commands on a small synthetic revisit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import write_revisit
from loopclosure.cli import _register_commands, app
from loopclosure.errors import ConfigError
from loopclosure.evaluation.analysis import (ContinuitySettings, continuity, cumulative_histogram, distinctiveness,
                                             tsne_embedding)
from loopclosure.evaluation.grid import AutoRange, GridPoint, auto_t_nn, count_locations, expand_grid, parse_param
from loopclosure.groundtruth.loops import GroundTruth
from loopclosure.evaluation.oracle import OracleProposer
from loopclosure.evaluation.sweep import FAILURES_FILE, run_grid_point, run_points, write_report

PLACES = 6
SIZE = (180, 240)


@pytest.fixture(scope="module")
def revisit(tmp_path_factory) -> tuple[Path, Path]:
    """Six places seen twice (the second time shifted by a few pixels), and its ground truth."""
    return write_revisit(tmp_path_factory.mktemp("revisit"), PLACES, SIZE)


def test_param_syntax():
    assert parse_param("t_nn=0.2,0.3") == ("t_nn", [0.2, 0.3])
    assert parse_param("t_nn=0.1:0.5:3") == ("t_nn", [0.1, 0.3, 0.5])
    assert parse_param("t_inliers=10:30:3") == ("t_inliers", [10, 20, 30])
    assert parse_param("t_nn=auto:5") == ("t_nn", AutoRange(5))
    with pytest.raises(ConfigError, match="not a detector key"):
        parse_param("tnn=1")
    with pytest.raises(ConfigError, match="only for t_nn"):
        parse_param("t_llc=auto:3")
    assert parse_param("t_nn=auto,descriptor,0.3") == ("t_nn", ["auto", "descriptor", 0.3])  # the detector's own


def test_grid_points_and_ids():
    pts = expand_grid(["phog", "phog?levels=1"], {"t_nn": [0.2, 0.4], "t_inliers": [20]}, oracle=True)
    assert len(pts) == 8
    assert pts[0].id == "phog__t_inliers=20__t_nn=0.2" and pts[1].id.startswith("phog+oracle")
    assert GridPoint.from_dict(pts[3].as_dict()) == pts[3]
    assert len({p.id for p in pts}) == 8


def test_auto_t_nn_spans_the_requested_location_counts():
    rng = np.random.default_rng(0)
    # 20 segments of 10 similar descriptors
    d = np.repeat(rng.random((20, 16)), 10, axis=0) + 0.01 * rng.random((200, 16))
    values = auto_t_nn(d, "euclidean", 4, lo_locations=5, hi_locations=100)
    counts = [count_locations(d, "euclidean", t) for t in values]
    assert counts == sorted(counts, reverse=True)
    assert 80 <= counts[0] <= 100 and 3 <= counts[-1] <= 5


def test_continuity_and_distinctiveness():
    image_location = np.array([0, 0, 0, 0, 1, 2, 2, -1, 3, 3, 3, 3, 3])
    c = continuity(image_location, ContinuitySettings(fps=10, speed=10, extent=3))
    assert c["t_ci"] == 3 and c["locations"] == 4 and c["short_locations"] == 2
    assert c["continuity_fraction_short"] == 0.5
    ks, frac = cumulative_histogram(np.array([4, 1, 2, 5]))
    assert ks.tolist() == [1, 2, 3, 4, 5] and frac.tolist() == [0.25, 0.5, 0.5, 0.75, 1.0]
    assert distinctiveness(4) == 0.25 and distinctiveness(0) is None


def test_tsne_embeds_images_and_location_centres():
    rng = np.random.default_rng(1)
    emb = tsne_embedding(rng.random((40, 8)), np.repeat(np.arange(4), 10))
    assert emb["images"].shape == (40, 2) and emb["locations"].shape == (4, 2)


class _Mapped:
    def image_to_location(self):
        return {0: 0, 1: 0, 2: 1, 3: 2}


def test_oracle_proposes_the_locations_of_the_ground_truth_matches():
    gt = GroundTruth.from_rows([[], [], [], [], [1, 2], [0, 9]], 10)

    class F:
        index = 4

    assert OracleProposer(gt)(_Mapped(), F(), np.zeros(3)) == [0, 1]
    F.index = 5
    assert OracleProposer(gt)(_Mapped(), F(), np.zeros(3)) == [0]  # 9 is not mapped yet


@pytest.mark.slow
def test_sweep_oracle_and_resume(revisit, tmp_path):
    images, gt = revisit
    base = {"detector": {"t_inliers": 20, "recent_window": 4}, "features": {"name": "orb", "options": {"n_keypoints": 300}}}
    points = expand_grid(["phog"], {"t_nn": [0.3]}, oracle=True)
    rows = run_points(points, str(images), str(gt), tmp_path, jobs=1, margin=0, base_config=base).rows
    normal, oracle = rows
    assert oracle["oracle"] and oracle["fplc"] == 0  # the oracle proposes only true locations
    assert oracle["recall_at_100_precision"] >= normal["recall_at_100_precision"] > 0
    assert normal["tp"] + normal["fn"] == PLACES
    oracle_frames = [json.loads(line) for line in (Path(oracle["run_dir"]) / "frames.jsonl").read_text().splitlines()]
    assert all(not f["candidate_locations"] for f in oracle_frames[:PLACES])  # nothing to propose before the revisit
    run_dir = Path(normal["run_dir"])
    assert (run_dir / "config.yaml").is_file() and (run_dir / "eval.json").is_file()
    stamp = (run_dir / "result.json").stat().st_mtime_ns
    again = run_grid_point(points[0].as_dict(), str(images), str(gt), str(tmp_path), margin=0, base_config=base)
    assert again == normal and (run_dir / "result.json").stat().st_mtime_ns == stamp  # not run again
    pngs = write_report(rows, tmp_path, "revisit")
    assert all(p.is_file() and p.stat().st_size < 150_000 for p in pngs)
    assert (tmp_path / "results.csv").read_text().count("\n") == 3
    assert "recall_vs_locations.png" in (tmp_path / "index.html").read_text()


@pytest.mark.slow
def test_run_eval_and_analyze_commands(revisit, tmp_path):
    images, gt = revisit
    _register_commands()
    runner = CliRunner()
    out = tmp_path / "run"
    r = runner.invoke(app, ["run", str(images), "--out", str(out), "--set", "t_inliers=20", "--set", "recent_window=4",
                                 "--set", "features.options.n_keypoints=300"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["eval", str(out), "--gt", str(gt), "--margin", "0"])
    assert r.exit_code == 0, r.output
    saved = json.loads((out / "eval.json").read_text())
    assert {"precision", "recall", "tp", "fp", "tn", "fn", "fplc", "locations", "runtime"} <= set(saved)
    assert saved["tp"] + saved["fp"] == sum(1 for line in (out / "loops.txt").read_text().splitlines() if line)
    r = runner.invoke(app, ["analyze", str(out), "--gt", str(gt), "--t-ci", "2"])
    assert r.exit_code == 0, r.output
    report = json.loads((out / "analysis.json").read_text())
    assert report["continuity"]["t_ci"] == 2
    assert {"images_per_location.png", "distance_matrix.png", "tsne.png"} <= {p.name for p in (out / "analysis").iterdir()}


def test_eval_command_errors_are_one_line(tmp_path):
    from loopclosure.cli import main

    (tmp_path / "loops.txt").write_text("\n" * 5)
    with pytest.raises(SystemExit) as exc:
        main(["eval", str(tmp_path), "--gt", str(tmp_path / "missing.mat")])
    assert exc.value.code == 1


@pytest.mark.slow
def test_a_failing_local_point_is_reported_and_the_others_finish(revisit, tmp_path):
    images, gt = revisit
    base = {"detector": {"t_inliers": 20, "recent_window": 4}, "features": {"name": "orb", "options": {"n_keypoints": 300}}}
    broken, fine = GridPoint("phog?no_such_option=1", {"t_nn": 0.3}), GridPoint("phog", {"t_nn": 0.3})
    reported = []
    outcome = run_points([broken, fine], str(images), str(gt), tmp_path, jobs=1, margin=0, base_config=base,
                         on_failure=reported.append)
    assert [f.point for f in outcome.failures] == [broken] == [f.point for f in reported]
    assert "no_such_option" in outcome.failures[0].error and len(outcome.failures[0].error.splitlines()) == 1
    assert [r["descriptor"] for r in outcome.rows] == ["phog"]
    saved = json.loads((tmp_path / FAILURES_FILE).read_text())
    assert saved[0]["id"] == broken.id
    again = run_points([fine], str(images), str(gt), tmp_path, jobs=1, margin=0, base_config=base)
    assert again.rows == outcome.rows and not (tmp_path / FAILURES_FILE).exists()
