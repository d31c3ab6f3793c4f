"""Per-image compute time of every installed global descriptor, batched and one image at a time.

    python benchmarks/descriptor_speed.py --out benchmarks/results/descriptor_speed.json

Frames are the RTAB-Map samples (512 x 384) when ../shared/data is present, else synthetic
640 x 480 images; each plugin resizes them itself, so the time includes its resizing. LoST
gets synthetic labels through the ``frame-labels`` segmenter; ``precomputed`` and
``external`` compute nothing of their own and are skipped. The load average is recorded:
on a shared machine other work slows every wall-clock figure, so the CPU time the process
used is reported too (``*_cpu_*``: the cost of the work itself, summed over its threads).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import machine  # benchmarks/machine.py, beside this script

ROOT = Path(__file__).resolve().parents[1]
SAMPLES = ROOT.parent / "shared" / "data" / "rtabmap_samples" / "samples"
SKIP = {"precomputed": "reads descriptors computed elsewhere", "external": "runs the user's own function"}
OPTIONS = {"lost": {"segmenter": "frame-labels"}}


def load_frames(n: int):
    from loopclosure.io import list_images, read_image
    from loopclosure.types import Frame

    rng = np.random.default_rng(0)
    if SAMPLES.is_dir():
        paths = list_images(SAMPLES)
        images = [read_image(paths[i % len(paths)]) for i in range(n)]
        source = f"RTAB-Map samples {images[0].shape[1]}x{images[0].shape[0]}"
    else:
        images = [rng.integers(0, 255, (480, 640, 3), dtype=np.uint8) for _ in range(n)]
        source = "synthetic 640x480"
    frames = []
    for i, image in enumerate(images):
        labels = np.zeros(image.shape[:2], np.int64)
        labels[image.shape[0] // 2:] = 1 + i % 3  # two label regions, enough for LoST's timing
        frames.append(Frame(i, image, name=str(i), labels=labels))
    return frames, source


def time_plugin(descriptor, frames, batch: int, singles: int, repeats: int) -> dict:
    descriptor.describe_batch(frames[:min(batch, 8)])  # warm-up: lazy initialisation, allocator
    batch_frames = frames[:batch]
    per_image, cpu_per_image = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        descriptor.describe_batch(batch_frames)
        per_image.append((time.perf_counter() - t0) / len(batch_frames))
        cpu_per_image.append((time.process_time() - c0) / len(batch_frames))
    single, cpu_single = [], []
    for frame in frames[:singles]:
        t0, c0 = time.perf_counter(), time.process_time()
        descriptor.describe(frame)
        single.append(time.perf_counter() - t0)
        cpu_single.append(time.process_time() - c0)
    best = min(per_image)
    return {"dim": int(descriptor.dim), "metric": descriptor.metric, "batch_size": len(batch_frames),
            "batch_ms_per_image": round(best * 1e3, 4), "batch_images_per_s": round(1.0 / best, 1),
            "single_ms_median": round(statistics.median(single) * 1e3, 3),
            "single_ms_p90": round(float(np.percentile(single, 90)) * 1e3, 3),
            # CPU time used by this process: what the work costs, whatever else runs on the machine
            "batch_cpu_ms_per_image": round(min(cpu_per_image) * 1e3, 4),
            "single_cpu_ms_median": round(statistics.median(cpu_single) * 1e3, 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, help="also write the JSON here")
    parser.add_argument("--only", nargs="*", help="descriptors to time, as names or NAME?key=value specs "
                        "(e.g. 'dipvae-r64?runtime=torch') [default: all installed]")
    parser.add_argument("--frames", type=int, default=256, help="frames per batch for the fast descriptors")
    parser.add_argument("--cnn-frames", type=int, default=32, help="frames per batch for backbone descriptors")
    parser.add_argument("--singles", type=int, default=30, help="single-image calls per descriptor")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--device", help="torch device for the learned descriptors [default: cuda if present]")
    args = parser.parse_args()

    from loopclosure import plugins
    from loopclosure.datasets.options import parse_spec

    load_before = round(os.getloadavg()[0], 2)
    frames, source = load_frames(max(args.frames, args.cnn_frames, args.singles))
    results = {}
    for spec in args.only or sorted(plugins.registry()["descriptor"]):
        name, given = parse_spec(spec)
        if name in SKIP:
            results[spec] = {"skipped": SKIP[name]}
            continue
        options = {**OPTIONS.get(name, {}), **given}
        if args.device and name not in ("phog",):
            options["device"] = args.device
        descriptor = plugins.create("descriptor", name, **options)
        backbone = name in ("netvlad", "netvlad-128", "gem", "lost")
        results[spec] = time_plugin(descriptor, frames, args.cnn_frames if backbone or name == "phog" else args.frames,
                                    args.singles, args.repeats)
        print(f"{spec}: {results[spec]}", file=sys.stderr)
    try:
        import torch

        torch_info = {"version": torch.__version__, "threads": torch.get_num_threads(),
                      "cuda": torch.cuda.get_device_name(0) if torch.cuda.is_available() else None}
    except ImportError:
        torch_info = None
    report = {"source": source, "cpu_count": os.cpu_count(), "cpu": machine.cpu(),
              "processor": platform.processor() or platform.machine(),
              "load_average_1min": {"before": load_before, "after": round(os.getloadavg()[0], 2)},
              "torch": torch_info, "device": args.device, "results": results}
    text = json.dumps(report, indent=2)
    print(text)
    if args.out:
        from loopclosure.io import atomic_write_text

        atomic_write_text(args.out, text + "\n")


if __name__ == "__main__":
    main()
