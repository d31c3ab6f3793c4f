"""Nordland: the summer traversal followed by the winter one, as one sequence, so that winter
frame k revisits summer frame k. ``step`` keeps every step-th frame of each season; ``scale``
enlarges tiny images (the 64x32 set) so that local features find keypoints. One season alone
(``seasons=summer``) is a session of its own, e.g. the map a later ``seasons=winter`` run
localises against (``loopclosure run ... --map``)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..io import list_images, read_image
from ..types import Frame


class Nordland:
    def __init__(self, path: str | Path, seasons: str = "summer,winter", step: int = 1, scale: float = 1.0,
                 limit: int | None = None) -> None:
        self.root = Path(path)
        names = [s.strip() for s in str(seasons).split(",") if s.strip()]
        if not names:
            raise InputError(f"nordland: seasons needs one or more folder names, got {seasons!r}")
        missing = [s for s in names if not (self.root / s).is_dir()]
        if missing:
            raise InputError(f"{self.root}: no season folder(s) {', '.join(missing)}")
        if step < 1 or scale <= 0:
            raise InputError(f"nordland: step must be >= 1 and scale > 0 (got step={step}, scale={scale})")
        per_season = [list_images(self.root / s) for s in names]
        count = min(len(p) for p in per_season)  # the traversals are frame-aligned; keep the common part
        keep = list(range(0, count, step))[:limit]
        self.seasons = names
        self.per_season = len(keep)
        self.paths = [(s, p[k]) for s, p in zip(names, per_season) for k in keep]
        self.scale = scale
        self.name = "nordland-" + "-".join(names)
        self.fps = None

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, i: int) -> Frame:
        season, path = self.paths[i]
        image = read_image(path)
        if self.scale != 1.0:
            image = cv2.resize(image, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_LINEAR)
        return Frame(index=i, image=image, name=f"{season}/{path.name}")

    def ground_truth(self, tolerance: int = 0):
        """Frame k of every later season matches frame k (+- ``tolerance``) of each earlier season."""
        from ..groundtruth.loops import GroundTruth

        m, rows, cols = self.per_season, [], []
        for later in range(1, len(self.seasons)):
            for earlier in range(later):
                for d in range(-tolerance, tolerance + 1):
                    k = np.arange(max(0, -d), min(m, m - d))
                    rows.append(later * m + k)
                    cols.append(earlier * m + k + d)
        r, c = np.concatenate(rows), np.concatenate(cols)
        n = len(self)
        return GroundTruth.from_matrix(sp.csr_matrix((np.ones(r.size, bool), (r, c)), shape=(n, n)),
                                       source=f"nordland:{self.root}")
