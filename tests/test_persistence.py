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


def _state_of(det):
    return (len(det), det.frame_ids, det.map.image_location, det.map.links, det.active, det.filter.belief.tolist())


def test_a_checkpoint_appends_only_what_came_since_and_loads_the_same(sequence, tmp_path):
    det = LoopDetector(config())
    path = tmp_path / "m.lcmap"
    written = []
    for k, img in enumerate(sequence[:20]):
        det.process(img)
        if (k + 1) % 5 == 0:
            written.append(save_map(det, path).images)
    assert written == [5, 5, 5, 5]  # each checkpoint wrote its own five images, never the earlier ones
    assert not det.image_features.tail  # what was written is read back from the folder's files
    restored, manifest = load_map(path)
    assert manifest["images"] == 20 and _state_of(restored) == _state_of(det)
    for i in range(20):
        a, b = restored.image_features[i], det.image_features[i]
        assert np.array_equal(a.descriptors, b.descriptors) and np.array_equal(a.points, b.points)


def test_a_loaded_map_continues_in_its_folder_and_equals_an_uninterrupted_run(sequence, tmp_path):
    whole = LoopDetector(config("large-scale"))
    expected = outcomes([whole.process(img) for img in sequence])
    path = tmp_path / "m.lcmap"
    det = LoopDetector(config("large-scale"))
    got = []
    for start, stop in ((0, 7), (7, 15), (15, len(sequence))):
        if start:
            det, _ = load_map(path)
        got += [det.process(img) for img in sequence[start:stop]]
        assert save_map(det, path).images == stop - start
    assert outcomes(got) == expected


def test_saving_another_map_into_a_folder_replaces_it_whole(sequence, tmp_path):
    path = tmp_path / "m.lcmap"
    first, second = LoopDetector(config()), LoopDetector(config())
    for img in sequence[:6]:
        first.process(img)
    for img in sequence[10:14]:
        second.process(img)
    save_map(first, path)
    done = save_map(second, path)
    assert done.rewritten and done.images == 4
    assert _state_of(load_map(path)[0]) == _state_of(second)
    assert len([p for p in path.iterdir() if p.name.startswith("chunk-")]) == 1


def test_a_whole_map_is_written_in_bounded_chunks_with_its_records(sequence, tmp_path, monkeypatch):
    import loopclosure.persistence as persistence

    monkeypatch.setattr(persistence, "SEALED_CLASS_IMAGES", 7)  # as a 50,000-image map in 4,096-image chunks
    det = LoopDetector(config())
    for img in sequence[:20]:
        det.process(img)
    records = [{"frame": i} for i in range(20)]
    save_map(det, tmp_path / "m.lcmap", records=records)
    chunks = json.loads((tmp_path / "m.lcmap" / "manifest.json").read_text())["chunks"]
    assert [c["images"] for c in chunks] == [[0, 7], [7, 14], [14, 20]]
    restored, manifest = load_map(tmp_path / "m.lcmap")
    assert _state_of(restored) == _state_of(det) and manifest["records"] == records


def test_a_map_loaded_with_another_index_is_rebuilt_and_saved_without_the_old_states(sequence, tmp_path):
    det = LoopDetector(config())  # obindex-ivf, the default for ORB
    for img in sequence[:12]:
        det.process(img)
    save_map(det, tmp_path / "ivf.lcmap")
    flat_words = load_config(None, ["recent_window=8", "t_inliers=30", "index.name=obindex"])
    other, _ = load_map(tmp_path / "ivf.lcmap", flat_words)
    assert other._index_spec.name == "obindex" and len(other) == 12
    save_map(other, tmp_path / "obindex.lcmap")
    again, _ = load_map(tmp_path / "obindex.lcmap", flat_words)
    rest = sequence[12:]
    assert outcomes([again.process(img) for img in rest]) == outcomes([other.process(img) for img in rest])


def test_a_checkpoint_after_only_skipped_frames_keeps_their_records(sequence, tmp_path):
    det = LoopDetector(config())
    for img in sequence[:5]:
        det.process(img)
    records = [{"frame": i} for i in range(5)]
    save_map(det, tmp_path / "m.lcmap", records=records)
    records.append({"frame": 5, "skipped": "unreadable image"})  # a record, no image
    assert save_map(det, tmp_path / "m.lcmap", records=records).images == 0
    restored, manifest = load_map(tmp_path / "m.lcmap")
    assert len(restored) == 5 and manifest["records"] == records


