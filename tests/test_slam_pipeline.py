"""The SLAM pipeline end to end on a short generated drive, its output files, and the command's errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from loopclosure_slam.kitti import open_sequence
from loopclosure_slam.outputs import kitti_text, tum_text


@pytest.mark.slow
def test_pipeline_on_a_short_generated_drive(tmp_path):
    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_WORLD
    from loopclosure.sim.sequence import SimConfig, SimSequence
    from loopclosure_slam.pipeline import run_sequence
    from loopclosure_slam.sources import SimSource

    sim = SimSequence(SimConfig(frames=40, seed=1, width=320, height=240, world=DEMO_WORLD, drive=DEMO_DRIVE))
    result = run_sequence(SimSource(sim), tmp_path)
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["frames"] == 40 and s["keyframes"] == len(result.keyframe_frames) > 5
    assert s["loops_accepted"] + s["loops_rejected"] == s["loops_detected"]
    # a 4 s drive from rest along a street (KISS-ICP lags while it accelerates): metres, not tens
    assert 0 < s["ate_odometry_m"] < 3.0
    if s["loops_accepted"] == 0:  # nothing to correct: the optimised trajectory is the odometry
        assert abs(s["ate_optimized_m"] - s["ate_odometry_m"]) < 0.05
    for name in ("optimized.kitti.txt", "optimized.tum.txt", "odometry.kitti.txt", "odometry.tum.txt",
                 "pose_graph.g2o", "loops.jsonl", "trajectory.png", "slam_config.json", "config.yaml"):
        assert (tmp_path / name).is_file(), name
    kitti = np.loadtxt(tmp_path / "optimized.kitti.txt")
    assert kitti.shape == (s["keyframes"], 12)
    tum = np.loadtxt(tmp_path / "optimized.tum.txt")
    assert tum.shape == (s["keyframes"], 8)
    assert np.allclose(kitti[:, [3, 7, 11]], tum[:, 1:4], atol=1e-6)
    # the ground truth of the keyframes is written beside them, so a trajectory tool (evo -a) aligns
    # the files as the summary's ATE does
    truth = np.loadtxt(tmp_path / "ground_truth.kitti.txt")
    assert truth.shape == kitti.shape
    assert np.allclose(np.loadtxt(tmp_path / "ground_truth.tum.txt")[:, 0], tum[:, 0])
    from loopclosure_slam.geometry import align_rigid, transform_points

    est, ref = kitti[:, [3, 7, 11]], truth[:, [3, 7, 11]]
    aligned = transform_points(align_rigid(est, ref), est)
    assert np.sqrt(np.mean(np.sum((aligned - ref) ** 2, axis=1))) == pytest.approx(s["ate_optimized_m"], abs=1e-3)
    page = (tmp_path / "index.html").read_text()
    assert "<img src='trajectory.png'" in page and f"{s['ate_optimized_m']:.3f}" in page


def test_the_plot_has_error_panels_when_there_is_a_ground_truth(tmp_path):
    """With a ground truth the figure adds the error along each aligned trajectory and against the
    distance driven; without one it is the top view alone."""
    import matplotlib.image as mpimg

    from loopclosure_slam.outputs import write_plot

    t = np.linspace(0, 2 * np.pi, 60)
    truth = np.tile(np.eye(4), (60, 1, 1))
    truth[:, 0, 3], truth[:, 2, 3] = 20 * np.cos(t), 10 * np.sin(t)
    moved = truth.copy()
    moved[:, 0, 3] += 3.0  # the same drive, 3 m off: after alignment it lies on the ground truth
    write_plot(tmp_path / "aligned.png", moved, moved, truth, [], "test")
    write_plot(tmp_path / "plain.png", moved, moved, None, [], "test")
    aligned, plain = mpimg.imread(tmp_path / "aligned.png"), mpimg.imread(tmp_path / "plain.png")
    assert aligned.shape[0] > plain.shape[0] and aligned.shape[1] > plain.shape[1]  # 2x2 panels with the truth
    # with loops, each trajectory's error between a loop's two keyframes is marked too
    from loopclosure_slam.constraints import LoopConstraint

    loop = LoopConstraint(3, 57, np.linalg.inv(truth[3]) @ truth[57], np.eye(6), 50, 1.0)
    write_plot(tmp_path / "loops.png", moved, truth, truth, [loop], "test")
    assert mpimg.imread(tmp_path / "loops.png").shape == aligned.shape


def test_kitti_and_tum_formats():
    T = np.eye(4)
    T[:3, 3] = [1, 2, 3]
    assert np.allclose(np.array(kitti_text([T]).split(), float), T[:3].ravel())
    row = np.array(tum_text([T], np.array([0.5])).split(), float)
    assert np.allclose(row, [0.5, 1, 2, 3, 0, 0, 0, 1])


def test_sequence_errors_name_the_problem(tmp_path):
    from loopclosure.errors import InputError

    with pytest.raises(InputError, match="not found"):
        open_sequence(tmp_path / "missing")
    (tmp_path / "velodyne").mkdir()
    with pytest.raises(InputError, match="no Velodyne scans"):
        open_sequence(tmp_path)
    np.zeros((10, 4), np.float32).tofile(tmp_path / "velodyne" / "000000.bin")
    with pytest.raises(InputError, match="no camera folder"):
        open_sequence(tmp_path)
    (tmp_path / "image_0").mkdir()
    (tmp_path / "image_0" / "000000.png").write_bytes(b"")
    with pytest.raises(InputError, match="calib.txt not found"):
        open_sequence(tmp_path)
    (tmp_path / "calib.txt").write_text("P0: " + " ".join(["1"] * 12) + "\n")
    with pytest.raises(InputError, match="key Tr missing"):
        open_sequence(tmp_path)


def test_command_reports_bad_input_in_one_line(tmp_path, capsys):
    from loopclosure.cli import main

    with pytest.raises(SystemExit) as exit_info:
        main(["slam", str(tmp_path / "nowhere"), "--out", str(tmp_path / "out")])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert "nowhere" in err and "not found" in err and len(err.splitlines()) == 1
    with pytest.raises(SystemExit) as exit_info:
        main(["slam", str(tmp_path), "--out", str(tmp_path / "out"), "--kernel", "l1"])
    assert exit_info.value.code == 1
    assert "--kernel" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_info:
        main(["slam", str(tmp_path), "--out", str(tmp_path / "out"), "--batch", "fast"])
    assert exit_info.value.code == 1
    err = capsys.readouterr().err.strip()
    assert "--batch" in err and "'fast'" in err and "pcm" in err and len(err.splitlines()) == 1


def test_a_dataset_root_with_one_sequence_stands_for_it(tmp_path):
    """``loopclosure sim --out ROOT`` writes ROOT/sequences/00: ``slam ROOT`` opens that sequence."""
    from loopclosure.errors import InputError

    seq = tmp_path / "sequences" / "00"
    (seq / "velodyne").mkdir(parents=True)
    np.zeros((10, 4), np.float32).tofile(seq / "velodyne" / "000000.bin")
    with pytest.raises(InputError, match="no camera folder") as info:
        open_sequence(tmp_path)
    assert str(seq) in str(info.value)
    (tmp_path / "sequences" / "01" / "velodyne").mkdir(parents=True)
    with pytest.raises(InputError, match="2 sequences"):
        open_sequence(tmp_path)
