import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from loopclosure import Frame, hookimpl, plugins
from loopclosure.errors import PluginError

ROOT = Path(__file__).resolve().parents[1]


class ConstantDescriptor:
    name = "constant"
    dim = 4
    metric = "euclidean"
    default_t_nn = 1.0

    def __init__(self, value: float = 1.0) -> None:
        self.value = value

    def describe(self, frame):
        return np.full(self.dim, self.value)

    def describe_batch(self, frames):
        return np.stack([self.describe(f) for f in frames])


class InlinePlugin:
    @hookimpl
    def register_descriptors(self, register):
        register("constant", ConstantDescriptor, "every image looks the same")


@pytest.fixture
def inline_plugin():
    plugin = InlinePlugin()
    plugins.register(plugin, name="inline-test")
    yield plugin
    plugins.unregister(plugin)


def test_first_party_plugins_come_through_entry_points():
    found = {(s.kind, s.name): s for s in plugins.list_plugins()}
    for key in [("descriptor", "phog"), ("features", "orb"), ("features", "fast-teblid"),
                ("index", "obindex"), ("matcher", "bruteforce")]:
        assert key in found, key
        assert found[key].distribution == "loopclosure"
        assert found[key].module.startswith("loopclosure_plugins.")


def test_first_party_plugins_live_in_their_kinds_folder():
    folder = {"descriptor": "descriptors", "segmenter": "descriptors", "features": "features",
              "index": "indexes", "matcher": "matchers"}
    first_party = [s for s in plugins.list_plugins() if s.module.startswith("loopclosure_plugins")]
    assert {s.kind for s in first_party} == set(folder)
    for spec in first_party:
        assert spec.module == f"loopclosure_plugins.{folder[spec.kind]}", (spec.kind, spec.name, spec.module)


def test_inline_plugin_registers_and_unregisters(inline_plugin):
    d = plugins.create("descriptor", "constant", value=2.0)
    assert np.all(d.describe(Frame(0, np.zeros((4, 4), np.uint8))) == 2.0)
    spec = plugins.get_spec("descriptor", "constant")
    assert spec.distribution == "(registered at run time)"
    plugins.unregister(inline_plugin)
    with pytest.raises(PluginError, match="unknown descriptor plugin 'constant'"):
        plugins.get_spec("descriptor", "constant")
    plugins.register(inline_plugin, name="inline-test")  # for the fixture's teardown


def test_unknown_plugin_names_the_alternatives():
    with pytest.raises(PluginError, match=r"unknown descriptor plugin 'phgo'.*did you mean 'phog'"):
        plugins.create("descriptor", "phgo")


def test_bad_options_name_the_plugin():
    with pytest.raises(PluginError, match="features plugin 'orb' rejected its options"):
        plugins.create("features", "orb", no_such_option=3)
    with pytest.raises(PluginError, match="features plugin 'orb' failed to start"):
        plugins.create("features", "orb", n_keypoints=0)


def test_a_name_registered_twice_is_an_error(inline_plugin):
    twin = InlinePlugin()
    plugins.register(twin, name="inline-twin")
    try:
        with pytest.raises(PluginError, match="registered twice"):
            plugins.registry()
    finally:
        plugins.unregister(twin)


def _cli(*args, env=None):
    return subprocess.run([sys.executable, "-m", "loopclosure", *args], capture_output=True, text=True,
                          env=env, timeout=120)


def test_plugins_json_lists_kind_name_and_distribution():
    proc = _cli("plugins", "--json")
    assert proc.returncode == 0, proc.stderr
    listed = json.loads(proc.stdout)
    assert {"kind", "name", "distribution"} <= set(listed[0])
    assert {"kind": "descriptor", "name": "phog"}.items() <= next(p for p in listed if p["name"] == "phog").items()


def test_example_third_party_package_is_discovered(tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(ROOT / "examples" / "loopclosure-thumbnail")], check=True,
                   timeout=300)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")]))
    proc = _cli("plugins", "--json", env=env)
    assert proc.returncode == 0, proc.stderr
    thumb = [p for p in json.loads(proc.stdout) if p["name"] == "thumbnail"]
    assert thumb and thumb[0]["kind"] == "descriptor"
    assert thumb[0]["distribution"] == "loopclosure-thumbnail"
