"""Where the shipped default weights live, and reading a weights file with a clear error."""

from __future__ import annotations

from pathlib import Path

from loopclosure.errors import InputError

WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"


def default_weights(filename: str) -> Path:
    return WEIGHTS_DIR / filename


def resolve(path: str | Path | None, default_filename: str, what: str) -> Path:
    """The user's weights path, or the shipped default; an InputError naming the file when it is missing."""
    chosen = Path(path).expanduser() if path else default_weights(default_filename)
    if not chosen.is_file():
        hint = "" if path else " (the package's default weights are missing; reinstall, or train them: see `loopclosure train --help`)"
        raise InputError(f"{what} weights {chosen}: no such file{hint}")
    return chosen


def load_torch(path: Path, what: str) -> dict:
    """A dict saved with torch.save (tensors and plain values only; no pickled code is run)."""
    import torch

    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for a bad file; the user needs the file name
        raise InputError(f"{what} weights {path}: not a readable torch file ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict):
        raise InputError(f"{what} weights {path}: expected a dict, got {type(data).__name__}")
    return data
