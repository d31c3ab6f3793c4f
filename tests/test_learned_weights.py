"""The shipped default weights: each recipe describes its file, and no scored image set trained any of them."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from loopclosure import plugins  # noqa: E402
from loopclosure.sim.demo_world import DEMO_SEED  # noqa: E402
from loopclosure_plugins.descriptors.learned.weights import WEIGHTS_DIR  # noqa: E402

SHIPPED = ["dipvae_r64.pt", "dipvae_r128.pt", "netvlad_lite0.npz"]

# the real sets whose loops are scored (tests, benchmarks, the README's tables)
EVALUATED_NAMES = {
    "RTAB-Map samples": r"rtab[-_ ]?map",
    "Nordland": r"nordland",
    "City Centre": r"city[-_ ]?cent(re|er)|(^|[/_-])cc([/_.-]|$)",
    "New College": r"new[-_ ]?college",
    "St Lucia": r"st[-_ ]?lucia",
}
EVALUATED_KITTI = {"00", "05", "06"}
# the synthetic drives that are scored: the demo's world and the scale benchmark's (seed 0)
EVALUATED_SIM_SEEDS = {0, DEMO_SEED}


def evaluated_set(folder: str) -> str | None:
    """The scored set a training folder's path names, or None."""
    path = folder.lower().replace("\\", "/")
    for name, pattern in EVALUATED_NAMES.items():
        if re.search(pattern, path):
            return name
    if "kitti" in path:
        sequences = re.findall(r"kitti[-_ ]?(\d\d)(?!\d)", path) + re.findall(r"sequences/(\d\d)(?!\d)", path)
        if not sequences:
            return "KITTI, sequence not named"
        scored = EVALUATED_KITTI.intersection(sequences)
        if scored:
            return f"KITTI {min(scored)}"
    return None


def test_the_set_check_knows_the_scored_folders():
    assert evaluated_set("../shared/data/rtabmap_samples/samples") == "RTAB-Map samples"
    assert evaluated_set("../shared/data/nordland_64x32/winter") == "Nordland"
    assert evaluated_set("/data/CityCentre/Images") == "City Centre"
    assert evaluated_set("/data/kitti/dataset/sequences/05/image_0") == "KITTI 05"
    assert evaluated_set("/data/kitti06/image_2") == "KITTI 06"
    assert evaluated_set("/data/kitti/images") == "KITTI, sequence not named"
    assert evaluated_set("/data/St_Lucia/run1") == "St Lucia"
    assert evaluated_set("../shared/data/kitti07_image0_0-159/image_0") is None
    assert evaluated_set("/tmp/lc_train/sim1001/sequences/00/image_2") is None


def recipe(name: str) -> dict:
    return json.loads((WEIGHTS_DIR / name).with_suffix(".json").read_text())


def embedded_recipe(name: str) -> dict:
    path = WEIGHTS_DIR / name
    if path.suffix == ".pt":
        return json.loads(torch.load(path, map_location="cpu", weights_only=True)["recipe"])
    with np.load(path, allow_pickle=False) as data:
        return json.loads(str(data["recipe"]))


@pytest.mark.parametrize("name", SHIPPED)
def test_the_recipe_beside_each_file_is_the_one_inside_it(name: str):
    assert recipe(name) == embedded_recipe(name)


@pytest.mark.parametrize("name", SHIPPED)
def test_no_shipped_model_trained_on_a_scored_set(name: str):
    r = recipe(name)
    folders = r["config"]["images"]
    assert [(f, evaluated_set(f)) for f in folders] == [(f, None) for f in folders]
    # where each folder's images came from, in training order, and how many of them were used
    sources = r["sources"]
    assert [s["folder"] for s in sources] == folders
    assert sum(s["images_used"] for s in sources) == r["images"]
    for source in sources:
        sim = source.get("sim")
        if sim is None:
            # a real folder: named by its place in the shared data, so the recipe can be rerun
            assert "shared/data/" in source["folder"], source["folder"]
            continue
        assert sim["config"]["seed"] not in EVALUATED_SIM_SEEDS, source["folder"]
        assert sim["command"] and f"--seed {sim['config']['seed']} " in sim["command"]
        assert f"--frames {sim['config']['frames']} " in sim["command"]


def test_shipped_defaults_are_the_recipes_calibration():
    r64, r128, netvlad = (recipe(n) for n in SHIPPED)
    for r, name in ((r64, "dipvae-r64"), (r128, "dipvae-r128")):
        d = plugins.create("descriptor", name)
        assert d.default_t_nn == r["t_nn"]
        assert d.equalize and r["config"]["equalize"]  # both train and describe on equalised images
    assert plugins.create("descriptor", "netvlad").default_t_nn == netvlad["t_nn"][str(netvlad["pca_dim"])]
    assert plugins.create("descriptor", "netvlad-128").default_t_nn == netvlad["t_nn"]["128"]
    assert plugins.create("descriptor", "gem").default_t_nn == netvlad["gem_t_nn"]
