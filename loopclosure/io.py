"""Files: atomic writes, image reading with clear errors, natural ordering, HTMap's loop file."""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable, Iterable, Sequence

import numpy as np

from .errors import InputError, UnreadableFileError

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff", ".webp"}
# A folder holding this file is still being written (or its writer was interrupted); the file says by what.
INCOMPLETE_MARKER = ".loopclosure-incomplete"


def natural_key(path: str | Path) -> list:
    """Sort key that puts ``2.jpg`` before ``10.jpg``."""
    name = Path(path).name
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", name)]


def mark_incomplete(folder: Path, reason: str) -> None:
    """Mark ``folder`` as being written until :func:`mark_complete`; ``reason`` is what readers are told."""
    atomic_write_text(Path(folder) / INCOMPLETE_MARKER, reason.strip() + "\n")


def mark_complete(folder: Path) -> None:
    (Path(folder) / INCOMPLETE_MARKER).unlink(missing_ok=True)


def check_complete(path: str | Path, levels: int = 3) -> None:
    """An ``InputError`` when ``path`` or one of its ``levels`` parents is marked incomplete.

    A generated sequence is read through its sub-folders (``OUT/sequences/00/image_0``, three
    levels down), so the mark at its root must stop every one of them.
    """
    path = Path(path)
    for folder in [path, *list(path.parents)[:levels]]:
        marker = folder / INCOMPLETE_MARKER
        if marker.is_file():
            try:
                reason = " ".join(marker.read_text().split())
            except OSError:
                reason = "its writer did not finish"
            raise InputError(f"{folder} is incomplete: {reason}")


def list_images(folder: str | Path) -> list[Path]:
    """The image files of a folder in natural order; an error when there are none or it is incomplete."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such folder")
    check_complete(folder)
    files = sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file()), key=natural_key)
    if not files:
        raise InputError(f"{folder}: no images ({', '.join(sorted(IMAGE_SUFFIXES))})")
    return files


def to_uint8(image: np.ndarray) -> np.ndarray:
    """Any grey/BGR/BGRA image of any integer or float depth as uint8 grey or BGR."""
    import cv2

    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.dtype == np.uint8:
        return image
    if image.dtype == np.uint16:
        return (image >> 8).astype(np.uint8)
    if np.issubdtype(image.dtype, np.floating):
        finite = np.nan_to_num(image, nan=0.0, posinf=1.0, neginf=0.0)
        scale = 255.0 if finite.max(initial=0) <= 1.0 else 1.0
        return np.clip(finite * scale, 0, 255).astype(np.uint8)
    return np.clip(image, 0, 255).astype(np.uint8)


def read_image(path: str | Path) -> np.ndarray:
    """An image as uint8 grey or BGR, or an ``InputError`` naming the file."""
    import cv2

    path = Path(path)
    try:
        data = np.fromfile(path, dtype=np.uint8)
    except OSError as exc:
        raise UnreadableFileError(f"{path}: cannot read ({exc.strerror})", str(path)) from None
    if data.size == 0:
        raise UnreadableFileError(f"{path}: empty file", str(path))
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise UnreadableFileError(f"{path}: not a readable image", str(path))
    return to_uint8(image)


def to_gray(image: np.ndarray) -> np.ndarray:
    import cv2

    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def check_output_folder(folder: str | Path, option: str = "--out") -> None:
    """The folder exists or can be created, and files can be written in it; else one ``InputError`` line.

    Commands call this before any work, so that an existing file, a path under a file or a
    read-only place is reported at once instead of after hours of processing.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{option} {folder}: is a file, not a folder")
    existing = folder
    while not existing.exists():  # the nearest existing ancestor is where the folder would be made
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing.exists() and not existing.is_dir():
        raise InputError(f"{option} {folder}: {existing} is a file, so no folder can be made under it")
    try:
        fd, probe = tempfile.mkstemp(dir=existing, prefix=".loopclosure-write-check.")
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise InputError(f"{option} {folder}: cannot write in {existing} ({reason})") from None
    os.close(fd)
    os.unlink(probe)


def current_umask() -> int:
    """The process's umask, read without changing it where the system allows (Linux)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # elsewhere the only way to read it is to set it
    os.umask(mask)
    return mask


def atomic_write(path: Path, write: Callable[[BinaryIO], object]) -> int:
    """Write a file through ``write(fh)`` so that a crash leaves either the old file or the new one,
    never half of one (a temporary file, fsynced, then renamed); returns the bytes written.

    The file gets the mode a plain ``open(path, "w")`` would give (0644 under the usual umask):
    ``mkstemp`` creates its file 0600, which would hide results from other users and web servers.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        if hasattr(os, "fchmod"):  # POSIX; Windows has no such modes
            os.fchmod(fd, 0o666 & ~current_umask())
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
            size = fh.tell()
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return size


def atomic_write_bytes(path: Path, data: bytes) -> None:
    atomic_write(path, lambda fh: fh.write(data))


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def format_loops(loops: Sequence[Iterable[int]]) -> str:
    """HTMap's sparse loop file: line i holds the tab-separated images that image i closes a loop with."""
    return "".join("\t".join(str(j) for j in row) + "\n" for row in loops)


def parse_loops(text: str) -> list[list[int]]:
    """Read HTMap's sparse loop file (tabs, spaces or commas between indices)."""
    rows = []
    for line in text.splitlines():
        rows.append([int(tok) for tok in re.split(r"[\s,]+", line.strip()) if tok])
    return rows
