"""numpy's BLAS thread count, limited around the small matrix products of the plugins."""

from __future__ import annotations

import contextlib
from typing import ContextManager

_CONTROLLER = None  # threadpoolctl's controller, found once: looking up the BLAS libraries costs a millisecond


def blas_threads(threads: int | None) -> ContextManager:
    """A context in which numpy's BLAS uses at most ``threads`` threads (None: its own setting).

    The plugins' products are small (a thousand descriptors, one image's patches): OpenBLAS
    splits them over every core anyway, which doubles their CPU time for little gain and, on a
    machine whose cores are busy, makes them wait for the slowest thread.
    """
    global _CONTROLLER
    if threads is None:
        return contextlib.nullcontext()
    if threads < 1:
        raise ValueError("threads must be >= 1 (or None to leave the BLAS library's setting)")
    if _CONTROLLER is None:
        import threadpoolctl

        _CONTROLLER = threadpoolctl.ThreadpoolController()
    return _CONTROLLER.limit(limits=threads, user_api="blas")
