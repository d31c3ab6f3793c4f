"""The learned and file-based descriptors inside the detector, and torch staying out of the core."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import textured_image
from loopclosure.config import load_config
from loopclosure.datasets import open_source
from loopclosure.runner import run


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("seq")
    for i in range(6):
        cv2.imwrite(str(root / f"{i}.png"), textured_image(i % 4))
    return root


def test_listing_plugins_does_not_import_torch():
    code = ("import sys; from loopclosure import plugins; plugins.registry(); "
            "print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_precomputed_descriptor_in_a_run(folder: Path, tmp_path: Path):
    np.save(tmp_path / "g.npy", np.eye(6)[[0, 1, 2, 3, 0, 1]])
    cfg = load_config(None, ["descriptor.name=precomputed", f"descriptor.options.path={tmp_path / 'g.npy'}",
                             "descriptor.options.metric=euclidean", "descriptor.options.t_nn=0.5",
                             "recent_window=2"])
    result = run(open_source(folder), cfg)
    assert result.locations >= 2 and all(not r.skipped for r in result.frames)


@pytest.mark.parametrize("name", ["dipvae-r64", "netvlad-128"])
def test_learned_descriptor_in_a_run(folder: Path, name: str):
    pytest.importorskip("torch")
    options = ["descriptor.options.width=96", "descriptor.options.height=96"] if name.startswith("netvlad") else []
    cfg = load_config(None, [f"descriptor.name={name}", "recent_window=2", *options])
    result = run(open_source(folder), cfg)
    assert len(result.frames) == 6 and all(not r.skipped for r in result.frames)
    assert result.t_nn > 0
