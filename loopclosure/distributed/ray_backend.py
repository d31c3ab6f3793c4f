"""Sweep grid points as Ray tasks: the same top-level ``run_grid_point`` the local executor runs.

Each task writes its own run folder under the sweep folder, so ``out`` (and the source and ground
truth) must be paths every node can read and write, as on a shared file system. Results are
collected as tasks finish; a task that fails is reported with its grid point and the others go on.
A re-run skips the points whose ``result.json`` exists: they are read here, not sent to the cluster.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Callable, Sequence

from ..evaluation.grid import GridPoint
from ..evaluation.sweep import GridPointFailure, SweepOutcome, run_grid_point, write_failures
from .paths import absolute_spec
from .session import describe_error, ray_session


def grid_point_task(args: tuple, threads: int = 1) -> dict:
    """What a Ray worker runs: ``run_grid_point`` with OpenCV's thread pool sized to the task's CPUs."""
    import cv2

    cv2.setNumThreads(threads)  # Ray sizes OMP/torch threads from num_cpus; OpenCV has its own pool
    return run_grid_point(*args)


def run_points_on_ray(points: Sequence[GridPoint], source: str, gt: str, out: Path, address: str,
                      margin: int = 10, base_config: dict | None = None, continuity: dict | None = None,
                      cpus_per_task: int = 1, on_done: Callable[[dict], None] | None = None,
                      on_failure: Callable[[GridPointFailure], None] | None = None) -> SweepOutcome:
    """Run every point as a Ray task on the cluster at ``address`` (see ``ray_session``)."""
    out = Path(out).resolve()  # a worker's working directory is not the driver's
    source, gt = absolute_spec(source), absolute_spec(gt)
    args = [(p.as_dict(), source, gt, str(out), margin, base_config, continuity) for p in points]
    rows: list[dict | None] = [_saved_row(p, out) for p in points]
    for row in rows:
        if row is not None and on_done:
            on_done(row)
    todo = [k for k, row in enumerate(rows) if row is None]
    failed: dict[int, GridPointFailure] = {}
    if todo:  # a finished sweep needs no cluster
        with ray_session(address) as ray:
            task = ray.remote(num_cpus=cpus_per_task)(grid_point_task)
            pending = {task.remote(args[k], cpus_per_task): k for k in todo}
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                k = pending.pop(ready[0])
                try:
                    rows[k] = ray.get(ready[0])
                except ray.exceptions.RayError as exc:
                    failed[k] = GridPointFailure(points[k], describe_error(exc))
                    if on_failure:
                        on_failure(failed[k])
                    continue
                if on_done:
                    on_done(rows[k])
    failures = [failed[k] for k in sorted(failed)]
    write_failures(failures, out)
    return SweepOutcome([r for r in rows if r is not None], failures)


def _saved_row(point: GridPoint, out: Path) -> dict | None:
    """The row ``run_grid_point`` saved for this point (its last write), when the point has finished."""
    saved = out / point.id / "result.json"
    return json.loads(saved.read_text()) if saved.is_file() else None
