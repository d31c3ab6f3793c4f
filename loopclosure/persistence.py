"""Saving and loading the whole detector state: checkpoints that append, maps that load without a rebuild.

A map (``*.lcmap``) is a folder written by ``mapstore.MapStore`` (format version 2): immutable
chunks of images, a small state file and a manifest renamed last, so that a checkpoint writes
only the images since the previous one. A chunk holds, for its images [a, b):

- ``frame_ids`` (n,), ``image_location`` (n,), ``image_descriptors`` (n, dim), ``image_sizes`` (n, 2)
  width and height, ``image_cameras`` (n, 3, 3) intrinsics (NaN where the source gave none),
  ``image_timestamps`` (n,) seconds (NaN where unknown);
- the local features (``feature_store``): ``feature_offsets`` (n+1,) local, ``feature_points``
  (N, 2), ``feature_descriptors`` (N, bytes) uint8 or (N, dim) float32, ``feature_scores`` (N,)
  where the features plugin gives them;
- ``index.<key>`` with ``index.<key>.offsets``: what each image's index derived from it
  (``RestorableIndex.added_state``), so that loading rebuilds the location indexes without searching;
- ``records.jsonl``: the run's per-frame records of those frames, where the run keeps them.

The state file holds ``location_descriptors`` (L, dim), ``location_sums`` (L, dim), ``links``
(E, 2), ``belief`` (n,) and ``scalars`` = [active or -1, next frame index, session start]; the
manifest the configuration, the plugins (kind, name, distribution, version), the descriptor's
dimension and metric, counts, the recent loop hypotheses (``consistency``) and free ``extra`` data.

Version 1 maps (one ``.npz`` file holding the same arrays, the records in its manifest) are
still read; saving to such a path keeps the old file beside the new folder as ``NAME.v1``.
"""

from __future__ import annotations

import json
import math
import uuid
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import plugins
from .config import Config, validate
from .errors import InputError
from .feature_store import INDEX_PREFIX, FeatureStore, Segment
from .mapstore import FORMAT, SEALED_CLASS_IMAGES, VERSION, MapStore, Piece
from .types import RestorableIndex

V1_REQUIRED = {"frame_ids", "image_location", "image_descriptors", "feature_offsets", "feature_points",
               "feature_descriptors", "location_descriptors", "location_sums", "links", "belief", "scalars"}


@dataclass
class StoredMap:
    """What a map holds: its manifest, mutable state, image segments (in order) and run records."""

    path: Path
    manifest: dict
    state: dict[str, np.ndarray]
    segments: list[Segment]
    records: list[dict] | None


@dataclass
class Checkpoint:
    """What one ``save_map`` wrote: the images and records it appended, and whether chunks were merged."""

    images: int
    records: int
    rewritten: bool  # the whole map written anew (another map was there, or none)
    compacted: bool
    bytes_written: int  # the new chunk, the state and the manifest, and a compaction's merged chunk


def _plugin_versions(names: dict[str, str]) -> dict[str, dict[str, str]]:
    """Name, distribution and version of the plugins by kind (names as the detector resolved them)."""
    out = {}
    for kind, name in names.items():
        spec = plugins.get_spec(kind, name)
        out[kind] = {"name": spec.name, "distribution": spec.distribution, "version": spec.version}
    return out


def _names(detector) -> dict[str, str]:
    return {"descriptor": detector.config.descriptor.name, "features": detector.config.features.name,
            "index": detector._index_spec.name, "matcher": detector.matcher.name}


def _image_arrays(d, start: int, stop: int) -> dict[str, np.ndarray]:
    """Everything images [start, stop) brought to the map (never changed afterwards)."""
    n, dim = stop - start, int(d.descriptor.dim)
    dtype = np.float32 if d.features.descriptor_kind == "float" else np.uint8
    cameras = d.image_cameras[start:stop]
    return {
        "frame_ids": np.asarray(d.frame_ids[start:stop], dtype=np.int64),
        "image_location": np.asarray(d.map.image_location[start:stop], dtype=np.int64),
        "image_descriptors": np.asarray(d.image_descriptors[start:stop], dtype=np.float64).reshape(n, dim),
        "image_cameras": np.asarray([np.full((3, 3), np.nan) if k is None else k for k in cameras],
                                    dtype=np.float64).reshape(n, 3, 3),
        "image_timestamps": np.asarray(d.recent.stamps[start:stop], dtype=np.float64).reshape(n),
        **d.image_features.arrays(start, stop, dtype),
    }


