"""City Centre and New College (Cummins & Newman): left and right images joined side by side.

The published folders hold the two cameras interleaved (``0001.jpg`` left, ``0002.jpg`` right,
...); a folder with ``Left``/``Right`` subfolders also works. The study, like HTMap, joins each
pair into one image (``0001_0002.jpg``) so that image i of the sequence is pair i.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import InputError
from ..io import list_images, read_image
from ..types import Frame


class StereoPairs:
    label = "pairs"

    def __init__(self, path: str | Path, step: int = 1) -> None:
        self.root = Path(path)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: no such folder")
        subdirs = {p.name.lower(): p for p in self.root.iterdir() if p.is_dir()}
        if "left" in subdirs and "right" in subdirs:
            left, right = list_images(subdirs["left"]), list_images(subdirs["right"])
            if len(left) != len(right):
                raise InputError(f"{self.root}: {len(left)} left but {len(right)} right images")
        else:
            images = list_images(subdirs.get("images", self.root))
            if len(images) % 2:
                raise InputError(f"{self.root}: an odd number of images ({len(images)}) cannot be left/right pairs")
            left, right = images[0::2], images[1::2]
        if step < 1:
            raise InputError(f"{self.label}: step must be >= 1, got {step}")
        self.pairs = list(zip(left, right))[::step]
        self.name = self.label
        self.fps = None

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, i: int) -> Frame:
        left, right = self.pairs[i]
        a, b = read_image(left), read_image(right)
        if a.ndim != b.ndim:
            a, b = (cv2.cvtColor(x, cv2.COLOR_GRAY2BGR) if x.ndim == 2 else x for x in (a, b))
        if b.shape[0] != a.shape[0]:
            b = cv2.resize(b, (round(b.shape[1] * a.shape[0] / b.shape[0]), a.shape[0]))
        return Frame(index=i, image=np.hstack([a, b]), name=f"{left.stem}_{right.stem}{left.suffix}")


class CityCentre(StereoPairs):
    label = "citycentre"


class NewCollege(StereoPairs):
    label = "newcollege"
