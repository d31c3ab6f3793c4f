"""Specs made absolute before they are sent to workers, whose working directory is not the driver's."""

from __future__ import annotations

from pathlib import Path


def absolute_spec(spec: str) -> str:
    """``PATH``, ``PATH?opts`` or ``NAME:PATH?opts`` with PATH absolute when it exists here.

    Parsed like ``open_source``/``load_ground_truth``: an existing path is taken whole; otherwise
    ``NAME:`` (more than one letter, so not a drive) is a dataset or ground-truth kind.
    """
    text = str(spec)
    if Path(text).exists():
        return str(Path(text).resolve())
    head, sep, options = text.partition("?")
    name, colon, path = head.partition(":")
    if not colon or len(name) <= 1 or Path(head).exists():
        name, colon, path = "", "", head
    if path and Path(path).exists():
        path = str(Path(path).resolve())
    return f"{name}{colon}{path}{sep}{options}"
