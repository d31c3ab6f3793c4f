import json
import os
import signal
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest

from loopclosure import LoopDetector
from loopclosure.config import load_config
from loopclosure.errors import InputError
from loopclosure.persistence import load_map, read_map, save_map

from test_detector import panorama_sequence


@pytest.fixture(scope="module")
def sequence():
    frames, _ = panorama_sequence(n_out=24)
    return frames


def config(preset=None):
    return load_config(preset, ["recent_window=8", "t_inliers=30"])


def outcomes(results):
    return [(r.location, r.loop.match if r.loop else None, r.candidate, r.candidate_inliers) for r in results]


@pytest.mark.parametrize("preset", [None, "large-scale"])
def test_save_load_continue_equals_an_uninterrupted_run(sequence, tmp_path, preset):
    whole = LoopDetector(config(preset))
    expected = outcomes([whole.process(img) for img in sequence])
    first = LoopDetector(config(preset))
    head = [first.process(img) for img in sequence[:20]]
    save_map(first, tmp_path / "m.lcmap")
    restored, manifest = load_map(tmp_path / "m.lcmap")
    assert manifest["images"] == 20 and len(restored) == 20
    assert np.array_equal(restored.filter.belief, first.filter.belief)
    assert restored.map.links == first.map.links and restored.active == first.active
    tail = [restored.process(img) for img in sequence[20:]]
    assert outcomes(head + tail) == expected


def test_writes_are_atomic_and_a_failed_write_keeps_the_old_map(sequence, tmp_path, monkeypatch):
    det = LoopDetector(config())
    for img in sequence[:5]:
        det.process(img)
    path = tmp_path / "m.lcmap"
    save_map(det, path)
    before = path.read_bytes()
    det.process(sequence[5])

    def crash(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(OSError):
        save_map(det, path)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["m.lcmap"]  # no temporary file left behind


@pytest.mark.parametrize("damage, message", [
    (lambda b: b[: len(b) // 2], "truncated or corrupted"),
    (lambda b: b"\x00" * len(b), "truncated or corrupted"),
    (lambda b: b"", "truncated or corrupted"),
])
def test_damaged_map_is_a_clear_error_and_left_untouched(sequence, tmp_path, damage, message):
    det = LoopDetector(config())
    for img in sequence[:3]:
        det.process(img)
    path = tmp_path / "m.lcmap"
    save_map(det, path)
    path.write_bytes(damage(path.read_bytes()))
    damaged = path.read_bytes()
    with pytest.raises(InputError, match=message):
        load_map(path)
    assert path.read_bytes() == damaged


def _rewrite_manifest(path, change):
    with np.load(path) as archive:
        arrays = {k: archive[k] for k in archive.files}
    manifest = json.loads(arrays["manifest"].tobytes())
    change(manifest)
    arrays["manifest"] = np.frombuffer(json.dumps(manifest).encode(), np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_other_format_version_and_other_plugins_are_refused(sequence, tmp_path):
    det = LoopDetector(config())
    det.process(sequence[0])
    path = tmp_path / "m.lcmap"
    save_map(det, path)
    _rewrite_manifest(path, lambda m: m.update(version=99))
    with pytest.raises(InputError, match="version 99 is not supported"):
        read_map(path)
    save_map(det, path)
    with pytest.raises(InputError, match="built with features plugin 'orb'"):
        load_map(path, load_config(None, ["features.name=fast-teblid"]))
    _rewrite_manifest(path, lambda m: m["plugins"]["descriptor"].update(version="0.0.1"))
    with pytest.raises(InputError, match="descriptor plugin 'phog' 0.0.1"):
        load_map(path)
    assert zipfile.is_zipfile(path)


def test_a_second_session_closes_loops_with_the_first(tmp_path):
    frames, positions = panorama_sequence(n_out=24, appearance_change=False)
    det = LoopDetector(config())
    for img in frames[:24]:  # the first traversal only
        det.process(img)
    save_map(det, tmp_path / "first.lcmap")
    second, _ = load_map(tmp_path / "first.lcmap")
    second.start_session()
    results = [second.process(img) for img in frames[24:]]  # the revisit, as its own session
    assert results[0].index == 24
    cross = [(r.index, r.loop.match) for r in results if r.loop and r.loop.match < 24]
    assert len(cross) >= len(results) // 2
    assert all(abs(positions[q] - positions[m]) < 320 for q, m in cross)


KILL_SCRIPT = """
import sys
from loopclosure.cli import main
sys.argv = ["loopclosure", "run", sys.argv[1], "--out", sys.argv[2], "--checkpoint-every", "3", "--resume"]
main()
"""


@pytest.mark.slow
def test_sigkill_and_resume_gives_the_uninterrupted_outputs(rtabmap_samples, tmp_path):
    """Kill `loopclosure run` with SIGKILL at several points on real images, resume, compare outputs."""
    samples = rtabmap_samples / "samples"
    reference = tmp_path / "reference"
    subprocess.run([sys.executable, "-c", KILL_SCRIPT, str(samples), str(reference)], check=True, timeout=600)
    out = tmp_path / "killed"
    rng = np.random.default_rng(7)
    kills = 0
    checkpoint = out / "map.lcmap"
    for _ in range(4):
        # kill at a random moment after the next checkpoint lands: during frames, during a save
        before = checkpoint.stat().st_mtime_ns if checkpoint.exists() else 0
        proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(samples), str(out)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if checkpoint.exists() and checkpoint.stat().st_mtime_ns != before:
                break
            time.sleep(0.005)
        time.sleep(float(rng.uniform(0.0, 0.2)))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait()
    subprocess.run([sys.executable, "-c", KILL_SCRIPT, str(samples), str(out)], check=True, timeout=600)
    assert kills >= 1
    for name in ("loops.txt", "img2loc.txt"):
        assert (out / name).read_text() == (reference / name).read_text(), name
