"""The KITTI-layout writer, read back with kiss-icp's own KITTI loader and with ours; the sim commands."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from loopclosure.sim.sequence import SimConfig, SimSequence
from loopclosure.sim.world import WorldParams
from loopclosure.sim.writer import write_sequence

SMALL = WorldParams(blocks_x=2, blocks_y=2, block_min=30.0, block_max=40.0)


@pytest.fixture(scope="module")
def written(tmp_path_factory) -> tuple[SimSequence, Path]:
    seq = SimSequence(SimConfig(frames=12, seed=4, width=96, height=64, world=SMALL))
    out = tmp_path_factory.mktemp("sim")
    write_sequence(seq, out)
    return seq, out


def test_kiss_icp_kitti_loader_reads_the_sequence(written) -> None:
    from kiss_icp.datasets.kitti import KITTIOdometryDataset

    seq, out = written
    ds = KITTIOdometryDataset(str(out), "00")
    assert len(ds) == len(seq)
    # kiss-icp turns KITTI's camera poses into LiDAR poses with Tr; they must be ours
    first = np.linalg.inv(seq.lidar_pose(0))
    for i in (0, 5, 11):
        np.testing.assert_allclose(ds.gt_poses[i], first @ seq.lidar_pose(i), atol=1e-6)
    points, _ = ds[3]
    ours = seq.scan(3).points[:, :3].astype(np.float64)
    assert points.shape == ours.shape
    # kiss-icp applies KITTI's 0.22 degree vertical correction: centimetres at these ranges
    err = np.linalg.norm(points - ours, axis=1) / np.maximum(np.linalg.norm(ours, axis=1), 1.0)
    assert np.max(err) < 0.01
    assert ds.get_frames_timestamps().shape == (len(seq), 1)


def test_layout_files(written) -> None:
    from loopclosure.datasets import open_source
    from loopclosure.io import read_image

    seq, out = written
    root = out / "sequences" / "00"
    for sub, suffix in (("image_0", ".png"), ("image_2", ".png"), ("labels", ".png"), ("velodyne", ".bin")):
        assert len(list((root / sub).glob(f"*{suffix}"))) == len(seq)
    assert read_image(root / "image_2" / "000003.png").shape == (64, 96, 3)
    np.testing.assert_array_equal(read_image(root / "image_0" / "000003.png"), seq.image(3).gray)
    scan = np.fromfile(root / "velodyne" / "000003.bin", np.float32).reshape(-1, 4)
    np.testing.assert_array_equal(scan, seq.scan(3).points)
    calib = {line.split(":")[0]: np.array(line.split()[1:], float) for line in (root / "calib.txt").read_text().splitlines()}
    assert set(calib) == {"P0", "P1", "P2", "P3", "Tr"}
    np.testing.assert_allclose(calib["P0"].reshape(3, 4)[:, :3], seq.camera.K)
    assert (out / "poses" / "00.txt").read_text() == (root / "poses.txt").read_text()
    first = np.loadtxt(root / "poses.txt")[0].reshape(3, 4)
    np.testing.assert_allclose(first, np.eye(4)[:3], atol=1e-12)
    assert json.loads((out / "world.json").read_text())["frames"] == len(seq)
    csv = (out / "groundtruth" / "loops.csv").read_text()
    assert csv.count("\n") == len(seq) + 4
    # the ground truth is the sequence's own, and says which criterion made it
    from loopclosure.groundtruth.loops import read_loops_txt
    from loopclosure.sim.groundtruth import LoopCriterion

    crit = LoopCriterion()
    assert crit.describe() in csv
    assert json.loads((out / "world.json").read_text())["ground_truth"]["overlap"] == crit.overlap
    rows = seq.ground_truth_loops(crit)
    written = read_loops_txt(out / "groundtruth" / "loops.txt")
    assert [written.matches(i).tolist() for i in range(len(seq))] == rows
    # the generic KITTI loader and the sim loader read it as well
    kitti = open_source(f"kitti:{root}")
    assert len(kitti) == len(seq)
    sim = open_source(f"sim:{out}")
    frame = sim[3]
    np.testing.assert_array_equal(frame.image, seq.image(3).gray)
    np.testing.assert_array_equal(frame.labels, seq.image(3).labels)
    assert sim.ground_truth().n == len(seq)


def test_in_memory_source() -> None:
    from loopclosure.datasets import open_source
    from loopclosure.errors import InputError

    src = open_source("sim:memory?frames=5&seed=2&width=64&height=48")
    assert len(src) == 5 and src.fps == 10.0
    assert src[4].image.shape == (48, 64) and src[4].labels.shape == (48, 64)
    with pytest.raises(InputError, match="no such folder"):
        open_source("sim:/nonexistent/folder")


def test_sim_command(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from loopclosure.cli import _register_commands, app

    _register_commands()
    res = CliRunner().invoke(app, ["sim", "--frames", "3", "--size", "64x48", "--seed", "1", "--no-lidar",
                                   "--out", str(tmp_path / "s")])
    assert res.exit_code == 0, res.output
    assert len(list((tmp_path / "s" / "sequences" / "00" / "image_0").glob("*.png"))) == 3
    assert not (tmp_path / "s" / "sequences" / "00" / "velodyne").exists()
    bad = CliRunner().invoke(app, ["sim", "--frames", "3", "--size", "64by48", "--out", str(tmp_path / "t")])
    assert bad.exit_code != 0


def saved_seed(run: Path) -> int:
    return json.loads((run / "world.json").read_text())["config"]["seed"]


@pytest.mark.slow
def test_demo_writes_the_run_folder_with_precision_and_recall(tmp_path: Path) -> None:
    from loopclosure.demo import run_demo

    summary = run_demo(tmp_path, frames=240, width=320, height=240, extras=False)
    for name in ("loops.txt", "img2loc.txt", "frames.jsonl", "summary.json", "config.yaml", "trajectory.png",
                 "groundtruth/loops.txt", "groundtruth/loops.csv", "world.json"):
        assert (tmp_path / name).is_file(), name
    saved = json.loads((tmp_path / "summary.json").read_text())
    assert saved["frames"] == 240 and "recall" in saved and "precision" in saved
    assert summary["ground_truth_queries"] > 0
    # scored against the view criterion, and the written ground truth is the sequence's
    from loopclosure.groundtruth.loops import read_loops_txt
    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_WORLD
    from loopclosure.sim.groundtruth import LoopCriterion

    crit = LoopCriterion()
    assert saved["ground_truth"]["overlap"] == crit.overlap and saved["ground_truth"]["rule"] == crit.describe()
    seq = SimSequence(SimConfig(frames=240, seed=saved_seed(tmp_path), width=320, height=240, world=DEMO_WORLD,
                                drive=DEMO_DRIVE))
    truth = read_loops_txt(tmp_path / "groundtruth" / "loops.txt")
    assert [truth.matches(i).tolist() for i in range(240)] == seq.ground_truth_loops(crit)
    # the second lap is found, and every detection sees the facades of its match
    assert summary["recall"] > 0.5 and summary["precision"] == 1.0
    # the page shows the plot it links and the headline numbers
    import re

    page = (tmp_path / "index.html").read_text()
    linked = re.findall(r"<img src='([^']+)'", page)
    assert linked == ["trajectory.png"] and all((tmp_path / name).is_file() for name in linked)
    assert f"{saved['recall']:.3f}" in page and f"{saved['precision']:.3f}" in page
