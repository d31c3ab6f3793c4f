"""Descriptors computed offline and read from disk: one matrix (a row per image) or one file per image."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence, get_args

import numpy as np

from loopclosure.distances import distance
from loopclosure.errors import ConfigError, InputError
from loopclosure.types import Frame, Metric


def _load_array(path: Path, what: str) -> tuple[np.ndarray, np.ndarray | None]:
    """The descriptor matrix (or vector) of a .npy/.npz file, and its image names when the .npz holds them."""
    try:
        if path.suffix == ".npz":
            with np.load(path, allow_pickle=False) as data:
                keys = [k for k in data.files if k != "names"]
                key = "descriptors" if "descriptors" in data.files else (keys[0] if len(keys) == 1 else None)
                if key is None:
                    raise InputError(f"{what} {path}: expected an array 'descriptors' (and optionally 'names'), "
                                     f"found {data.files}")
                return data[key], (data["names"].astype(str) if "names" in data.files else None)
        return np.load(path, allow_pickle=False), None
    except (OSError, ValueError) as exc:
        raise InputError(f"{what} {path}: not a readable .npy/.npz file ({exc})") from None


class PrecomputedDescriptor:
    """Rows of a descriptor matrix, or per-image files, keyed by frame index or by image name.

    ``path``: a ``.npy``/``.npz`` matrix with one row per image (an ``.npz`` may add ``names``),
    or a folder of ``<key>.npy`` files (key = the index, or the image name without suffix).
    ``metric`` must be declared: the plugin cannot know how its vectors compare. The default
    threshold is the median distance between consecutive rows, like the learned descriptors'.
    """

    def __init__(self, path: str, metric: str, key: str = "index", t_nn: float | None = None,
                 name: str = "precomputed") -> None:
        if metric not in get_args(Metric):
            raise ConfigError(f"precomputed: metric must be one of {', '.join(get_args(Metric))}, got {metric!r}")
        if key not in ("index", "name"):
            raise ConfigError(f"precomputed: key must be 'index' or 'name', got {key!r}")
        self.name = name
        self.metric = metric
        self.key = key
        self.path = Path(path).expanduser()
        self.matrix: np.ndarray | None = None
        self.rows: dict[str, int] = {}
        if self.path.is_dir():
            files = sorted(self.path.glob("*.npy"))
            if not files:
                raise InputError(f"precomputed descriptors {self.path}: no .npy files")
            first, _ = _load_array(files[0], "precomputed descriptor")
            self.dim = int(np.asarray(first).size)
            sample = [_load_array(f, "precomputed descriptor")[0].ravel() for f in files[:500]]
            sample = [s for s in sample if s.size == self.dim]
        elif self.path.is_file():
            matrix, names = _load_array(self.path, "precomputed descriptors")
            if matrix.ndim != 2 or matrix.shape[0] == 0 or not np.issubdtype(matrix.dtype, np.number):
                raise InputError(f"precomputed descriptors {self.path}: expected a numeric matrix, one row per image; "
                                 f"got shape {matrix.shape} dtype {matrix.dtype}")
            if key == "name" and names is None:
                raise InputError(f"precomputed descriptors {self.path}: key=name needs an .npz with a 'names' array")
            self.matrix = matrix.astype(np.float64, copy=False)
            self.dim = int(matrix.shape[1])
            if names is not None:
                self.rows = {_stem(n): i for i, n in enumerate(names)}
            sample = list(self.matrix[:2000])
        else:
            raise InputError(f"precomputed descriptors {self.path}: no such file or folder")
        if t_nn:
            self.default_t_nn = float(t_nn)
        else:
            steps = [distance(metric, a, b[None])[0] for a, b in zip(sample, sample[1:])]
            if not steps:
                raise InputError(f"precomputed descriptors {self.path}: one descriptor only; set descriptor.options.t_nn")
            self.default_t_nn = float(np.median(steps))

    def _lookup(self, frame: Frame) -> np.ndarray:
        label = frame.name or str(frame.index)
        if self.matrix is not None:
            row = frame.index if self.key == "index" else self.rows.get(_stem(frame.name))
            if row is None or not 0 <= row < len(self.matrix):
                raise InputError(f"precomputed descriptors {self.path}: no row for image {label} "
                                 f"(key={self.key}, {len(self.matrix)} rows)")
            return self.matrix[row]
        stem = str(frame.index) if self.key == "index" else _stem(frame.name)
        file = self.path / f"{stem}.npy"
        if not file.is_file():
            raise InputError(f"precomputed descriptors: no file {file} for image {label}")
        vector = _load_array(file, "precomputed descriptor")[0].astype(np.float64).ravel()
        if vector.size != self.dim:
            raise InputError(f"precomputed descriptor {file} for image {label} has {vector.size} values, "
                             f"the others {self.dim}")
        return vector

    def describe(self, frame: Frame) -> np.ndarray:
        return self._lookup(frame)

    def describe_batch(self, frames: Sequence[Frame]) -> np.ndarray:
        return np.stack([self._lookup(f) for f in frames]) if frames else np.zeros((0, self.dim))


def _stem(name: str) -> str:
    """The image name without its suffix; folders stay (``summer/1.png`` and ``winter/1.png`` differ)."""
    return str(Path(str(name)).with_suffix(""))
