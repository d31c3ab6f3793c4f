"""``loopclosure describe``: global descriptors of an image set, for the ``precomputed`` plugin."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer

from ..cli import SOURCE_HELP

def register(app: typer.Typer) -> None:
    app.command("describe")(describe_command)


def describe_command(
    source: str = typer.Argument(..., help=SOURCE_HELP),
    descriptor: str = typer.Option(..., "--descriptor", "-d", help="global descriptor plugin; options as NAME?k=v"),
    out: Path = typer.Option(..., "--out", "-o", help="FILE.npz (descriptors + image names) or FILE.npy"),
    ray: Optional[str] = typer.Option(None, "--ray", help="run shards as Ray tasks: HEAD:PORT, 'auto' (the "
                                      "cluster started on this machine) or 'local'"),
    batch: int = typer.Option(32, "--batch", min=1, help="images per describe_batch call"),
    shard: int = typer.Option(512, "--shard", min=1, help="images per Ray task (with --ray)"),
    cpus_per_task: int = typer.Option(1, "--cpus-per-task", min=1, help="CPUs each Ray task reserves (with --ray)"),
) -> None:
    """Compute a descriptor for every image.

    Writes OUT and OUT.json (the spec that reads it back with the precomputed plugin).
    """
    from ..cli import console, progress_bar
    from ..errors import InputError
    from .describe import SUFFIXES, describe_source, write_descriptors

    if out.suffix not in SUFFIXES:  # before hours of work, not after
        raise InputError(f"{out}: descriptors are written as .npz (with image names) or .npy")
    if ray:
        from .session import require_ray

        require_ray()
    from ..datasets import open_source

    open_source(source)  # a bad source is reported before the progress bar
    with progress_bar(f"describe {descriptor}") as bar:
        task = bar.add_task("images", total=None, info="on Ray" if ray else "")
        result = describe_source(source, descriptor, batch, ray, shard, cpus_per_task,
                                 on_images=lambda n: bar.advance(task, n),
                                 on_start=lambda total: bar.update(task, total=total))
    info = write_descriptors(result, out, {"source": source, "descriptor": descriptor, "batch": batch,
                                           "shard": shard if ray else None, "ray": ray})
    console().print(f"{info['images']} x {info['dim']} descriptors -> {out}; reuse them with "
                    f"--descriptor '{info['descriptor_spec']}'", markup=False, highlight=False)
    typer.echo(json.dumps({k: info[k] for k in ("out", "images", "dim", "metric", "default_t_nn", "descriptor_spec")},
                          indent=2))
