"""DIP-VAE descriptor: shapes, determinism, distances, bad input, and the resumable train command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("torch")

from conftest import textured_image  # noqa: E402
from loopclosure import plugins  # noqa: E402
from loopclosure.cli import main  # noqa: E402
from loopclosure.errors import InputError, LoopClosureError  # noqa: E402
from loopclosure.types import Frame  # noqa: E402


def cli(*args: str) -> int:
    """Run the command line in this process; its exit status."""
    try:
        main(list(args))
    except SystemExit as exc:
        return int(exc.code or 0)
    return 0


def colour(seed: int, size=(96, 128)) -> np.ndarray:
    return np.dstack([textured_image(seed + k, size) for k in range(3)])


@pytest.fixture(scope="module")
def tiny_weights(tmp_path_factory) -> Path:
    """A 1-epoch DIP-VAE trained on 8 tiny images by the real command (size 32)."""
    import cv2

    root = tmp_path_factory.mktemp("dipvae")
    images = root / "images"
    images.mkdir()
    for i in range(8):
        cv2.imwrite(str(images / f"{i}.png"), colour(i, (40, 48)))
    out = root / "tiny.pt"
    assert cli("train", "dipvae", "--images", str(images), "--size", "32", "--epochs", "1", "--batch-size", "4",
               "--out", str(out)) == 0
    return out


def test_train_writes_weights_recipe_and_resumes(tiny_weights: Path):
    report = json.loads(tiny_weights.with_suffix(".json").read_text())
    assert report["epochs_done"] == 1 and report["t_nn"] > 0
    first_epoch_loss = report["history"][0]["loss"]
    images = report["config"]["images"][0]
    # asking for 2 epochs continues from the checkpoint: epoch 0 is not redone
    assert cli("train", "dipvae", "--images", images, "--size", "32", "--epochs", "2", "--batch-size", "4",
               "--out", str(tiny_weights)) == 0
    report = json.loads(tiny_weights.with_suffix(".json").read_text())
    assert [h["epoch"] for h in report["history"]] == [0, 1]
    assert report["history"][0]["loss"] == first_epoch_loss


def test_training_is_seeded(tiny_weights: Path, tmp_path: Path):
    import torch

    images = json.loads(tiny_weights.with_suffix(".json").read_text())["config"]["images"][0]
    outs = []
    for k in range(2):
        out = tmp_path / f"w{k}.pt"
        assert cli("train", "dipvae", "--images", images, "--size", "32", "--epochs", "1", "--batch-size", "4",
                   "--out", str(out)) == 0
        outs.append(torch.load(out, weights_only=True)["encoder"])
    for key in outs[0]:
        assert torch.equal(outs[0][key], outs[1][key]), key


def test_resume_refuses_a_different_configuration(tiny_weights: Path):
    images = json.loads(tiny_weights.with_suffix(".json").read_text())["config"]["images"][0]
    assert cli("train", "dipvae", "--images", images, "--size", "32", "--epochs", "3", "--batch-size", "4",
               "--lr", "0.01", "--out", str(tiny_weights)) == 1


def test_tiny_weights_shapes_and_determinism(tiny_weights: Path):
    from loopclosure_plugins.descriptors.learned.dipvae import DipVaeDescriptor

    d = DipVaeDescriptor(size=32, weights=str(tiny_weights))
    frames = [Frame(i, colour(i)) for i in range(5)] + [Frame(5, textured_image(9, (31, 57)))]
    batch = d.describe_batch(frames)
    assert batch.shape == (6, 128) and batch.dtype == np.float32 and np.all(np.isfinite(batch))
    single = np.stack([d.describe(f) for f in frames])
    np.testing.assert_allclose(batch, single, rtol=1e-4, atol=1e-5)
    np.testing.assert_array_equal(d.describe_batch(frames), batch)
    assert d.describe_batch([]).shape == (0, 128)


@pytest.mark.parametrize("name,size", [("dipvae-r64", 64), ("dipvae-r128", 128)])
def test_default_weights_contract(name: str, size: int):
    d = plugins.create("descriptor", name)
    assert (d.name, d.dim, d.metric) == (name, 128, "euclidean")
    assert 0 < d.default_t_nn < 100
    base = colour(3, (120, 160))
    noise = np.random.default_rng(0).integers(-4, 5, base.shape)
    brighter = np.clip(base.astype(np.int16) + noise, 0, 255).astype(np.uint8)
    other = colour(50, (120, 160))
    g = d.describe_batch([Frame(0, base), Frame(1, brighter), Frame(2, other), Frame(3, base[:, :, 0])])
    assert g.shape == (4, 128)
    near, far = np.linalg.norm(g[0] - g[1]), np.linalg.norm(g[0] - g[2])
    assert near < far  # the same view with a little sensor noise is closer than another image


def test_default_weights_on_real_images(rtabmap_samples: Path):
    from loopclosure.io import read_image

    d = plugins.create("descriptor", "dipvae-r64")
    images = [read_image(rtabmap_samples / "samples" / f"{i}.jpg") for i in (1, 2, 40)]
    g = d.describe_batch([Frame(i, im) for i, im in enumerate(images)])
    # consecutive frames of the trajectory are closer than a frame from far along it
    assert np.linalg.norm(g[0] - g[1]) < np.linalg.norm(g[0] - g[2])


@pytest.mark.parametrize("image", [np.zeros((0, 10), np.uint8), np.zeros((20, 20), np.float32),
                                   np.zeros((20, 20, 4), np.uint8)])
def test_bad_images_are_input_errors(image: np.ndarray, tiny_weights: Path):
    from loopclosure_plugins.descriptors.learned.dipvae import DipVaeDescriptor

    d = DipVaeDescriptor(size=32, weights=str(tiny_weights))
    with pytest.raises(InputError, match="frame bad.png"):
        d.describe(Frame(0, image, name="bad.png"))


def test_bad_weights(tmp_path: Path, tiny_weights: Path):
    with pytest.raises(LoopClosureError, match="no such file"):
        plugins.create("descriptor", "dipvae-r64", weights=str(tmp_path / "missing.pt"))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(LoopClosureError, match="junk.pt"):
        plugins.create("descriptor", "dipvae-r64", weights=str(junk))
    with pytest.raises(LoopClosureError, match="32 px"):
        plugins.create("descriptor", "dipvae-r64", weights=str(tiny_weights))


def test_equalized_input_makes_the_descriptor_exposure_invariant(tiny_weights: Path, tmp_path: Path):
    from loopclosure_plugins.descriptors.learned.dipvae import DipVaeDescriptor

    base = colour(3, (120, 160))
    darker = (base * [0.6, 0.7, 0.5] + 30).astype(np.uint8)  # the same view under other light
    frames = [Frame(0, base), Frame(1, darker), Frame(2, colour(50, (120, 160)))]
    d = DipVaeDescriptor(size=32, weights=str(tiny_weights))
    assert d.equalize  # the train command's default
    g = d.describe_batch(frames)
    assert np.linalg.norm(g[0] - g[1]) < 0.25 * np.linalg.norm(g[0] - g[2])

    images = json.loads(tiny_weights.with_suffix(".json").read_text())["config"]["images"][0]
    raw = tmp_path / "raw.pt"
    assert cli("train", "dipvae", "--images", images, "--size", "32", "--epochs", "1", "--batch-size", "4",
               "--no-equalize", "--out", str(raw)) == 0
    d = DipVaeDescriptor(size=32, weights=str(raw))
    assert not d.equalize and json.loads(raw.with_suffix(".json").read_text())["config"]["equalize"] is False
    g = d.describe_batch(frames)
    assert np.linalg.norm(g[0] - g[1]) > 0.25 * np.linalg.norm(g[0] - g[2])  # without it, exposure shows


def test_calibration_measures_images_the_step_apart():
    from loopclosure_plugins.descriptors.learned.calibration import consecutive_t_nn

    line = np.arange(12, dtype=np.float64)[:, None] * [3.0, 4.0]  # 5 apart per image
    assert consecutive_t_nn([line]) == 5.0
    assert consecutive_t_nn([line], step=3) == 15.0
    assert consecutive_t_nn([line, 2 * line[:4]], step=3) == 22.5  # each sequence weighs the same
    assert consecutive_t_nn([line, line[:3]], step=3) == 15.0  # too short for the step: not counted


def test_too_short_for_the_calibration_step_fails_before_training(tiny_weights: Path, tmp_path: Path):
    images = json.loads(tiny_weights.with_suffix(".json").read_text())["config"]["images"][0]
    out = tmp_path / "w.pt"
    assert cli("train", "dipvae", "--images", images, "--size", "32", "--epochs", "1", "--batch-size", "4",
               "--calibration-step", "8", "--out", str(out)) == 1  # 8 images: none is 8 after another
    assert not out.exists() and not out.with_suffix(".ckpt").exists()


def test_recipe_regenerates_synthetic_training_images(tmp_path: Path):
    """Trained on a ``loopclosure sim`` camera folder, the recipe names the command that rewrites it."""
    import shlex

    from loopclosure.io import list_images, read_image
    from loopclosure_plugins.descriptors.learned.calibration import consecutive_t_nn
    from loopclosure_plugins.descriptors.learned.dipvae import DipVaeDescriptor

    assert cli("sim", "--frames", "6", "--size", "64x48", "--seed", "1001", "--no-lidar", "--out",
               str(tmp_path / "drive")) == 0
    camera = tmp_path / "drive" / "sequences" / "00" / "image_2"
    out = tmp_path / "w.pt"
    assert cli("train", "dipvae", "--images", str(camera), "--size", "32", "--epochs", "1", "--batch-size", "4",
               "--calibration-step", "2", "--out", str(out)) == 0
    report = json.loads(out.with_suffix(".json").read_text())
    (source,) = report["sources"]
    assert source["folder"] == str(camera) and source["images_used"] == source["images_listed"] == 6
    sim = source["sim"]
    assert sim["config"]["seed"] == 1001 and sim["fps"] == 10.0 and sim["camera"].startswith("image_2")
    argv = shlex.split(sim["command"])
    assert argv[:2] == ["loopclosure", "sim"]
    argv[argv.index("--out") + 1] = str(tmp_path / "again")
    assert cli(*argv[1:]) == 0
    again = tmp_path / "again" / "sequences" / "00" / "image_2"
    assert [p.read_bytes() for p in list_images(again)] == [p.read_bytes() for p in list_images(camera)]
    # the default t_nn is the median distance between images two apart, as asked
    d = DipVaeDescriptor(size=32, weights=str(out))
    g = d.describe_batch([Frame(i, read_image(p)) for i, p in enumerate(list_images(camera))])
    assert report["config"]["calibration_step"] == 2
    assert d.default_t_nn == report["t_nn"] == pytest.approx(consecutive_t_nn([g], step=2), abs=2e-4)


@pytest.mark.parametrize("size", [64, 128, 32])
def test_numpy_runtime_equals_torch(size: int, tiny_weights: Path):
    options = {"size": size, "weights": str(tiny_weights) if size == 32 else None}  # 32: the tiny trained weights
    from loopclosure_plugins.descriptors.learned.dipvae import DipVaeDescriptor

    frames = [Frame(i, colour(i, (120, 160))) for i in range(4)] + [Frame(4, textured_image(7, (90, 70)))]
    numpy_run = DipVaeDescriptor(runtime="numpy", **options)
    torch_run = DipVaeDescriptor(runtime="torch", device="cpu", **options)
    assert DipVaeDescriptor(**options).runtime == "numpy"  # the default, with no device named
    a, b = numpy_run.describe_batch(frames), torch_run.describe_batch(frames)
    assert a.dtype == np.float32 and a.shape == b.shape == (5, numpy_run.dim)
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    # one image alone: another blocking of the same products
    np.testing.assert_allclose(numpy_run.describe(frames[2]), a[2], rtol=1e-5, atol=1e-5)


def test_the_numpy_runtime_never_loads_torch(tmp_path: Path):
    """A detector with DIP-VAE runs without torch in the process (it would cost about 180 MB)."""
    import subprocess
    import sys

    script = (
        "import sys, numpy as np\n"
        "from loopclosure.config import load_config\n"
        "from loopclosure.detector import LoopDetector\n"
        "from loopclosure.types import Frame\n"
        "detector = LoopDetector(load_config('large-scale', overrides=['descriptor.name=dipvae-r64']), fps=10.0)\n"
        "rng = np.random.default_rng(0)\n"
        "for i in range(3):\n"
        "    detector.process(Frame(i, rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)))\n"
        "print(sorted(m for m in sys.modules if m == 'torch' or m.startswith('torch.')))\n")
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True, cwd=tmp_path)
    assert out.stdout.strip() == "[]"


def test_torch_file_reader_equals_torch_load_and_runs_no_code(tiny_weights: Path, tmp_path: Path):
    import collections

    import torch
    from loopclosure_plugins.descriptors.learned.torch_file import TorchFileError, read_torch_file

    saved = {"a": torch.arange(12, dtype=torch.float32).reshape(3, 4).t(),  # not contiguous: strides matter
             "b": [torch.tensor([1, 2], dtype=torch.int64), 3.5, "text"],
             "c": collections.OrderedDict(x=torch.ones(2, dtype=torch.float64)[1:])}
    path = tmp_path / "t.pt"
    torch.save(saved, path)
    read = read_torch_file(path)
    np.testing.assert_array_equal(read["a"], saved["a"].numpy())
    np.testing.assert_array_equal(read["b"][0], [1, 2])
    assert read["b"][1:] == [3.5, "text"] and read["c"]["x"].dtype == np.float64 and read["c"]["x"].shape == (1,)
    state = torch.load(tiny_weights, weights_only=True)["encoder"]
    for key, value in read_torch_file(tiny_weights)["encoder"].items():
        np.testing.assert_array_equal(value, state[key].numpy(), err_msg=key)

    torch.save({"model": collections.Counter("ab")}, path)  # a class outside what weights may hold
    with pytest.raises(TorchFileError, match="refuses collections.Counter"):
        read_torch_file(path)


def test_runtime_options_and_weights_that_do_not_fit(tiny_weights: Path, tmp_path: Path):
    import torch
    from loopclosure.errors import PluginError
    from loopclosure_plugins.descriptors.learned.dipvae import DipVaeDescriptor

    with pytest.raises(PluginError, match="unknown runtime 'onnx'"):
        plugins.create("descriptor", "dipvae-r64", runtime="onnx")
    with pytest.raises(PluginError, match="needs runtime=torch"):
        plugins.create("descriptor", "dipvae-r64", runtime="numpy", device="cuda")
    data = torch.load(tiny_weights, weights_only=True)
    data["encoder"]["fc.1.weight"] = data["encoder"]["fc.1.weight"][:, :-1]
    bad = tmp_path / "bad.pt"
    torch.save(data, bad)
    for runtime in ("numpy", "torch"):
        with pytest.raises(InputError, match="bad.pt: do not fit the model"):
            DipVaeDescriptor(size=32, weights=str(bad), runtime=runtime)
