"""The ``sim`` dataset kind: a sequence written by ``loopclosure sim``, or one generated in memory.

``sim:DIR`` reads DIR (the folder ``loopclosure sim --out DIR`` wrote);
``sim:memory?frames=400&seed=3`` renders a fresh sequence frame by frame without touching the disk.
Both know their ground-truth loops (``ground_truth()``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..datasets.kitti import camera_matrix
from ..errors import InputError
from ..io import check_complete, read_image
from ..types import Frame
from .sequence import SimConfig, SimSequence
from .writer import sequence_dir

class WrittenSequence:
    """Frames (grey image, labels, timestamp) of a sequence on disk."""

    def __init__(self, path: str | Path) -> None:
        self.root = Path(path)
        check_complete(self.root, levels=0)  # world.json may be an earlier run's while a new one is written
        meta_path = self.root / "world.json"
        if not meta_path.is_file():
            raise InputError(f"{self.root}: not a generated sequence (no world.json; write one with loopclosure sim)")
        try:
            self.meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{meta_path}: unreadable ({exc})") from None
        self.seq_dir = sequence_dir(self.root)
        self.config = SimConfig.from_dict(self.meta["config"])
        self.times = np.loadtxt(self.seq_dir / "times.txt", ndmin=1)
        self.camera = camera_matrix(self.seq_dir / "calib.txt", "image_0")
        self.name = f"sim-seed{self.config.seed}"
        self.fps = float(self.meta["fps"])

    def __len__(self) -> int:
        return int(self.meta["frames"])

    def ground_truth(self):
        """The loops written beside the sequence (groundtruth/loops.txt)."""
        from ..groundtruth.loops import read_loops_txt

        return read_loops_txt(self.root / "groundtruth" / "loops.txt")

    def __getitem__(self, i: int) -> Frame:
        if not 0 <= i < len(self):
            raise IndexError(i)
        name = f"{i:06d}.png"
        labels_path = self.seq_dir / "labels" / name
        labels = read_image(labels_path) if labels_path.is_file() else None
        return Frame(index=i, image=read_image(self.seq_dir / "image_0" / name), name=name,
                     timestamp=float(self.times[i]), labels=labels, camera=self.camera)


def open_sim(path: str, frames: int = 600, seed: int = 0, width: int = 640, height: int = 480,
             appearance_change: float = 1.0):
    """The factory behind ``sim:DIR`` and ``sim:memory?frames=N&seed=S&width=W&height=H``."""
    if path in ("", "memory"):
        try:
            return SimSequence(SimConfig(frames=int(frames), seed=int(seed), width=int(width), height=int(height),
                                         appearance_change=float(appearance_change)))
        except (TypeError, ValueError) as exc:
            raise InputError(f"sim:memory: {exc}") from None
    if not Path(path).is_dir():
        raise InputError(f"sim:{path}: no such folder (write one with loopclosure sim --out {path}, "
                         "or use sim:memory?frames=N)")
    return WrittenSequence(path)
