"""KISS-ICP's odometry drift on generated drives, scored as the KITTI odometry benchmark scores it.

    python benchmarks/sim_odometry.py --out benchmarks/results/sim_odometry.json

For each simulated sensor (``--lidars``) and seed, a drive of ``--frames`` frames at the drive's
10 Hz is scanned (each scan taken over one revolution while the vehicle moves), run through
KISS-ICP as ``loopclosure slam`` runs it (deskewed with each point's azimuth time, one thread),
and scored against the ground-truth LiDAR poses: the mean translation error over every segment
of 100 to 800 m that fits, in percent of its length, and the rotation error in degrees per 100 m
(KITTI's t_rel and r_rel). ``--traffic`` sets the moving cars per km of street and direction
(the world's default when not given; several values give one row each). Each row also splits
the position error after rigid alignment into what a 21-frame moving mean keeps (drift) and the
rest (single frames off their neighbours); ``--instant`` takes each scan at one instant and
registers it without deskewing, to show what the skew adds. ``--world demo`` scores
the drive of ``loopclosure demo`` instead: its compact town, 5 Hz and the HDL-64 pattern at half
the columns (``loopclosure/sim/demo_world.py``; ``--frames`` and ``--seeds`` then default to the
demo's). Beside them: KISS-ICP's published error on real data for that class of sensor, where one
is published in this metric.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import numpy as np

from loopclosure.sim.demo_world import DEMO_DRIVE, DEMO_FRAMES, DEMO_LIDAR, DEMO_SEED, DEMO_WORLD
from loopclosure.sim.lidar import Lidar
from loopclosure.sim.sequence import SimConfig, SimSequence
from loopclosure.sim.trajectory import DriveParams
from loopclosure.sim.world import WorldParams
from loopclosure_slam.geometry import align_rigid, relative_drift
from loopclosure_slam.odometry import LidarOdometry, kiss_config

ROOT = Path(__file__).resolve().parents[1]
# KISS-ICP (Vizzo et al., RA-L 2023), KITTI odometry training sequences, HDL-64E: 0.50 % average
# translational error. No figure in this metric is published for a 16-beam sensor.
PUBLISHED = {"hdl64": {"translation_pct": 0.50, "source": "KISS-ICP, RA-L 2023, KITTI 00-10 (HDL-64E)"}}
SEGMENTS_M = (100, 200, 300, 400, 500, 600, 700, 800)
SMOOTH_FRAMES = 21  # the moving mean that splits the aligned error into drift and single frames' error


def error_split(estimate: np.ndarray, truth: np.ndarray, frames: int = SMOOTH_FRAMES) -> dict:
    """The position error after rigid alignment (RMS, m): all of it, what a moving mean of
    ``frames`` frames keeps (drift, which loops can correct) and the rest (single frames off their
    neighbours), both away from the ends, where the mean is cut short."""
    A = align_rigid(estimate[:, :3, 3], truth[:, :3, 3])
    error = estimate[:, :3, 3] @ A[:3, :3].T + A[:3, 3] - truth[:, :3, 3]
    kernel = np.ones(frames) / frames
    slow = np.stack([np.convolve(error[:, c], kernel, mode="same") for c in range(3)], axis=1)
    inner = slice(frames, len(error) - frames)

    def rms(e):
        return round(float(np.sqrt((e[inner] ** 2).sum(axis=1).mean())), 4)

    return {"ate_m": round(float(np.sqrt((error ** 2).sum(axis=1).mean())), 4), "ate_moving_mean_m": rms(slow),
            "ate_frame_m": rms(error - slow)}


def sim_config(world_name: str, model: str, seed: int, frames: int, traffic_per_km: float,
               instant: bool = False) -> SimConfig:
    """The drive to score: the default world's, or the demo's (its town, frame rate and sensor);
    ``instant``: each scan taken at one instant instead of over a revolution."""
    if world_name == "demo":
        return SimConfig(frames=frames, seed=seed, world=dataclasses.replace(DEMO_WORLD, traffic_per_km=traffic_per_km),
                         drive=DEMO_DRIVE, lidar=dataclasses.replace(DEMO_LIDAR, model=model, rolling=not instant))
    return SimConfig(frames=frames, seed=seed, lidar=Lidar(model=model, rolling=not instant),
                     world=WorldParams(traffic_per_km=traffic_per_km), drive=DriveParams())


def drift(model: str, seed: int, frames: int, traffic_per_km: float, world_name: str = "default",
          instant: bool = False) -> dict:
    seq = SimSequence(sim_config(world_name, model, seed, frames, traffic_per_km, instant))
    odometry = LidarOdometry(kiss_config(deskew=not instant))  # an unskewed scan is registered as it is
    estimate, truth = [], []
    t0 = time.perf_counter()
    for i in range(frames):
        pose = odometry.step(seq.scan(i).points[:, :3])
        estimate.append(pose)
        truth.append(seq.lidar_pose(i))
    seconds = time.perf_counter() - t0
    estimate, truth = np.array(estimate), np.array(truth)
    score = relative_drift(estimate, truth, SEGMENTS_M)
    scores = {k: round(v, 4) if isinstance(v, float) else v for k, v in score.items()}
    return {"world": world_name, "lidar": model, "instant": instant, "seed": seed, "frames": frames, "fps": seq.fps,
            "traffic_per_km": traffic_per_km, **scores, **error_split(estimate, truth),
            "seconds": round(seconds, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "sim_odometry.json")
    ap.add_argument("--lidars", nargs="*", default=["hdl64", "vlp16"])
    ap.add_argument("--world", choices=("default", "demo"), default="default")
    ap.add_argument("--instant", action="store_true", help="scans taken at one instant, registered without "
                    "deskewing: what the skew of a revolution adds")
    ap.add_argument("--seeds", nargs="*", type=int, default=None, help="default: 0 11 (demo: its seed)")
    ap.add_argument("--frames", type=int, default=None, help="default: 1500 (demo: its frames)")
    ap.add_argument("--traffic", nargs="*", type=float, default=None, help="cars per km and direction "
                    "(default: the world's own)")
    args = ap.parse_args()
    demo = args.world == "demo"
    if args.seeds is None:
        args.seeds = [DEMO_SEED] if demo else [0, 11]
    if args.frames is None:
        args.frames = DEMO_FRAMES if demo else 1500
    if args.traffic is None:
        args.traffic = [(DEMO_WORLD if demo else WorldParams()).traffic_per_km]
    rows = []
    for model in args.lidars:
        for seed in args.seeds:
            for traffic in args.traffic:
                rows.append(drift(model, seed, args.frames, traffic, args.world, args.instant))
                print(json.dumps(rows[-1]), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    given = " ".join(f"--{k.replace('_', '-')} {' '.join(map(str, v)) if isinstance(v, list) else v}"
                     for k, v in vars(args).items() if k not in ("out", "instant"))
    result = {"command": f"python benchmarks/sim_odometry.py {given}" + (" --instant" if args.instant else ""),
              "load_average": os.getloadavg(), "published": PUBLISHED, "rows": rows}
    args.out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