def _state(d) -> dict[str, np.ndarray]:
    locs = d.map.locations
    dim = int(d.descriptor.dim)
    return {
        "location_descriptors": np.asarray([loc.descriptor for loc in locs], dtype=np.float64).reshape(len(locs), dim),
        "location_sums": np.asarray([loc.descriptor_sum for loc in locs], dtype=np.float64).reshape(len(locs), dim),
        "links": np.asarray(sorted((a, b) for a, bs in d.map.links.items() for b in bs if a < b),
                            dtype=np.int64).reshape(-1, 2),
        "belief": d.filter.belief.astype(np.float64),
        "scalars": np.asarray([-1 if d.active is None else d.active, d._next_index, d.session_start], dtype=np.int64),
    }


def _manifest(d, records: list[dict] | None, extra: dict | None) -> dict:
    n = len(d.frame_ids)
    return {
        "map_id": d.map_id,
        "config": json.loads(d.config.model_dump_json()),
        "plugins": _plugin_versions(_names(d)),
        "descriptor": {"dim": int(d.descriptor.dim), "metric": d.descriptor.metric},
        "images": n, "locations": len(d.map.locations),
        "last_frame": d.frame_ids[-1] if n else None,
        "records": None if records is None else len(records), "extra": extra or {},
        "consistency": [] if d.consistency is None else [
            [h.frame, h.image, h.inliers, h.accepted] for h in d.consistency.recent],
    }


def save_map(detector, path: str | Path, records: list[dict] | None = None, extra: dict | None = None) -> Checkpoint:
    """Checkpoint the detector's state (and optionally the run's per-frame records) into the map folder ``path``.

    Where ``path`` already holds an earlier checkpoint of this map, only the images and records
    since then are written (a new chunk), with the small mutable state; otherwise the whole map.
    Afterwards the detector reads the features of the images written from the folder's files.
    """
    d = detector
    path = Path(path)
    if path.is_file():  # a version-1 map file: kept beside the folder that replaces it
        path.replace(path.with_name(path.name + ".v1"))
    store = MapStore(path)
    n = len(d.frame_ids)
    m = store.manifest
    continues = (m is not None and m.get("map_id") == d.map_id and m["images"] <= n
                 and (m["images"] == 0 or m.get("last_frame") == d.frame_ids[m["images"] - 1])
                 and (m.get("records") is None) == (records is None)
                 and (records is None or m["records"] <= len(records)))
    first = m["images"] if continues else 0
    records_first = (m["records"] or 0) if continues else 0
    new_records = list(records[records_first:]) if records else []
    # a whole map is written in chunks of at most SEALED_CLASS_IMAGES images, built one at a time; the
    # last one takes the new records (and is the only one when the frames since were all skipped)
    starts = list(range(first, n, SEALED_CLASS_IMAGES)) or [first]
    records_end = records_first + len(new_records)
    pieces = [Piece((a, b), (records_first, records_end if b == n else records_first),
                    lambda a=a, b=b: _image_arrays(d, a, b), new_records if b == n else [])
              for a, b in zip(starts, starts[1:] + [n])]
    store.commit(_manifest(d, records, extra), _state(d), pieces, fresh=not continues)
    compacted = store.compact()
    known = {s.name: s for s in d.image_features.sealed}
    d.image_features.seal([known.get(c.name) or Segment(c.first, store.chunk_arrays(c), c.name)
                           for c in store.chunks])
    return Checkpoint(n - first, len(new_records), not continues, compacted, store.bytes_written)


def read_map(path: str | Path) -> StoredMap:
    """Everything a map folder (or a version-1 map file) holds, or an ``InputError`` saying what is wrong
    (nothing is changed)."""
    path = Path(path)
    if path.is_file():
        return _read_v1(path)
    if not path.is_dir():
        raise InputError(f"{path}: no such map")
    store = MapStore(path)
    if store.manifest is None:
        raise InputError(f"{path}: not a loopclosure map (no manifest.json)")
    segments, records = [], ([] if store.manifest.get("records") is not None else None)
    expected = 0
    for chunk in store.chunks:
        if chunk.first != expected:
            raise InputError(f"{path}: map chunks do not follow each other at image {expected}")
        arrays = store.chunk_arrays(chunk)
        if len(arrays.get("frame_ids", ())) != chunk.images:
            raise InputError(f"{path / chunk.name}: holds {len(arrays.get('frame_ids', ()))} images, "
                             f"the manifest says {chunk.images}")
        segments.append(Segment(chunk.first, arrays, chunk.name))
        if records is not None:
            records += store.chunk_records(chunk)
        expected = chunk.end
    if expected != store.manifest["images"]:
        raise InputError(f"{path}: chunks hold {expected} images, the manifest says {store.manifest['images']}")
    return StoredMap(path, store.manifest, store.state(), segments, records)


