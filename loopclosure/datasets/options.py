"""Options in a source or ground-truth spec: ``NAME:PATH?key=value&key=value``.

Values are read as YAML scalars (``step=10`` is an int, ``scale=2.5`` a float, ``color=false`` a
bool, ``seasons=summer,winter`` a string). A literal ``?`` in a path can be kept by passing the
path alone; specs without ``?`` are unchanged.
"""

from __future__ import annotations

from typing import Any

import yaml

from ..errors import InputError


def parse_spec(spec: str) -> tuple[str, dict[str, Any]]:
    """``"nordland:/d?step=10&scale=4"`` -> ``("nordland:/d", {"step": 10, "scale": 4})``."""
    head, sep, query = str(spec).partition("?")
    options: dict[str, Any] = {}
    if not sep:
        return head, options
    for item in filter(None, query.split("&")):
        key, eq, raw = item.partition("=")
        if not eq or not key.strip():
            raise InputError(f"{spec!r}: option {item!r} is not key=value")
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            value = raw
        options[key.strip()] = value
    return head, options
