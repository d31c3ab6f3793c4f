"""Dataset loaders by name; only the chosen loader's module is imported.

A SOURCE is a folder of images (natural order) or ``NAME:PATH`` for a dataset layout,
e.g. ``kitti:/data/kitti/sequences/00``. Plugins add loaders with ``register_datasets``.
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Protocol, Sequence

from ..errors import InputError
from ..types import Frame

# name -> "module:factory", imported only when chosen
BUILTIN: dict[str, str] = {
    "folder": "loopclosure.datasets.folder:ImageFolder",
}


class FrameSource(Protocol):
    """A sequence of frames with what is known about the recording."""

    name: str
    fps: float | None

    def __len__(self) -> int: ...

    def __getitem__(self, i: int) -> Frame: ...


def available() -> list[str]:
    from .. import plugins

    return sorted(set(BUILTIN) | set(plugins.registry()["dataset"]))


def _factory(name: str):
    from .. import plugins

    if name in BUILTIN:
        module, _, attr = BUILTIN[name].partition(":")
        return getattr(importlib.import_module(module), attr)
    if name in plugins.registry()["dataset"]:
        return plugins.get_spec("dataset", name).factory
    raise InputError(f"unknown dataset kind {name!r} (known: {', '.join(available())})")


def open_source(spec: str | Path, **options) -> FrameSource:
    """Open a folder of images or a ``NAME:PATH`` dataset spec."""
    text = str(spec)
    name, sep, rest = text.partition(":")
    if sep and len(name) > 1 and not Path(text).exists():  # "C:\\..." and existing paths are plain folders
        return _factory(name)(rest, **options)
    return _factory("folder")(text, **options)


def frames_of(source: Sequence[Frame]):
    for i in range(len(source)):
        yield source[i]
