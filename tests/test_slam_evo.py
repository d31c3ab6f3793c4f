"""The SLAM outputs read by the real evo tool: ``evo_ape -a`` on the written TUM and KITTI files reports
the summary's ATE (positions after the best rigid motion, SE(3) Umeyama), ``-as`` its scale-corrected ATE."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import zipfile
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest

EVO_APE = Path(sys.executable).parent / "evo_ape"
pytestmark = pytest.mark.skipif(not EVO_APE.is_file(),
                                reason=f"evo_ape not installed at {EVO_APE} (test extra, Python 3.11+)")

# the summary rounds each ATE to 4 decimals: evo's full-precision RMSE lies within half of its last digit
SUMMARY_ABS = 0.5e-4 + 1e-9
# the files carry 9-10 significant digits: evo's RMSE equals the unrounded ATE to well under this
FILES_REL = 1e-6


@pytest.fixture(scope="module")
def slam_run(tmp_path_factory):
    """A drive of the demo's town long enough for its first revisit (a few loops accepted, so the
    optimised trajectory differs from the odometry), with small images and half the LiDAR's columns
    to keep it to about half a minute here."""
    from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_WORLD
    from loopclosure.sim.lidar import Lidar
    from loopclosure.sim.sequence import SimConfig, SimSequence
    from loopclosure_slam.geometry import ate_rmse
    from loopclosure_slam.pipeline import run_sequence
    from loopclosure_slam.sources import SimSource

    out = tmp_path_factory.mktemp("slam_evo")
    source = SimSource(SimSequence(SimConfig(frames=215, seed=1, width=320, height=240, world=DEMO_WORLD,
                                             drive=DEMO_DRIVE, lidar=Lidar(azimuths=512))))
    result = run_sequence(source, out)
    truth = source.gt_poses[result.keyframe_frames][:, :3, 3]
    unrounded = {}
    for name, poses in (("odometry", result.odometry), ("optimized", result.optimized)):
        unrounded[f"ate_{name}_m"] = ate_rmse(poses[:, :3, 3], truth)
        unrounded[f"ate_{name}_scale_corrected_m"] = ate_rmse(poses[:, :3, 3], truth, correct_scale=True)
    return out, result, unrounded


def evo_ape(fmt: str, reference: Path, estimate: Path, flag: str, home: Path) -> tuple[dict, np.ndarray]:
    """Run ``evo_ape FMT REF EST FLAG``; its statistics and per-pose errors, from its results zip.
    HOME is a folder of the test's, so evo starts from its default settings and leaves ~/.evo alone."""
    results = home / f"{fmt}_{estimate.name}{flag}.zip"
    env = {**os.environ, "HOME": str(home), "MPLBACKEND": "Agg"}
    proc = subprocess.run([str(EVO_APE), fmt, str(reference), str(estimate), flag, "--no_warnings",
                           "--save_results", str(results)], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 0, f"evo_ape {fmt} {flag} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    assert "rmse" in proc.stdout, proc.stdout
    with zipfile.ZipFile(results) as z:
        stats = json.loads(z.read("stats.json"))
        errors = np.load(BytesIO(z.read("error_array.npy")))
    return stats, errors


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["tum", "kitti"])
@pytest.mark.parametrize("trajectory", ["odometry", "optimized"])
@pytest.mark.parametrize("flag, suffix", [("-a", ""), ("-as", "_scale_corrected")], ids=["rigid", "sim3"])
def test_evo_ape_reports_the_summarys_ate(slam_run, tmp_path, fmt, trajectory, flag, suffix):
    out, result, unrounded = slam_run
    summary = json.loads((out / "summary.json").read_text())
    key = f"ate_{trajectory}{suffix}_m"
    stats, errors = evo_ape(fmt, out / f"ground_truth.{fmt}.txt", out / f"{trajectory}.{fmt}.txt", flag, tmp_path)
    # every keyframe is compared with its own ground truth (TUM: each stamp associated with its twin)
    assert len(errors) == summary["keyframes"] == len(result.keyframe_frames)
    assert stats["rmse"] == pytest.approx(summary[key], abs=SUMMARY_ABS), key
    assert stats["rmse"] == pytest.approx(unrounded[key], rel=FILES_REL), key


@pytest.mark.slow
def test_tum_ground_truth_has_the_estimates_timestamps(slam_run):
    """evo associates TUM poses by time (pairs within --t_max_diff, 0.01 s by default): the ground truth
    carries exactly the estimates' stamps, the keyframes' times, each further apart than that."""
    out, result, _ = slam_run

    def stamps(name: str) -> list[str]:
        return [line.split()[0] for line in (out / f"{name}.tum.txt").read_text().splitlines()]

    truth = stamps("ground_truth")
    assert truth == stamps("odometry") == stamps("optimized")
    assert len(truth) == len(result.keyframe_frames)
    values = np.array(truth, dtype=np.float64)
    assert np.allclose(values, result.stamps, rtol=0, atol=1e-9)
    assert np.all(np.diff(values) > 0.01)
