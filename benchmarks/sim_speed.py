"""Generation speed of the synthetic world: camera and LiDAR frames per second, and time to disk.

    python benchmarks/sim_speed.py --frames 200 --size 640x480 --out benchmarks/results/sim_speed.json

Renders ``--frames`` frames of a default world (camera grey, camera grey+colour, LiDAR), then writes
``--write-frames`` frames in the KITTI layout with ``loopclosure sim``'s writer and extrapolates the
time for ``--target`` frames (20,000 by default) from the measured rate. Texture generation on first
sight of a building is included, as in a real run. The load average is recorded: on a shared
machine it explains slow figures.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time
from pathlib import Path

from loopclosure.sim.commands import parse_size
from loopclosure.sim.sequence import SimConfig, SimSequence
from loopclosure.sim.writer import write_sequence


def _rate(fn, indices) -> tuple[float, float]:
    """Frames per second of wall-clock time, and per second of this process's CPU time."""
    t0, c0 = time.perf_counter(), time.process_time()
    for i in indices:
        fn(i)
    return len(indices) / (time.perf_counter() - t0), len(indices) / (time.process_time() - c0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=200, help="frames rendered per measurement")
    ap.add_argument("--write-frames", type=int, default=200, help="frames written to disk")
    ap.add_argument("--target", type=int, default=20000, help="sequence length to extrapolate to")
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, help="JSON file to write (printed in any case)")
    args = ap.parse_args()
    width, height = parse_size(args.size)
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    seq = SimSequence(SimConfig(frames=max(args.frames, args.write_frames), seed=args.seed, width=width, height=height))
    setup_s = time.perf_counter() - t0
    indices = list(range(args.frames))
    camera_fps = _rate(lambda i: seq.image(i), indices)  # first sight of each building: textures made here
    camera_cached_fps = _rate(lambda i: seq.image(i), indices)
    color_fps = _rate(lambda i: seq.image(i, color=True), indices)
    lidar_fps = _rate(seq.scan, indices)
    points = int(seq.scan(0).points.shape[0])
    with tempfile.TemporaryDirectory() as tmp:
        write_seq = SimSequence(SimConfig(frames=args.write_frames, seed=args.seed + 1, width=width, height=height))
        t0, c0 = time.perf_counter(), time.process_time()
        write_sequence(write_seq, Path(tmp), workers=args.workers)
        write_s = time.perf_counter() - t0
        write_cpu_s = time.process_time() - c0
        disk_mb = sum(f.stat().st_size for f in Path(tmp).rglob("*") if f.is_file()) / 1e6
    result = {
        "size": f"{width}x{height}", "frames": args.frames, "lidar_beams": seq.lidar.beams,
        "lidar_azimuths": seq.lidar.azimuths, "lidar_points_per_scan": points,
        "world_and_trajectory_setup_s": round(setup_s, 3),
        "camera_fps_first_sight": round(camera_fps[0], 2), "camera_fps": round(camera_cached_fps[0], 2),
        "camera_color_fps": round(color_fps[0], 2), "lidar_fps": round(lidar_fps[0], 2),
        # per second of CPU time: what one uncontended core gives (wall-clock figures suffer on a shared machine)
        "camera_fps_per_cpu_s": round(camera_cached_fps[1], 2), "camera_color_fps_per_cpu_s": round(color_fps[1], 2),
        "lidar_fps_per_cpu_s": round(lidar_fps[1], 2),
        "write_frames": args.write_frames, "write_workers": args.workers, "write_s": round(write_s, 2),
        "write_fps": round(args.write_frames / write_s, 2),
        "write_fps_per_cpu_s": round(args.write_frames / write_cpu_s, 2) if args.workers == 1 else None,
        "disk_mb_per_frame": round(disk_mb / args.write_frames, 3),
        f"extrapolated_{args.target}_frames_min": round(args.target / (args.write_frames / write_s) / 60, 1),
        f"extrapolated_{args.target}_frames_min_per_cpu": (round(args.target / (args.write_frames / write_cpu_s) / 60, 1)
                                                             if args.workers == 1 else None),
        f"extrapolated_{args.target}_frames_disk_gb": round(disk_mb / args.write_frames * args.target / 1e3, 1),
        "load_average_before": round(load_before, 2), "load_average_after": round(os.getloadavg()[0], 2),
        "cpus": os.cpu_count(), "machine": platform.processor() or platform.machine(),
    }
    text = json.dumps(result, indent=2)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
