"""Dataset loaders by name; only the chosen loader's module is imported.

A SOURCE is a folder of images (natural order) or ``NAME:PATH`` for a dataset layout,
e.g. ``kitti:/data/kitti/sequences/00``, with loader options after ``?``:
``nordland:/data/nordland?step=10&scale=4``, ``bag:run.mcap?image=/camera/image_raw``. Plugins add loaders with ``register_datasets``.
"""

from __future__ import annotations

import importlib
import inspect
from pathlib import Path
from typing import Protocol, Sequence, runtime_checkable

from ..errors import InputError
from ..types import Frame
from .options import parse_spec

# name -> "module:factory", imported only when chosen
BUILTIN: dict[str, str] = {
    "folder": "loopclosure.datasets.folder:ImageFolder",
    "kitti": "loopclosure.datasets.kitti:KittiSequence",
    "citycentre": "loopclosure.datasets.stereo_pairs:CityCentre",
    "newcollege": "loopclosure.datasets.stereo_pairs:NewCollege",
    "stlucia": "loopclosure.datasets.stlucia:StLucia",
    "nordland": "loopclosure.datasets.nordland:Nordland",
    "sim": "loopclosure.sim.source:open_sim",
    "bag": "loopclosure.datasets.bag:BagSource",
}
# what `loopclosure plugins` says of each
DESCRIPTIONS: dict[str, str] = {
    "folder": "a folder of images in natural order (2.jpg before 10.jpg); the frame rate from a times.txt beside them",
    "kitti": "KITTI odometry sequence: image_2 or image_0, calib.txt, times.txt, poses",
    "citycentre": "City Centre (Cummins & Newman): left and right images joined side by side",
    "newcollege": "New College (Cummins & Newman): left and right images joined side by side",
    "stlucia": "St Lucia: an image folder with its GPS or pose file",
    "nordland": "Nordland: summer then winter as one sequence (winter revisits summer); step, scale, seasons",
    "sim": "a drive written by loopclosure sim (or sim:memory?frames=N&seed=S), with its ground-truth loops",
    "bag": "a ROS 1 .bag or ROS 2 bag (.db3, .mcap): bag:PATH?image=TOPIC[&info=TOPIC&every=K&start=S&duration=D&gt=TOPIC]",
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


def builtin_specs():
    """The built-in loaders as ``PluginSpec`` rows for ``loopclosure plugins`` (nothing is imported)."""
    from importlib import metadata

    from ..plugins import PluginSpec

    try:
        version = metadata.version("loopclosure")
    except metadata.PackageNotFoundError:  # run from a source tree without installing
        version = ""
    return [PluginSpec("dataset", name, _factory, DESCRIPTIONS.get(name, ""), target.partition(":")[0],
                       "loopclosure", version) for name, target in sorted(BUILTIN.items())]


def _factory(name: str):
    from .. import plugins

    if name in BUILTIN:
        module, _, attr = BUILTIN[name].partition(":")
        return getattr(importlib.import_module(module), attr)
    if name in plugins.registry()["dataset"]:
        return plugins.get_spec("dataset", name).factory
    raise InputError(f"unknown dataset kind {name!r} (known: {', '.join(available())})")


def open_source(spec: str | Path, **options) -> FrameSource:
    """Open a folder of images or a ``NAME:PATH?key=value&...`` dataset spec (see ``options.py``)."""
    text = str(spec)
    if Path(text).exists():  # an existing path is a plain folder, even with ":" or "?" in it
        return _build("folder", text, options)
    head, parsed = parse_spec(text)
    options = {**parsed, **options}
    name, sep, rest = head.partition(":")
    if sep and len(name) > 1 and not Path(head).exists():  # "C:\\..." and existing paths are plain folders
        return _build(name, rest, options)
    return _build("folder", head, options)


def _build(name: str, path: str, options: dict) -> FrameSource:
    factory = _factory(name)
    try:
        inspect.signature(factory).bind(path, **options)
    except TypeError as exc:
        raise InputError(f"dataset {name!r}: {exc} (options are given as NAME:PATH?key=value&key=value)") from None
    return factory(path, **options)


def frames_of(source: Sequence[Frame]):
    for i in range(len(source)):
        yield source[i]


@runtime_checkable
class GroundTruthSource(Protocol):
    """A source that knows its own loop ground truth (from poses, GPS, or its layout)."""

    def ground_truth(self, **options): ...
