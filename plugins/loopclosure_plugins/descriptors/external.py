"""Descriptors from a user's Python function ``package.module:function``, called per image or per batch."""

from __future__ import annotations

import importlib
from typing import Any, Callable, Sequence, get_args

import numpy as np

from loopclosure.errors import ConfigError, PluginError
from loopclosure.types import Frame, Metric


def import_function(spec: str) -> Callable[..., Any]:
    module_name, sep, attr = spec.partition(":")
    if not sep or not module_name or not attr:
        raise ConfigError(f"external: function must be 'package.module:function', got {spec!r}")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise PluginError(f"external: cannot import {module_name!r} for {spec!r}: {exc}") from None
    target: Any = module
    for part in attr.split("."):
        try:
            target = getattr(target, part)
        except AttributeError:
            raise PluginError(f"external: {module_name!r} has no {attr!r}") from None
    if not callable(target):
        raise PluginError(f"external: {spec!r} is not callable")
    return target


class ExternalDescriptor:
    """Calls ``function(image, **kwargs)`` per frame (``mode: image``) or ``function([images], **kwargs)``
    once per batch (``mode: batch``). Images are uint8 grey or BGR as read; the function returns a
    vector of length ``dim`` (or an n x dim array). ``dim``, ``metric`` and ``t_nn`` are declared.
    """

    def __init__(self, function: str, dim: int, t_nn: float, metric: str = "euclidean", mode: str = "image",
                 kwargs: dict[str, Any] | None = None, name: str = "external") -> None:
        if mode not in ("image", "batch"):
            raise ConfigError(f"external: mode must be 'image' or 'batch', got {mode!r}")
        if metric not in get_args(Metric):
            raise ConfigError(f"external: metric must be one of {', '.join(get_args(Metric))}, got {metric!r}")
        if int(dim) < 1 or float(t_nn) <= 0:
            raise ConfigError(f"external: dim and t_nn must be positive, got dim={dim} t_nn={t_nn}")
        self.spec = function
        self.function = import_function(function)
        self.mode = mode
        self.kwargs = dict(kwargs or {})
        self.name = name
        self.dim = int(dim)
        self.metric = metric
        self.default_t_nn = float(t_nn)

    def _checked(self, value: Any, shape: tuple[int, ...], what: str) -> np.ndarray:
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            raise PluginError(f"external {self.spec} returned a non-numeric {type(value).__name__} for {what}") from None
        if array.shape != shape:
            raise PluginError(f"external {self.spec} returned shape {array.shape} for {what}; expected {shape}")
        return array

    def describe(self, frame: Frame) -> np.ndarray:
        if self.mode == "batch":
            return self.describe_batch([frame])[0]
        what = f"image {frame.name or frame.index}"
        return self._checked(self.function(frame.image, **self.kwargs), (self.dim,), what)

    def describe_batch(self, frames: Sequence[Frame]) -> np.ndarray:
        if not frames:
            return np.zeros((0, self.dim))
        if self.mode == "image":
            return np.stack([self.describe(f) for f in frames])
        what = f"images {frames[0].name or frames[0].index}..{frames[-1].name or frames[-1].index}"
        return self._checked(self.function([f.image for f in frames], **self.kwargs), (len(frames), self.dim), what)