def test_many_checkpoints_are_compacted_into_few_chunks(sequence, tmp_path):
    det = LoopDetector(config())
    path = tmp_path / "m.lcmap"
    compacted = False
    for img in sequence:
        det.process(img)
        compacted |= save_map(det, path).compacted
    chunks = json.loads((path / "manifest.json").read_text())["chunks"]
    assert compacted and len(chunks) < len(sequence) // 2
    assert [c["images"][0] for c in chunks] == [0] + [c["images"][1] for c in chunks[:-1]]
    assert sorted(p.name for p in path.iterdir() if p.name.startswith("chunk-")) == sorted(c["name"] for c in chunks)
    restored, _ = load_map(path)
    assert _state_of(restored) == _state_of(det)


def test_a_crash_at_any_write_leaves_the_last_complete_checkpoint(sequence, tmp_path, monkeypatch):
    """Fail the k-th file operation of a checkpoint for every k: the map loads as the previous checkpoint,
    and the next checkpoint succeeds and leaves no stray file."""
    import loopclosure.mapstore as mapstore

    det = LoopDetector(config())
    for img in sequence[:5]:
        det.process(img)
    path = tmp_path / "m.lcmap"
    save_map(det, path)
    before = _state_of(load_map(path)[0])
    det.process(sequence[5])
    real_replace = os.replace
    for k in range(100):
        calls = [0]

        def failing_replace(src, dst, k=k):
            calls[0] += 1
            if calls[0] > k:
                raise OSError("disk full")
            return real_replace(src, dst)

        monkeypatch.setattr(mapstore.os, "replace", failing_replace)
        try:
            save_map(det, path)
        except OSError:
            monkeypatch.setattr(mapstore.os, "replace", real_replace)
            assert _state_of(load_map(path)[0]) in (before, _state_of(det)), k
            continue
        monkeypatch.setattr(mapstore.os, "replace", real_replace)
        break
    assert k >= 3  # the chunk, the state and the manifest were each interrupted at least once
    det.process(sequence[6])
    save_map(det, path)
    assert _state_of(load_map(path)[0]) == _state_of(det)
    manifest = json.loads((path / "manifest.json").read_text())
    names = {p.name for p in path.iterdir()}
    assert names == {"manifest.json", manifest["state"], *(c["name"] for c in manifest["chunks"])}


@pytest.mark.parametrize("damage, message", [
    (lambda p: (p / "manifest.json").write_text("{not json"), "corrupted map manifest"),
    (lambda p: next(p.glob("chunk-*/feature_descriptors.npy")).write_bytes(b"\x93NUMPY"), "unreadable map chunk"),
    (lambda p: [f.unlink() for f in next(p.glob("chunk-*")).iterdir()], "map chunk missing"),
    (lambda p: next(p.glob("state-*")).write_bytes(b""), "unreadable map state"),
])
def test_damaged_map_is_a_clear_error_and_left_untouched(sequence, tmp_path, damage, message):
    det = LoopDetector(config())
    for img in sequence[:3]:
        det.process(img)
    path = tmp_path / "m.lcmap"
    save_map(det, path)
    damage(path)
    snapshot = {p: p.read_bytes() for p in path.rglob("*") if p.is_file()}
    with pytest.raises(InputError, match=message):
        load_map(path)
    assert {p: p.read_bytes() for p in path.rglob("*") if p.is_file()} == snapshot


def _rewrite_manifest(path, change):
    manifest = json.loads((path / "manifest.json").read_text())
    change(manifest)
    (path / "manifest.json").write_text(json.dumps(manifest))


def test_other_format_version_and_other_plugins_are_refused(sequence, tmp_path):
    det = LoopDetector(config())
    det.process(sequence[0])
    path = tmp_path / "m.lcmap"
    save_map(det, path)
    _rewrite_manifest(path, lambda m: m.update(version=99))
    with pytest.raises(InputError, match="version 99 is not supported"):
        read_map(path)
    _rewrite_manifest(path, lambda m: m.update(version=2))
    with pytest.raises(InputError, match="built with features plugin 'orb'"):
        load_map(path, load_config(None, ["features.name=fast-teblid"]))
    _rewrite_manifest(path, lambda m: m["plugins"]["descriptor"].update(version="0.0.1"))
    with pytest.raises(InputError, match="descriptor plugin 'phog' 0.0.1"):
        load_map(path)


