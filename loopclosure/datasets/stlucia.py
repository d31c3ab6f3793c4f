"""St Lucia (Glover et al.): an image folder (``PATH`` or ``PATH/images``) and, for ground truth,
a GPS or pose file (``gps=FILE``, or ``PATH/gps.txt``/``PATH/poses.txt``): latitude longitude
columns (``latlon=true``, the default for ``gps.txt``) or x y [z] metres."""

from __future__ import annotations

from pathlib import Path

from ..errors import InputError
from ..io import list_images, read_image
from ..types import Frame


class StLucia:
    def __init__(self, path: str | Path, gps: str | None = None, latlon: bool | None = None,
                 fps: float = 15.0, step: int = 1) -> None:
        self.root = Path(path)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: no such St Lucia folder")
        folder = self.root / "images" if (self.root / "images").is_dir() else self.root
        if step < 1:
            raise InputError(f"stlucia: step must be >= 1, got {step}")
        self.paths = list_images(folder)[::step]
        self.step = step
        self.name = "stlucia"
        self.fps = fps / step
        candidates = [Path(gps)] if gps else [self.root / "gps.txt", self.root / "poses.txt"]
        self.gps_file = next((p for p in candidates if p.is_file()), None)
        self.latlon = latlon if latlon is not None else (self.gps_file is not None and self.gps_file.name == "gps.txt")

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> Frame:
        return Frame(index=i, image=read_image(self.paths[i]), name=self.paths[i].name)

    def ground_truth(self, distance: float = 10.0, exclude: int = 300):
        """Loops: GPS fixes closer than ``distance`` m and more than ``exclude`` frames apart."""
        from ..groundtruth.poses import ground_truth_from_poses, latlon_to_metres, read_poses

        if self.gps_file is None:
            raise InputError(f"{self.root}: no gps.txt/poses.txt (give stlucia:PATH?gps=FILE)")
        positions, _ = read_poses(self.gps_file)
        positions = positions[::self.step]
        if len(positions) < len(self):
            raise InputError(f"{self.gps_file}: {len(positions)} fixes for {len(self)} images")
        positions = positions[:len(self)]
        if self.latlon:
            positions = latlon_to_metres(positions[:, :2])
        return ground_truth_from_poses(positions, None, distance, None, exclude, source=str(self.gps_file))
