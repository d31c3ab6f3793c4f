"""A plain folder of images, in natural order (``2.jpg`` before ``10.jpg``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io import list_images, read_image
from ..types import Frame


def frame_rate_from_times(folder: Path, paths: list[Path]) -> tuple[float | None, np.ndarray | None]:
    """Frame rate and timestamps from a ``times.txt`` (one time in seconds per image) in the folder or beside it.

    KITTI-style layouts keep ``times.txt`` next to ``image_0/``; the recent-frame window and the
    evaluation's continuity threshold both depend on the frame rate. When the file lists more
    times than there are images and the images are numbered (``000042.png``), the numbers index it.
    """
    count = len(paths)
    for candidate in (folder / "times.txt", folder.parent / "times.txt"):
        if not candidate.is_file():
            continue
        try:
            times = np.loadtxt(candidate, dtype=np.float64, ndmin=1)
        except ValueError:
            continue
        if times.ndim == 1 and times.size > count and all(p.stem.isdigit() for p in paths):
            numbers = np.array([int(p.stem) for p in paths])
            if numbers.max() < times.size:
                times = times[numbers]
        if times.ndim == 1 and times.size == count and count > 1:
            step = float(np.median(np.diff(times)))
            if step > 0:
                return 1.0 / step, times
    return None, None


class ImageFolder:
    def __init__(self, path: str | Path, fps: float | None = None) -> None:
        self.root = Path(path)
        self.paths = list_images(self.root)
        self.name = self.root.name
        found_fps, self.times = frame_rate_from_times(self.root, self.paths)
        self.fps = fps if fps is not None else found_fps

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> Frame:
        path = self.paths[i]
        stamp = None if self.times is None else float(self.times[i])
        return Frame(index=i, image=read_image(path), name=path.name, timestamp=stamp)
