"""The ``loopclosure`` command line. Heavy imports live inside the commands."""

from __future__ import annotations

import importlib
import json
import signal
import sys
import threading
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, List, Optional

import typer

from .errors import LoopClosureError, LoopClosureWarning

# Help is click's plain layout: it wraps at the terminal's width (up to HELP_WIDTH) and never cuts an option's
# name, and a flag shows no value type. Plugins' command groups take the same settings (HELP_SETTINGS).
HELP_WIDTH = 120
HELP_SETTINGS = {"rich_markup_mode": None, "context_settings": {"max_content_width": HELP_WIDTH}}
app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False, **HELP_SETTINGS,
                  help="Hierarchical visual loop closure (HTMap) with pluggable global descriptors.")

def _source_help() -> str:
    from .datasets import BUILTIN  # a name table only: no loader is imported

    return ("a folder of images (natural order) or NAME:PATH[?key=value&...] for a dataset layout, NAME one of "
            f"{', '.join(BUILTIN)}, or a plugin's (loopclosure plugins); e.g. kitti:sims/s3/sequences/00")


SOURCE_HELP = _source_help()

# Core subsystems that add commands; each module has register(app). Plugins use the register_commands hook.
COMMAND_MODULES = [
    "loopclosure.sim.commands",
    "loopclosure.evaluation.commands",
    "loopclosure.distributed.commands",
]