def _write_version_1(stored, path):
    """A version-1 map file (one .npz with the manifest inside) holding what ``stored`` holds."""
    arrays = {**stored.state}
    for name in stored.segments[0].arrays:
        arrays[name] = np.concatenate([s.arrays[name] for s in stored.segments])
    arrays = {k: v for k, v in arrays.items() if not k.startswith("index.")}
    manifest = {**stored.manifest, "version": 1, "records": stored.records}
    arrays["manifest"] = np.frombuffer(json.dumps(manifest).encode(), np.uint8)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_a_version_1_map_file_is_read_and_saving_keeps_it_beside(sequence, tmp_path):
    whole = LoopDetector(config())
    expected = outcomes([whole.process(img) for img in sequence])
    det = LoopDetector(config())
    head = [det.process(img) for img in sequence[:12]]
    save_map(det, tmp_path / "new.lcmap")
    old = tmp_path / "old.lcmap"
    _write_version_1(read_map(tmp_path / "new.lcmap"), old)
    restored, manifest = load_map(old)
    assert manifest["images"] == 12 and _state_of(restored) == _state_of(det)
    assert outcomes(head + [restored.process(img) for img in sequence[12:]]) == expected
    save_map(restored, old)
    assert old.is_dir() and zipfile.is_zipfile(tmp_path / "old.lcmap.v1")
    assert _state_of(load_map(old)[0]) == _state_of(restored)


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
sys.argv = ["loopclosure", "run", sys.argv[1], "--out", sys.argv[2], "--checkpoint-every", sys.argv[3], "--resume"]
main()
"""


def _killed_and_resumed(source: str, out, every: int, rng, tries: int = 4, delay: float = 0.2) -> int:
    """Run `loopclosure run --resume` on ``source`` and SIGKILL it at a random moment after each of
    ``tries`` checkpoints lands (during frames, or during the next checkpoint); then let it finish.
    Returns how many runs were killed."""
    manifest = out / "map.lcmap" / "manifest.json"
    kills = 0
    for _ in range(tries):
        before = manifest.stat().st_mtime_ns if manifest.exists() else 0
        proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, source, str(out), str(every)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            if manifest.exists() and manifest.stat().st_mtime_ns != before:
                break
            time.sleep(0.005)
        time.sleep(float(rng.uniform(0.0, delay)))
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            kills += 1
        proc.wait()
    subprocess.run([sys.executable, "-c", KILL_SCRIPT, source, str(out), str(every)], check=True, timeout=900)
    return kills


@pytest.mark.slow
def test_sigkill_and_resume_gives_the_uninterrupted_outputs(rtabmap_samples, tmp_path):
    """Kill `loopclosure run` with SIGKILL at several points on real images, resume, compare outputs."""
    samples = str(rtabmap_samples / "samples")
    reference = tmp_path / "reference"
    subprocess.run([sys.executable, "-c", KILL_SCRIPT, samples, str(reference), "3"], check=True, timeout=600)
    out = tmp_path / "killed"
    assert _killed_and_resumed(samples, out, 3, np.random.default_rng(7)) >= 1
    for name in ("loops.txt", "img2loc.txt"):
        assert (out / name).read_text() == (reference / name).read_text(), name


@pytest.mark.slow
def test_sigkill_at_thousands_of_frames_resumes_to_the_uninterrupted_outputs(tmp_path):
    """The same on a 2,000-frame drive checkpointed every 100 frames: kills land in frames, in
    checkpoints and in compactions (every eight checkpoints)."""
    source = "sim:memory?frames=2000&seed=5&width=320&height=240"
    reference = tmp_path / "reference"
    subprocess.run([sys.executable, "-c", KILL_SCRIPT, source, str(reference), "100"], check=True, timeout=900)
    out = tmp_path / "killed"
    assert _killed_and_resumed(source, out, 100, np.random.default_rng(11), tries=5, delay=1.5) >= 3
    for name in ("loops.txt", "img2loc.txt", "frames.jsonl"):
        got, want = (out / name).read_text(), (reference / name).read_text()
        if name == "frames.jsonl":  # per-frame timings differ between runs
            got, want = ([{k: v for k, v in json.loads(line).items() if k != "timings_ms"}
                          for line in text.splitlines()] for text in (got, want))
        assert got == want, name
    manifest = json.loads((out / "map.lcmap" / "manifest.json").read_text())
    assert manifest["images"] == 2000 and len(manifest["chunks"]) < 20
