"""Plugin discovery: entry points in the ``loopclosure`` group, loaded once, looked up by kind and name."""

from __future__ import annotations

import difflib
from dataclasses import dataclass
from typing import Any, Callable

import pluggy

from . import hookspecs
from .errors import PluginError

ENTRY_POINT_GROUP = "loopclosure"

# kind -> the hook that registers plugins of that kind
KINDS: dict[str, str] = {
    "descriptor": "register_descriptors",
    "features": "register_features",
    "index": "register_indexes",
    "matcher": "register_matchers",
    "segmenter": "register_segmenters",
    "dataset": "register_datasets",
}


@dataclass(frozen=True)
class PluginSpec:
    """One registered plugin: what builds it and which distribution provides it."""

    kind: str
    name: str
    factory: Callable[..., Any]
    description: str
    module: str
    distribution: str
    version: str

    def as_dict(self) -> dict[str, str]:
        return {
            "kind": self.kind,
            "name": self.name,
            "description": self.description,
            "module": self.module,
            "distribution": self.distribution,
            "version": self.version,
        }


pm = pluggy.PluginManager(ENTRY_POINT_GROUP)
pm.add_hookspecs(hookspecs)
_loaded = False
_registry: dict[str, dict[str, PluginSpec]] | None = None


def load() -> pluggy.PluginManager:
    """Load the entry-point plugins once (first-party plugins come in by the same path)."""
    global _loaded
    if not _loaded:
        _loaded = True
        pm.load_setuptools_entrypoints(ENTRY_POINT_GROUP)
    return pm


def register(plugin: object, name: str | None = None) -> None:
    """Register a plugin object at run time (tests, notebooks); forget the cached registry."""
    load()
    pm.register(plugin, name=name)
    _invalidate()


def unregister(plugin: object) -> None:
    """Remove a plugin registered with :func:`register`."""
    pm.unregister(plugin)
    _invalidate()


def _invalidate() -> None:
    global _registry
    _registry = None


def _distributions() -> dict[int, tuple[str, str]]:
    return {id(plugin): (dist.project_name, dist.version) for plugin, dist in pm.list_plugin_distinfo()}


def registry() -> dict[str, dict[str, PluginSpec]]:
    """Every registered plugin, by kind then name."""
    global _registry
    if _registry is not None:
        return _registry
    load()
    dists = _distributions()
    found: dict[str, dict[str, PluginSpec]] = {kind: {} for kind in KINDS}
    for kind, hook_name in KINDS.items():
        for impl in getattr(pm.hook, hook_name).get_hookimpls():
            plugin = impl.plugin
            module = getattr(plugin, "__name__", type(plugin).__name__)
            dist, version = dists.get(id(plugin), ("(registered at run time)", ""))

            def _register(name: str, factory: Callable[..., Any], description: str = "", *,
                          _kind=kind, _module=module, _dist=dist, _version=version) -> None:
                if name in found[_kind]:
                    other = found[_kind][name]
                    raise PluginError(
                        f"{_kind} plugin {name!r} is registered twice: by {other.module} "
                        f"({other.distribution}) and by {_module} ({_dist})"
                    )
                found[_kind][name] = PluginSpec(_kind, name, factory, description, _module, _dist, _version)

            impl.function(register=_register)
    _registry = found
    return found


def list_plugins() -> list[PluginSpec]:
    """All registered plugins, sorted by kind and name; the dataset kind includes the built-in loaders."""
    from .datasets import builtin_specs

    found = {kind: dict(specs) for kind, specs in registry().items()}
    found["dataset"].update({spec.name: spec for spec in builtin_specs()})  # a built-in name is the built-in loader
    return [spec for kind in KINDS for _, spec in sorted(found[kind].items())]


def get_spec(kind: str, name: str) -> PluginSpec:
    """The plugin of this kind and name, or a one-line error listing what exists."""
    plugins = registry()[kind]
    if name not in plugins:
        known = sorted(plugins)
        close = difflib.get_close_matches(name, known, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise PluginError(f"unknown {kind} plugin {name!r} (installed: {', '.join(known) or 'none'}){hint}")
    return plugins[name]


def create(kind: str, name: str, **options: Any) -> Any:
    """Build the plugin of this kind and name with its options."""
    spec = get_spec(kind, name)
    check_options(kind, name, **options)  # a missing or unknown option is named, not a Python signature error
    try:
        return spec.factory(**options)
    except PluginError:
        raise
    except TypeError as exc:
        raise PluginError(f"{kind} plugin {name!r} rejected its options {sorted(options)}: {exc}") from exc
    except Exception as exc:  # a third-party plugin may fail in any way; say which one
        raise PluginError(f"{kind} plugin {name!r} failed to start: {type(exc).__name__}: {exc}") from exc


def check_options(kind: str, name: str, **options: Any) -> None:
    """A ``PluginError`` when the plugin's factory cannot take these options (nothing is built).

    A factory that takes ``**options`` accepts any name here; building it still checks them."""
    import inspect

    spec = get_spec(kind, name)
    try:
        signature = inspect.signature(spec.factory)
    except (TypeError, ValueError):  # a builtin or C factory: nothing to inspect
        return
    named = (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    missing = [p.name for p in signature.parameters.values()
               if p.kind in named and p.default is inspect.Parameter.empty and p.name not in options]
    if missing:
        given = "&".join([f"{k}=..." for k in missing])
        raise PluginError(f"{kind} plugin {name!r} needs the option{'s' if len(missing) > 1 else ''} "
                          f"{' and '.join(missing)}: give {name}?{given}")
    try:
        signature.bind(**options)
    except TypeError as exc:
        raise PluginError(f"{kind} plugin {name!r} rejected its options {sorted(options)}: {exc}") from None


def register_commands(cli) -> None:
    """Let plugins add commands to the command line."""
    load().hook.register_commands(cli=cli)