def progress_bar(description: str | None):
    """A rich progress bar on stderr (stdout stays clean for --json output), its tasks labelled
    ``description`` (None: each task by its own description)."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    label = "{task.description}" if description is None else description
    return Progress(TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=Console(stderr=True), transient=False)


def console():
    from rich.console import Console

    return Console(stderr=True)


def check_plugins(config) -> None:
    """Every plugin the configuration names exists: reported before any work or progress bar."""
    from . import plugins

    for kind in ("descriptor", "features", "index", "matcher"):
        choice = getattr(config, kind)
        if choice.name != "auto":  # auto is resolved by the features' kind when the detector is built
            plugins.check_options(kind, choice.name, **choice.options)


@contextmanager
def stop_on_ctrl_c(say) -> Iterator[threading.Event]:
    """An event that the first Ctrl-C sets, so that a long loop can stop between two steps and keep its
    work; a second Ctrl-C interrupts at once. ``say`` is the console that tells the user so."""
    stop = threading.Event()

    def on_sigint(signum, frame) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        say.print("[yellow]stopping after this frame (Ctrl-C again to stop at once)")

    try:
        previous = signal.signal(signal.SIGINT, on_sigint)
    except ValueError:  # not the main thread (an embedding application): Ctrl-C keeps its usual meaning
        yield stop
        return
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def check_images(*folders: Path) -> None:
    """Each folder exists and holds images: a one-line error naming the first that does not."""
    from .io import list_images

    for folder in folders:
        list_images(folder)


def build_config(config_file: Optional[Path], descriptor: Optional[str], features: Optional[str],
                 overrides: Optional[List[str]]):
    """The run configuration: file, then --descriptor/--features, then --set key=value.

    ``--descriptor``/``--features`` take ``NAME?key=value&...`` as ``sweep`` does, and replace the
    file's choice of that plugin with its options (a file's options belong to its own plugin).
    """
    import yaml

    from .config import load_config
    from .evaluation.grid import descriptor_choice

    chosen = []
    for kind, spec in (("descriptor", descriptor), ("features", features)):
        if spec:
            choice = dict(zip(("name", "options"), descriptor_choice(spec)))
            chosen.append(f"{kind}={yaml.safe_dump(choice, default_flow_style=True).strip()}")  # --set values are YAML
    return load_config(config_file, chosen + list(overrides or []))


@app.command()
def run(
    source: str = typer.Argument(..., help=SOURCE_HELP),
    out: Path = typer.Option(..., "--out", "-o", help="run folder to write"),
    descriptor: Optional[str] = typer.Option(None, help="global descriptor plugin, options as NAME?k=v&k=v, e.g. "
                                             "netvlad?weights=fit.npz [default: phog]"),
    features: Optional[str] = typer.Option(None, help="local features plugin, options as NAME?k=v [default: orb]"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="YAML/JSON configuration file, or a shipped preset: htmap (HTMap as published), large-scale"),
    set_: Optional[List[str]] = typer.Option(None, "--set", metavar="KEY=VALUE", help="override a key, e.g. --set t_nn=0.3"),
    flat: bool = typer.Option(False, "--flat", help="search every past image, without locations (a baseline)"),
    fps: Optional[float] = typer.Option(None, min=0.001, help="frame rate of a folder source [default: from a "
                                        "times.txt beside the images, else unknown]"),
    strict: bool = typer.Option(False, help="stop at an unreadable image instead of skipping it"),
    checkpoint_every: int = typer.Option(
        0, min=0, help="checkpoint the state into OUT/map.lcmap every N frames (each writes only what is new)"),
    resume: bool = typer.Option(False, "--resume", help="continue from OUT/map.lcmap after an interruption"),
    prior_map: Optional[Path] = typer.Option(None, "--map", help="start from a saved map: SOURCE is a new session"),
    save_map: bool = typer.Option(False, "--save-map", help="write OUT/map.lcmap at the end"),
    batch: int = typer.Option(1, min=1, help="frames whose descriptors and features are computed together "
                              "(faster on a GPU; on this kind of CPU slower per image)"),
    ahead: bool = typer.Option(False, "--ahead", help="describe the next frames on a second thread while this one "
                               "is searched (two cores: XFeat's cost overlaps the rest; the same results)"),
) -> None:
    """Detect loop closures in an image sequence.

    Writes loops.txt, img2loc.txt, frames.jsonl, summary.json and config.yaml into OUT.
    """
    from rich.markup import escape

    from .datasets import open_source
    from .errors import InputError
    from .io import check_output_folder
    from .runner import MAP_FILE, RunInterrupted, run as run_sequence, write_run

    check_output_folder(out)
    cfg = build_config(config, descriptor, features, (set_ or []) + (["flat=true"] if flat else []))
    check_plugins(cfg)
    frames = open_source(source)
    if fps is not None:
        frames.fps = fps
    position = getattr(frames, "position", None)  # e.g. a bag's time of frame i
    checkpoint = out / MAP_FILE if (checkpoint_every or resume or save_map) else None
    if resume and not (checkpoint and checkpoint.exists()):
        console().print(f"no checkpoint in {out}: starting from the first frame", highlight=False, soft_wrap=True)
    if prior_map is not None and resume and checkpoint.exists():
        prior_map = None  # the checkpoint already holds the prior map and this session's progress
    if prior_map is not None and checkpoint is not None and prior_map.resolve() == checkpoint.resolve():
        raise InputError(f"--map {prior_map} is the file this run writes; copy it or choose another --out")
    # where Ctrl-C keeps the state when no checkpoint was asked for (never over the map this run reads)
    kept = out / MAP_FILE
    if prior_map is not None and prior_map.resolve() == kept.resolve():
        kept = None
    with progress_bar("detecting") as bar, stop_on_ctrl_c(bar.console) as stop:
        task = bar.add_task("frames", total=len(frames), info="")

        def on_start(first, total, loops):
            on_frame.loops = loops  # the count goes on from the checkpoint's, and ends at summary.json's
            bar.update(task, completed=first, info=f"loops {loops}")
            if first:
                bar.console.print(f"resuming from frame {first} of {total} ({checkpoint})", highlight=False,
                                  soft_wrap=True)

        def on_frame(done, total, result):
            on_frame.loops += bool(result.loop)
            bar.update(task, completed=done, info=f"loops {on_frame.loops}" + (f" {position(done - 1)}" if position else ""))
            if result.skipped:
                bar.console.print(f"[yellow]skipped frame {result.index}: {escape(result.skipped)}", soft_wrap=True)

        on_frame.loops = 0
        try:
            result = run_sequence(frames, cfg, on_frame=on_frame, strict=strict, prior_map=prior_map, batch=batch,
                                  ahead=ahead, checkpoint=checkpoint, checkpoint_every=checkpoint_every, resume=resume,
                                  stop=stop.is_set, stop_checkpoint=kept, on_start=on_start)
        except RunInterrupted as stopped:
            interrupted = stopped
        else:
            interrupted = None
    if interrupted is not None:
        if interrupted.saved is None:
            console().print(f"interrupted before frame {interrupted.next_frame} of {interrupted.total}: nothing "
                            f"was kept ({out} is unchanged)", highlight=False, soft_wrap=True)
        else:
            console().print(f"interrupted before frame {interrupted.next_frame} of {interrupted.total}: the state "
                            f"after {interrupted.next_frame} frames is kept in {interrupted.saved}; run the same "
                            f"command with --resume to continue from frame {interrupted.next_frame}",
                            highlight=False, soft_wrap=True)
        raise typer.Exit(130)
    summary = write_run(result, cfg, out, extra={"source": source})
    if len(result.skipped) == len(result.frames) - result.session_start:  # not one frame was usable
        raise InputError(f"{source}: none of its {len(result.skipped)} frames could be used "
                         f"(first: {result.skipped[0]['reason']}); each is listed under skipped in {out / 'summary.json'}")
    console().print(
        f"{summary['frames']} frames, {summary['locations']} locations, {summary['loops']} loops, "
        f"{summary['per_frame_ms']['median']:.1f} ms/frame median -> {out}"
    )


@app.command("plugins")
def list_plugins(as_json: bool = typer.Option(False, "--json", help="print a JSON list")) -> None:
    """List the plugins and dataset loaders.

    Each with its kind, name and the distribution that provides it.
    """
    from . import plugins

    specs = plugins.list_plugins()
    if as_json:
        typer.echo(json.dumps([s.as_dict() for s in specs], indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table("kind", "name", "distribution", "description")
    for s in specs:
        table.add_row(s.kind, s.name, f"{s.distribution} {s.version}".strip(), s.description)
    Console().print(table)


def _register_commands() -> None:
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(app)
    from . import plugins

    plugins.register_commands(app)


def one_line_warnings(fallback):
    """A ``warnings.showwarning`` that prints the package's own warnings as one line, like its errors,
    and hands every other warning to ``fallback``."""
    def show(message, category, filename, lineno, file=None, line=None) -> None:
        if not issubclass(category, LoopClosureWarning):
            fallback(message, category, filename, lineno, file, line)
            return
        from rich.markup import escape

        console().print(f"[yellow]warning:[/yellow] {escape(str(message))}", highlight=False, soft_wrap=True)

    return show


def main(argv: Optional[List[str]] = None) -> None:
    """Entry point: user errors are one line on stderr and exit status 1, never a traceback."""
    shown_by = warnings.showwarning
    warnings.showwarning = one_line_warnings(shown_by)
    try:
        _register_commands()
        app(args=argv, prog_name="loopclosure")
    except LoopClosureError as exc:
        from rich.markup import escape

        console().print(f"[red]error:[/red] {escape(str(exc))}", highlight=False, soft_wrap=True)  # "[ray]" is text
        sys.exit(1)
    except KeyboardInterrupt:
        console().print("[red]interrupted")
        sys.exit(130)
    finally:
        warnings.showwarning = shown_by  # main() called from Python (tests, notebooks) leaves it as it was
