"""Write a generated sequence in the KITTI odometry layout, with labels and ground-truth loops.

    OUT/sequences/00/image_0/000000.png    grey camera (also a plain image folder for ``loopclosure run``)
    OUT/sequences/00/image_2/000000.png    colour camera (same viewpoint as image_0)
    OUT/sequences/00/labels/000000.png     per-pixel semantic labels (textures.LABEL_NAMES)
    OUT/sequences/00/velodyne/000000.bin   float32 x, y, z, intensity
    OUT/sequences/00/{calib,times,poses}.txt and OUT/poses/00.txt (camera 0 poses, KITTI convention)
    OUT/groundtruth/loops.txt (HTMap sparse) and loops.csv (img,index,loops)
    OUT/world.json                         the configuration that regenerates every byte; written last

Frame files are written to a temporary name and renamed, so none is ever half-written. While the
sequence is written, ``OUT/.loopclosure-incomplete`` marks it: every loader refuses a marked folder
(``io.check_complete``), so an interrupted ``sim`` is never read as a shorter sequence.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Callable

import numpy as np

from ..io import atomic_write_text, mark_complete, mark_incomplete
from . import groundtruth as gt
from .sequence import SimConfig, SimSequence
from .textures import LABEL_NAMES

SEQUENCE = "00"
STEREO_BASELINE = 0.54  # metres, KITTI's; the right camera is described in calib.txt but not rendered


def sequence_dir(out: Path) -> Path:
    return Path(out) / "sequences" / SEQUENCE


def _put(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


_worker_seq: SimSequence | None = None


def _init_worker(config: dict) -> None:
    global _worker_seq
    _worker_seq = SimSequence(SimConfig.from_dict(config))


def _write_frames(args: tuple[str, list[int], bool, bool]) -> int:
    out, indices, color, lidar = args
    seq = _worker_seq
    root = Path(out)
    for i in indices:
        im = seq.image(i, color=color)
        name = f"{i:06d}"
        _put(root / "image_0" / f"{name}.png", _png(im.gray))
        _put(root / "labels" / f"{name}.png", _png(im.labels))
        if color:
            _put(root / "image_2" / f"{name}.png", _png(im.color))
        if lidar:
            _put(root / "velodyne" / f"{name}.bin", seq.scan(i).points.astype(np.float32).tobytes())
    return len(indices)


def kitti_calib(seq: SimSequence) -> str:
    K = seq.camera.K
    P0 = np.hstack([K, np.zeros((3, 1))])
    P1 = P0.copy()
    P1[0, 3] = -K[0, 0] * STEREO_BASELINE
    rows = {"P0": P0, "P1": P1, "P2": P0, "P3": P1, "Tr": seq.camera_from_lidar[:3, :4]}
    return "".join(f"{key}: " + " ".join(f"{v:.12e}" for v in m.ravel()) + "\n" for key, m in rows.items())


def kitti_poses(seq: SimSequence) -> str:
    """Camera 0 poses relative to the first camera frame, 3x4 row-major per line (KITTI's poses/NN.txt)."""
    first_inv = np.linalg.inv(seq.camera_pose(0))
    lines = []
    for i in range(len(seq)):
        P = first_inv @ seq.camera_pose(i)
        lines.append(" ".join(f"{v:.9e}" for v in P[:3, :4].ravel()))
    return "\n".join(lines) + "\n"


def write_sequence(seq: SimSequence, out: Path, color: bool = True, lidar: bool = True, workers: int = 1,
                   criterion: gt.LoopCriterion = gt.LoopCriterion(),
                   on_progress: Callable[[int, int], None] | None = None) -> Path:
    """Write every frame of ``seq`` under ``out``; returns the KITTI sequence folder."""
    out = Path(out)
    root = sequence_dir(out)
    mark_incomplete(out, "`loopclosure sim` did not finish writing it (interrupted?); run the same "
                         f"`loopclosure sim --out {out}` command again")
    for sub in ["image_0", "labels"] + (["image_2"] if color else []) + (["velodyne"] if lidar else []):
        (root / sub).mkdir(parents=True, exist_ok=True)
    n = len(seq)
    chunk = 25
    jobs = [(str(root), list(range(s, min(n, s + chunk))), color, lidar) for s in range(0, n, chunk)]
    done = 0
    if workers <= 1:
        global _worker_seq
        _worker_seq = seq
        try:
            for job in jobs:
                done += _write_frames(job)
                if on_progress:
                    on_progress(done, n)
        finally:
            _worker_seq = None
    else:
        with ProcessPoolExecutor(workers, initializer=_init_worker, initargs=(seq.config.as_dict(),)) as pool:
            for count in pool.map(_write_frames, jobs):
                done += count
                if on_progress:
                    on_progress(done, n)
    names = [f"{i:06d}.png" for i in range(n)]
    tr = seq.trajectory
    loops = seq.ground_truth_loops(criterion)
    atomic_write_text(out / "groundtruth" / "loops.txt", gt.format_htmap(loops))
    atomic_write_text(out / "groundtruth" / "loops.csv", gt.format_csv(loops, names, criterion))
    atomic_write_text(root / "calib.txt", kitti_calib(seq))
    atomic_write_text(root / "times.txt", "".join(f"{t:.6e}\n" for t in tr.t))
    poses = kitti_poses(seq)
    atomic_write_text(root / "poses.txt", poses)
    atomic_write_text(out / "poses" / f"{SEQUENCE}.txt", poses)
    meta = {"config": seq.config.as_dict(), "world": seq.world.describe(), "labels": LABEL_NAMES,
            "ground_truth": gt.criterion_record(criterion), "frames": n, "fps": seq.fps, "color": color, "lidar": lidar}
    atomic_write_text(out / "world.json", json.dumps(meta, indent=2) + "\n")
    mark_complete(out)
    return root
