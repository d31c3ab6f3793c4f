"""Where each training folder's images came from, for the recipe written beside a weights file.

A camera folder written by ``loopclosure sim`` (``OUT/sequences/00/image_2``, with
``OUT/world.json``) is recorded with the command that regenerates it byte for byte, so a
recipe that trained on generated images in a temporary folder still reproduces; any other
folder is recorded by its path and image counts.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

from loopclosure.io import list_images

SIM_CAMERAS = {"image_0": "grey camera", "image_2": "colour camera"}


def sim_output(folder: Path) -> Path | None:
    """The ``loopclosure sim`` output holding ``folder`` as one of its cameras, or None."""
    if folder.name not in SIM_CAMERAS or folder.parent.parent.name != "sequences":
        return None
    root = folder.parent.parent.parent
    return root if (root / "world.json").is_file() else None


def sim_command(config: dict, out: str) -> str | None:
    """The ``loopclosure sim`` command that writes this configuration, or None when its world,
    drive or LiDAR differ from the command's (only ``SimConfig`` in Python reaches those)."""
    from loopclosure.sim.sequence import SimConfig

    default = SimConfig().as_dict()
    if any(config.get(key) != default[key] for key in ("world", "drive", "lidar")):
        return None
    return (f"loopclosure sim --out {out} --frames {config['frames']} --seed {config['seed']} "
            f"--size {config['width']}x{config['height']} --appearance-change {config['appearance_change']} "
            "--no-lidar")


def describe_folder(folder: str | Path, used: int) -> dict:
    """One training folder: its path, how many of its images were used, and how it was made when known."""
    path = Path(folder)
    record: dict = {"folder": str(folder), "images_used": int(used), "images_listed": len(list_images(path))}
    root = sim_output(path)
    if root is None:
        return record
    meta = json.loads((root / "world.json").read_text())
    config = meta["config"]
    record["sim"] = {
        "camera": f"{path.name} ({SIM_CAMERAS[path.name]})",
        "fps": meta.get("fps"),
        "config": {k: v for k, v in config.items() if k not in ("world", "drive", "lidar")},
        "command": sim_command(config, str(root)),
    }
    if record["sim"]["command"] is None:
        record["sim"]["config"] = config
    return record


def training_sources(folders: Sequence[str | Path], used: Sequence[int]) -> list[dict]:
    return [describe_folder(folder, n) for folder, n in zip(folders, used)]