def _read_v1(path: Path) -> StoredMap:
    try:
        with np.load(path, allow_pickle=False) as archive:
            arrays = {name: archive[name] for name in archive.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable loopclosure map (truncated or corrupted: {exc})") from None
    if "manifest" not in arrays:
        raise InputError(f"{path}: not a loopclosure map (no manifest)")
    try:
        manifest = json.loads(arrays.pop("manifest").tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise InputError(f"{path}: corrupted map manifest") from None
    if manifest.get("format") != FORMAT:
        raise InputError(f"{path}: not a loopclosure map (format {manifest.get('format')!r})")
    if manifest.get("version") != 1:
        raise InputError(f"{path}: map format version {manifest.get('version')} is not supported "
                         f"(this loopclosure reads versions 1 and {VERSION})")
    missing = V1_REQUIRED - set(arrays)
    if missing:
        raise InputError(f"{path}: map is missing {', '.join(sorted(missing))}")
    n = len(arrays["frame_ids"])
    arrays.setdefault("image_sizes", np.zeros((n, 2), np.int64))
    arrays.setdefault("image_cameras", np.full((n, 3, 3), np.nan))
    arrays.setdefault("image_timestamps", np.full(n, np.nan))
    return StoredMap(path, manifest, arrays, [Segment(0, arrays)] if n else [], manifest.get("records"))


def check_compatible(manifest: dict, config: Config, path: Path | str) -> None:
    """A map must be used with the plugins it was built with (names and versions)."""
    wanted = _plugin_versions({"descriptor": config.descriptor.name, "features": config.features.name})
    for kind in ("descriptor", "features"):
        have = manifest["plugins"].get(kind, {})
        want = wanted[kind]
        if (have.get("name"), have.get("version")) != (want["name"], want["version"]):
            raise InputError(
                f"{path}: map was built with {kind} plugin {have.get('name')!r} {have.get('version')} "
                f"({have.get('distribution')}); this run uses {want['name']!r} {want['version']}"
            )


def load_map(path: str | Path, config: Config | None = None, **detector_options):
    """A ``LoopDetector`` restored from a map, with the map's configuration unless one is given.

    Returns ``(detector, manifest)``; the manifest carries the run's records (``records``) and extras.
    """
    from .detector import LoopDetector

    stored = read_map(path)
    manifest = stored.manifest
    config = config or validate(manifest["config"], str(path))
    check_compatible(manifest, config, path)
    det = LoopDetector(config, **detector_options)
    if (det.descriptor.dim, det.descriptor.metric) != (manifest["descriptor"]["dim"], manifest["descriptor"]["metric"]):
        raise InputError(f"{path}: map descriptors are {manifest['descriptor']}, the plugin gives "
                         f"dim {det.descriptor.dim} metric {det.descriptor.metric}")
    _restore(det, stored)
    return det, {**manifest, "records": stored.records}


def _same_index(manifest: dict, det) -> bool:
    """Whether the map's stored index states were made by the index the detector builds."""
    saved = manifest["config"].get("index", {})
    return (manifest.get("plugins", {}).get("index", {}).get("name") == det._index_spec.name
            and saved.get("options", {}) == det.config.index.options)


def _restore(det, stored: StoredMap) -> None:
    m, a, manifest = det.map, stored.state, stored.manifest
    for descriptor in a["location_descriptors"]:
        m.open_location(descriptor)
    restorable = bool(m.locations) and _same_index(manifest, det) and isinstance(m.locations[0].index, RestorableIndex)
    cameras, stamps = [], []
    for segment in stored.segments:
        s = segment.arrays
        where = np.asarray(s["image_location"])
        for loc_id in np.unique(where).tolist():  # each location's images of this segment, in order
            locals_ = np.flatnonzero(where == loc_id).tolist()
            images = [segment.first + k for k in locals_]
            index = m.locations[loc_id].index
            m.locations[loc_id].images += images
            if not det.indexes_images:  # nothing to rebuild: the stored features are not read
                for image in images:
                    index.add(image, None)
                continue
            feats = [segment.features(k) for k in locals_]
            states = [segment.index_state(k) for k in locals_] if restorable else []
            if states and all(st is not None for st in states):
                # the words each image made then: no search, and the same index as the run's
                try:
                    index.add_restored(images, [f.descriptors for f in feats], states)
                except (KeyError, ValueError) as exc:
                    raise InputError(f"{stored.path}: the stored index state of images {images[0]}-{images[-1]} "
                                     f"does not fit index plugin {det._index_spec.name!r} ({exc})") from None
            else:
                for image, f in zip(images, feats):
                    index.add(image, f.descriptors)  # rebuilt in the original order: the same index
        for local, loc_id in enumerate(where.tolist()):
            m.image_location.append(loc_id)
            g = np.array(s["image_descriptors"][local])
            if m.images is not None:
                m.images.append(g, loc_id)
            det.image_descriptors.append(g)
        cameras += [None if np.isnan(k).any() else np.array(k) for k in s["image_cameras"]]
        stamps += np.asarray(s["image_timestamps"], dtype=np.float64).tolist()
        det.frame_ids += np.asarray(s["frame_ids"]).tolist()
    if not restorable:  # states another index made would not fit this one's: later saves must not carry them
        stored.segments = [Segment(seg.first, {k: v for k, v in seg.arrays.items() if not k.startswith(INDEX_PREFIX)},
                                   seg.name) for seg in stored.segments]
    det.image_features = FeatureStore(sealed=[seg for seg in stored.segments if seg.name])
    if not det.image_features.sealed:  # a version-1 file: its arrays are in memory, held as the tail
        det.image_features = FeatureStore()
        for segment in stored.segments:
            for local in range(segment.n):
                det.image_features.append(segment.features(local), segment.index_state(local))
    for loc_id, loc in enumerate(m.locations):
        loc.descriptor = a["location_descriptors"][loc_id].copy()
        loc.descriptor_sum = a["location_sums"][loc_id].copy()
        m._descriptors[loc_id] = loc.descriptor
    for x, y in a["links"].tolist():
        m.link(x, y)
    if det.calibration is not None:  # replayed: the first mapped images are what it measured
        for g in det.image_descriptors[:det.calibration.frames]:
            det.calibration.observe(g)
    det.image_cameras = cameras
    if det.words is not None or det.image_words is not None:
        _restore_words(det, stored)
    if det.consistency is not None:
        for frame, image, inliers, accepted in manifest.get("consistency") or []:
            det.consistency.record(frame, image, inliers, bool(accepted))
    det.map_id = manifest.get("map_id") or det.map_id
    det.filter.belief = a["belief"].copy()
    active, next_index, session_start = a["scalars"].tolist()
    det.active = None if active < 0 else active
    det._next_index = next_index
    det.session_start = session_start
    det.recent.restore(stamps, session_start)  # the recent window in seconds needs them
    if det.image_words is not None and det.frame_ids:
        # the images that were candidates at the last mapped frame are counted now, not by the next
        # frame (2.7 s for 21,815 images): they are candidates for every frame after it
        last = stamps[-1] if stamps and not math.isnan(stamps[-1]) else None
        det.image_words.admit(det.recent.eligible(det.frame_ids, session_start, det.frame_ids[-1], last))


def _restore_words(det, stored: StoredMap) -> None:
    """The locations' bags of shared words and the images' fine words, from each image's stored
    words (assigned again where a map has too few: one written without word proposals, or by a
    version that did not store them)."""
    nearest = 2 if det.image_words is not None else 1
    # the descriptors are read only where the words must be assigned again or give the signatures
    signed = det.image_words is not None and det.image_words.max_hamming is not None
    for segment in stored.segments:
        for local in range(segment.n):
            words = segment.words(local)
            reassign = words is None or (words.ndim == 1 and nearest > 1)
            descriptors = segment.descriptors(local) if signed or reassign else None
            if reassign:
                words = det._word_source.shared_words(descriptors, nearest=nearest)
            location = det.map.image_location[segment.first + local]
            if det.words is not None:
                det.words.add(location, words if words.ndim == 1 else words[:, 0])
            if det.image_words is not None:
                det.image_words.add(location, words, descriptors)
