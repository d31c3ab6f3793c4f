"""Entry point of the SLAM integration: adds ``loopclosure slam`` (and the demo's SLAM step)."""

from __future__ import annotations

from loopclosure.hookspecs import hookimpl


@hookimpl
def register_commands(cli) -> None:
    from .commands import slam

    cli.command("slam")(slam)
