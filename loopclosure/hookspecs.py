"""The extension points of loopclosure: one ``register_*`` hook per plugin kind.

Each hook receives a ``register(name, factory, description="")`` callable. ``factory``
is called with the plugin's options (keyword arguments from the configuration) and
returns the plugin object, so nothing heavy is built until a plugin is chosen.
"""

from __future__ import annotations

from typing import Callable

import pluggy

hookspec = pluggy.HookspecMarker("loopclosure")
hookimpl = pluggy.HookimplMarker("loopclosure")

Register = Callable[..., None]


@hookspec
def register_descriptors(register: Register) -> None:
    """Register global descriptors: factories returning a ``GlobalDescriptor``."""


@hookspec
def register_features(register: Register) -> None:
    """Register local feature extractors: factories returning a ``LocalFeatures``."""


@hookspec
def register_indexes(register: Register) -> None:
    """Register per-location indexes of local descriptors: factories returning a ``LocalIndex``."""


@hookspec
def register_matchers(register: Register) -> None:
    """Register verification matchers: factories returning a ``Matcher``."""


@hookspec
def register_segmenters(register: Register) -> None:
    """Register semantic segmentation sources: factories returning ``Frame -> label image``."""


@hookspec
def register_datasets(register: Register) -> None:
    """Register dataset loaders: factories ``(path, **options) -> Sequence[Frame]``."""


@hookspec
def register_commands(cli) -> None:
    """Add commands to the ``loopclosure`` command line (a ``typer.Typer``)."""


Progress = Callable[[str, int, int, str], None]


@hookspec
def run_demo_extras(out, sequence, progress: Progress) -> dict:
    """Extra steps of ``loopclosure demo`` (e.g. an integration's pipeline) on the demo's generated
    ``sequence`` (a ``loopclosure.sim`` SimSequence); write into ``out``, report long work through
    ``progress(task, done, total, info)``, return keys for its summary."""
