"""Ground-truth loop matrices: one type, readers for every published format, and writers.

A ground truth says, for each query image i, which earlier images j < i show the same place.
Files differ in orientation (HTMap's and most matrices are lower triangular, a few are upper
triangular, RTAB-Map's is lower triangular in image order) so every reader keeps the union of
both orientations below the diagonal: a loop always closes with an earlier image.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..io import atomic_write_text, format_loops, parse_loops

# the variable names the published .mat files use for their matrix, in order of preference
MAT_VARIABLES = ("truth", "GT", "gt")


@dataclass(frozen=True)
class GroundTruth:
    """Loop ground truth of ``n`` images: a boolean CSR matrix, row = query, columns = earlier images."""

    matrix: sp.csr_matrix
    source: str = ""

    @classmethod
    def from_matrix(cls, matrix, source: str = "") -> "GroundTruth":
        """From any square dense or sparse 0/non-zero matrix, in either triangular orientation."""
        m = sp.csr_matrix(matrix, dtype=bool) if not sp.issparse(matrix) else matrix.tocsr().astype(bool)
        if m.shape[0] != m.shape[1]:
            raise InputError(f"{source or 'ground truth'}: matrix is {m.shape[0]}x{m.shape[1]}, not square")
        lower = sp.tril(m + m.T, k=-1, format="csr").astype(bool)
        lower.eliminate_zeros()
        lower.sort_indices()
        return cls(lower, source)

    @classmethod
    def from_rows(cls, rows: Sequence[Iterable[int]], n: int | None = None, source: str = "") -> "GroundTruth":
        """From per-query lists of matching image indices (0-based)."""
        rows = [np.asarray(sorted(set(int(j) for j in r)), dtype=np.int64) for r in rows]
        n = max(len(rows), 1 + max((int(r.max()) for r in rows if r.size), default=-1)) if n is None else n
        indptr = np.concatenate([[0], np.cumsum([r.size for r in rows] + [0] * (n - len(rows)))])
        indices = np.concatenate(rows + [np.zeros(0, np.int64)])
        if indices.size and (indices.min() < 0 or indices.max() >= n):
            raise InputError(f"{source or 'ground truth'}: an image index lies outside 0..{n - 1}")
        m = sp.csr_matrix((np.ones(indices.size, bool), indices, indptr), shape=(n, n))
        return cls.from_matrix(m, source)

    @property
    def n(self) -> int:
        return int(self.matrix.shape[0])

    @property
    def positives(self) -> int:
        return int(self.matrix.nnz)

    def matches(self, i: int) -> np.ndarray:
        """The sorted earlier images that show the same place as image ``i``."""
        if i >= self.n:
            return np.zeros(0, np.int64)
        m = self.matrix
        return m.indices[m.indptr[i]:m.indptr[i + 1]].astype(np.int64)

    def first(self, n: int) -> "GroundTruth":
        """The ground truth of the first ``n`` images only (loops close with earlier images, so it is exact)."""
        return GroundTruth(self.matrix[:n, :n].tocsr(), f"{self.source} (first {n} of {self.n} images)")

    def has_loop(self, i: int) -> bool:
        return i < self.n and self.matrix.indptr[i + 1] > self.matrix.indptr[i]

    def any_within(self, i: int, lo: int, hi: int) -> bool:
        """Whether query ``i`` has a positive in the inclusive column range [lo, hi]."""
        row = self.matches(i)
        k = np.searchsorted(row, lo)
        return bool(k < row.size and row[k] <= hi)

    def queries_with_loops(self) -> int:
        return int(np.count_nonzero(np.diff(self.matrix.indptr)))

    def rows(self) -> list[list[int]]:
        return [self.matches(i).tolist() for i in range(self.n)]

    def subsample(self, keep: Sequence[int]) -> "GroundTruth":
        """The ground truth of the images ``keep`` (in that order), e.g. every 10th frame."""
        keep = np.asarray(keep, dtype=np.int64)
        sym = self.matrix + self.matrix.T
        return GroundTruth.from_matrix(sym[keep][:, keep], self.source)


# --- readers ----------------------------------------------------------------------------------


def read_mat(path: str | Path, variable: str | None = None) -> GroundTruth:
    """A MATLAB matrix (HTMap's ``truth``, or the one square matrix the file holds)."""
    import scipy.io

    path = Path(path)
    try:
        data = scipy.io.loadmat(path)
    except NotImplementedError:  # MATLAB v7.3 files are HDF5 (none of the published ones are)
        raise InputError(f"{path}: MATLAB v7.3 (HDF5) files are not supported; re-save with -v7") from None
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .mat file ({exc})") from None
    names = [k for k in data if not k.startswith("__")]
    if variable is not None:
        if variable not in data:
            raise InputError(f"{path}: no variable {variable!r} (has: {', '.join(names)})")
        chosen = variable
    else:
        square = [k for k in names if getattr(data[k], "ndim", 0) == 2 and data[k].shape[0] == data[k].shape[1]]
        preferred = [k for k in MAT_VARIABLES if k in square]
        if not preferred and len(square) != 1:
            raise InputError(f"{path}: cannot tell which variable is the loop matrix ({', '.join(names)}); "
                             "name it, e.g. FILE.mat?var=truth")
        chosen = (preferred or square)[0]
    return GroundTruth.from_matrix(sp.csr_matrix(np.asarray(data[chosen]) != 0), f"{path}:{chosen}")


_RANGE = re.compile(r"^\s*(\d+)\s*(?::\s*(\d+))?\s*$")


def parse_ranges(text: str, where: str = "") -> list[int]:
    """``"3:5;9"`` -> [3, 4, 5, 9] (inclusive ranges, ``;``-separated)."""
    out: list[int] = []
    for part in filter(None, (p.strip() for p in text.split(";"))):
        m = _RANGE.match(part)
        if not m:
            raise InputError(f"{where}: bad range {part!r} (expected a or a:b)")
        a, b = int(m.group(1)), int(m.group(2) or m.group(1))
        out.extend(range(min(a, b), max(a, b) + 1))
    return out


def format_ranges(indices: Iterable[int]) -> str:
    """[3, 4, 5, 9] -> ``"3:5;9"``."""
    idx = sorted(set(int(i) for i in indices))
    parts, k = [], 0
    while k < len(idx):
        start = k
        while k + 1 < len(idx) and idx[k + 1] == idx[k] + 1:
            k += 1
        parts.append(str(idx[start]) if start == k else f"{idx[start]}:{idx[k]}")
        k += 1
    return ";".join(parts)


def read_loops_csv(path: str | Path) -> GroundTruth:
    """The 2023 study's corrected CSV: ``#`` comments, then ``img,index,loops`` with ``a:b;c:d`` ranges."""
    path = Path(path)
    rows: dict[int, list[int]] = {}
    header_seen = False
    for lineno, line in enumerate(_read_text(path).splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        if not header_seen:
            header_seen = True
            if line.replace(" ", "").lower().startswith("img,index"):
                continue
        parts = line.split(",")
        if len(parts) < 2 or not parts[1].strip().isdigit():
            raise InputError(f"{path}:{lineno}: expected img,index,loops, got {line!r}")
        rows[int(parts[1])] = parse_ranges(parts[2] if len(parts) > 2 else "", f"{path}:{lineno}")
    if not rows:
        raise InputError(f"{path}: no rows")
    n = max(rows) + 1
    return GroundTruth.from_rows([rows.get(i, []) for i in range(n)], n, str(path))


def read_bmp(path: str | Path) -> GroundTruth:
    """RTAB-Map's ``samples_GT.bmp``: 255 = same place; row i / column j = image i / j (0-based)."""
    from ..io import read_image, to_gray

    image = to_gray(read_image(path))
    return GroundTruth.from_matrix(sp.csr_matrix(image >= 128), str(path))


def read_loops_txt(path: str | Path) -> GroundTruth:
    """HTMap's sparse loop file as a ground truth: line i = the images i matches."""
    rows = parse_loops(_read_text(Path(path)))
    return GroundTruth.from_rows(rows, None, str(path))


def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None


# --- writers ----------------------------------------------------------------------------------


def write_loops_txt(gt: GroundTruth, path: str | Path) -> None:
    """HTMap's sparse format: line i = tab-separated matching images of query i."""
    atomic_write_text(Path(path), format_loops(gt.rows()))


def write_loops_csv(gt: GroundTruth, path: str | Path, names: Sequence[str] | None = None,
                    comments: Sequence[str] = ()) -> None:
    """The corrected-CSV format: ``img,index,loops`` with inclusive ``a:b`` ranges."""
    lines = [f"# {c}" for c in comments] + ["img,index,loops"]
    for i in range(gt.n):
        name = names[i] if names is not None else str(i)
        lines.append(f"{name},{i},{format_ranges(gt.matches(i))}")
    atomic_write_text(Path(path), "\n".join(lines) + "\n")


# --- the dispatcher ---------------------------------------------------------------------------
