"""A plain folder of images, in natural order (``2.jpg`` before ``10.jpg``)."""

from __future__ import annotations

from pathlib import Path

from ..io import list_images, read_image
from ..types import Frame


class ImageFolder:
    def __init__(self, path: str | Path, fps: float | None = None) -> None:
        self.root = Path(path)
        self.paths = list_images(self.root)
        self.name = self.root.name
        self.fps = fps

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> Frame:
        path = self.paths[i]
        return Frame(index=i, image=read_image(path), name=path.name)
