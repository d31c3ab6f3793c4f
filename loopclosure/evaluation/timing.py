"""Descriptor compute time per image, single-image and batched, for every installed global descriptor."""

from __future__ import annotations

import time

import numpy as np

from ..types import Frame


def time_descriptor(descriptor, frame: Frame, repeats: int = 5, batch: int = 8) -> dict:
    """Median milliseconds of ``describe(frame)`` and, per image, of ``describe_batch([frame] * batch)``."""
    descriptor.describe(frame)  # warm-up: lazy model loading and caches are not per-image costs
    single = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        descriptor.describe(frame)
        single.append((time.perf_counter() - t0) * 1000.0)
    batched = []
    frames = [frame] * batch
    for _ in range(max(1, repeats // 2)):
        t0 = time.perf_counter()
        descriptor.describe_batch(frames)
        batched.append((time.perf_counter() - t0) * 1000.0 / batch)
    return {"name": descriptor.name, "dim": int(descriptor.dim), "metric": descriptor.metric,
            "single_ms": round(float(np.median(single)), 3), "batch_ms_per_image": round(float(np.median(batched)), 3),
            "batch": batch, "repeats": repeats}


def time_all_descriptors(frame: Frame, repeats: int = 5, batch: int = 8, names: list[str] | None = None,
                         on_done=None) -> list[dict]:
    from .. import plugins
    from ..errors import LoopClosureError

    rows = []
    for name in names or sorted(plugins.registry()["descriptor"]):
        try:
            row = time_descriptor(plugins.create("descriptor", name), frame, repeats, batch)
        except LoopClosureError as exc:  # a plugin that cannot start here (missing weights) is reported
            row = {"name": name, "error": str(exc)}
        rows.append(row)
        if on_done:
            on_done(row)
    return rows
