"""Global descriptors of a whole image set, in batches, here or as Ray tasks over shards.

The output is what the ``precomputed`` descriptor plugin reads: an ``.npz`` with ``descriptors``
(one row per image, in the source's order) and ``names`` (the images' names), or a bare ``.npy``
matrix. ``FILE.json`` beside it records how it was made and the descriptor spec that reuses it,
e.g. ``precomputed?path=FILE&metric=chi2&t_nn=0.35`` for a sweep over t_nn.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import ConfigError, InputError, LoopClosureError
from ..io import atomic_write_bytes, atomic_write_text
from .paths import absolute_spec

SUFFIXES = (".npz", ".npy")


@dataclass
class DescriptorSet:
    descriptors: np.ndarray  # (images, dim), row k = image k of the source
    names: list[str]
    plugin: str
    metric: str
    default_t_nn: float


@dataclass(frozen=True)
class Shard:
    start: int
    stop: int


def plan_shards(count: int, shard_size: int) -> list[Shard]:
    if shard_size < 1:
        raise ConfigError(f"shard size must be at least 1, got {shard_size}")
    return [Shard(s, min(s + shard_size, count)) for s in range(0, count, shard_size)]


def _make_plugin(spec: str):
    from .. import plugins
    from ..evaluation.grid import descriptor_choice

    name, options = descriptor_choice(spec)
    return plugins.create("descriptor", name, **options)


def _describe_range(plugin, frames, shard: Shard, batch: int,
                    on_batch: Callable[[int], None] | None = None) -> tuple[np.ndarray, list[str]]:
    rows, names = [], []
    for s in range(shard.start, shard.stop, batch):
        chunk = [frames[k] for k in range(s, min(s + batch, shard.stop))]
        described = np.asarray(plugin.describe_batch(chunk))
        if described.shape[0] != len(chunk):
            raise LoopClosureError(f"descriptor {plugin.name}: describe_batch returned {described.shape[0]} rows "
                                   f"for {len(chunk)} images")
        rows.append(described.reshape(len(chunk), -1))
        names += [f.name or str(f.index) for f in chunk]
        if on_batch:
            on_batch(len(chunk))
    return np.vstack(rows), names


def describe_shard(source: str, spec: str, shard: Shard, batch: int, threads: int = 1) -> tuple[np.ndarray, list[str]]:
    """What a Ray worker runs: open the source and the descriptor itself, describe one shard."""
    import cv2

    from ..datasets import open_source

    cv2.setNumThreads(threads)
    return _describe_range(_make_plugin(spec), open_source(source), shard, batch)


def describe_source(source: str, spec: str, batch: int = 32, address: str | None = None, shard_size: int = 512,
                    cpus_per_task: int = 1, on_images: Callable[[int], None] | None = None,
                    on_start: Callable[[int], None] | None = None) -> DescriptorSet:
    """Describe every image of ``source`` with descriptor ``spec`` (``NAME?k=v``).

    Without ``address`` the batches run in this process; with it, shards of ``shard_size`` images
    run as Ray tasks (each opens the source and builds the descriptor once) and are put back in
    order. ``on_start(total)`` and ``on_images(n)`` report progress.
    """
    from ..datasets import open_source

    if batch < 1:
        raise ConfigError(f"batch must be at least 1, got {batch}")
    if address is not None:
        source = absolute_spec(source)  # a worker's working directory is not the driver's
    frames = open_source(source)
    if len(frames) == 0:
        raise InputError(f"{source}: no images to describe")
    plugin = _make_plugin(spec)  # here too: its metric and threshold, and an early error for a bad spec
    if on_start:
        on_start(len(frames))
    shards = plan_shards(len(frames), len(frames) if address is None else shard_size)
    if address is None:
        matrix, names = _describe_range(plugin, frames, shards[0], batch, on_images)
    else:
        matrix, names = _describe_on_ray(source, spec, shards, batch, address, cpus_per_task, on_images)
    return DescriptorSet(matrix, names, plugin.name, plugin.metric, float(plugin.default_t_nn))


def _describe_on_ray(source: str, spec: str, shards: list[Shard], batch: int, address: str, cpus_per_task: int,
                     on_images: Callable[[int], None] | None) -> tuple[np.ndarray, list[str]]:
    from .session import describe_error, ray_session

    parts: dict[int, tuple[np.ndarray, list[str]]] = {}
    with ray_session(address) as ray:
        task = ray.remote(num_cpus=cpus_per_task)(describe_shard)
        pending = {task.remote(source, spec, s, batch, cpus_per_task): k for k, s in enumerate(shards)}
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            k = pending.pop(ready[0])
            try:
                parts[k] = ray.get(ready[0])
            except ray.exceptions.RayError as exc:
                for ref in pending:
                    ray.cancel(ref)
                s = shards[k]
                raise LoopClosureError(f"describing images {s.start}..{s.stop - 1} of {source} failed: "
                                       f"{describe_error(exc)}") from None
            if on_images:
                on_images(shards[k].stop - shards[k].start)
    ordered = [parts[k] for k in range(len(shards))]
    return np.vstack([m for m, _ in ordered]), [n for _, names in ordered for n in names]


def write_descriptors(result: DescriptorSet, out: Path, settings: dict) -> dict:
    """Write ``out`` (.npz or .npy) and ``out.json`` atomically; return the JSON written."""
    out = Path(out)
    if out.suffix not in SUFFIXES:
        raise InputError(f"{out}: descriptors are written as .npz (with image names) or .npy")
    buf = io.BytesIO()
    if out.suffix == ".npz":
        np.savez(buf, descriptors=result.descriptors, names=np.array(result.names, dtype=str))
    else:
        np.save(buf, result.descriptors)
    atomic_write_bytes(out, buf.getvalue())
    path = out.resolve()
    info = {
        **settings, "out": str(path), "images": int(result.descriptors.shape[0]),
        "dim": int(result.descriptors.shape[1]), "dtype": str(result.descriptors.dtype),
        "plugin": result.plugin, "metric": result.metric, "default_t_nn": result.default_t_nn,
        "descriptor_spec": f"precomputed?path={path}&metric={result.metric}&t_nn={result.default_t_nn:.6g}",
    }
    atomic_write_text(out.with_name(out.name + ".json"), json.dumps(info, indent=2) + "\n")
    return info
