"""Saving and loading the whole detector state in a versioned, atomically written map file.

The file (``*.lcmap``) is an uncompressed NumPy ``.npz`` archive (a zip with a CRC per
member) holding a JSON manifest and the arrays below. Format version 1:

- ``manifest``: format name and version, the configuration, the plugins (kind, name,
  distribution, version), the descriptor's dimension and metric, counts, the run's own
  per-frame records (``records``, optional) and free ``extra`` data;
- ``frame_ids`` (n,), ``image_location`` (n,), ``image_descriptors`` (n, dim),
  ``feature_offsets`` (n+1,), ``feature_points`` (N, 2), ``feature_descriptors`` (N, bytes) uint8
  for binary features or (N, dim) float32 for float ones;
- ``location_descriptors`` (L, dim), ``location_sums`` (L, dim), ``links`` (E, 2);
- ``belief`` (n,), ``scalars`` = [active or -1, next frame index, session start];
- optional (absent from older maps): ``feature_scores`` (N,) where the features plugin gives
  them, ``image_sizes`` (n, 2) width and height, ``image_cameras`` (n, 3, 3) each image's intrinsics (NaN
  where the source gave none), ``image_timestamps`` (n,) seconds (NaN where unknown), and the
  manifest's ``consistency``, the recent loop hypotheses as [frame, image, inliers, accepted].

The per-location binary indexes are derived data: loading rebuilds them by adding every
image's descriptors again in the original order, which gives the same index bit for bit
(the index is deterministic), whatever index plugin is configured.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from . import plugins
from .config import Config, validate
from .errors import InputError
from .io import atomic_write_bytes
from .types import Features

FORMAT = "loopclosure-map"
VERSION = 1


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


def save_map(detector, path: str | Path, records: list[dict] | None = None, extra: dict | None = None) -> None:
    """Write the detector's state (and optionally the run's per-frame records) to ``path`` atomically."""
    d = detector
    n = len(d.frame_ids)
    dim = int(d.descriptor.dim)
    feats: list[Features] = d.image_features
    offsets = np.zeros(n + 1, dtype=np.int64)
    offsets[1:] = np.cumsum([len(f) for f in feats]) if n else []
    nbytes = next((f.descriptors.shape[1] for f in feats if len(f)), 32)
    dtype = np.float32 if d.features.descriptor_kind == "float" else np.uint8
    scored = n > 0 and all(f.scores is not None for f in feats)
    locs = d.map.locations
    manifest = {
        "format": FORMAT, "version": VERSION,
        "config": json.loads(d.config.model_dump_json()),
        "plugins": _plugin_versions(_names(d)),
        "descriptor": {"dim": dim, "metric": d.descriptor.metric},
        "images": n, "locations": len(locs),
        "location_images": [list(map(int, loc.images)) for loc in locs],
        "records": records, "extra": extra or {},
        "consistency": [] if d.consistency is None else [
            [h.frame, h.image, h.inliers, h.accepted] for h in d.consistency.recent],
    }
    arrays: dict[str, Any] = {
        "manifest": np.frombuffer(json.dumps(manifest).encode(), dtype=np.uint8),
        "frame_ids": np.asarray(d.frame_ids, dtype=np.int64),
        "image_location": np.asarray(d.map.image_location, dtype=np.int64),
        "image_descriptors": np.asarray(d.image_descriptors, dtype=np.float64).reshape(n, dim),
        "feature_offsets": offsets,
        "feature_points": np.concatenate([f.points for f in feats]).astype(np.float32) if n else np.zeros((0, 2), np.float32),
        "feature_descriptors": (np.concatenate([f.descriptors for f in feats]).astype(dtype) if n
                                else np.zeros((0, nbytes), dtype)),
        "location_descriptors": np.asarray([loc.descriptor for loc in locs], dtype=np.float64).reshape(len(locs), dim),
        "location_sums": np.asarray([loc.descriptor_sum for loc in locs], dtype=np.float64).reshape(len(locs), dim),
        "links": np.asarray(sorted((a, b) for a, bs in d.map.links.items() for b in bs if a < b),
                            dtype=np.int64).reshape(-1, 2),
        "belief": d.filter.belief.astype(np.float64),
        "scalars": np.asarray([-1 if d.active is None else d.active, d._next_index, d.session_start], dtype=np.int64),
        **({"feature_scores": np.concatenate([f.scores for f in feats]).astype(np.float32)} if scored else {}),
        "image_sizes": np.asarray([f.size or (0, 0) for f in feats], dtype=np.int64).reshape(n, 2),
        "image_cameras": np.asarray([np.full((3, 3), np.nan) if k is None else k for k in d.image_cameras],
                                    dtype=np.float64).reshape(n, 3, 3),
        "image_timestamps": np.asarray(d.recent.stamps, dtype=np.float64).reshape(n),
    }
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write_bytes(Path(path), buffer.getvalue())


def read_map(path: str | Path) -> tuple[dict, dict[str, np.ndarray]]:
    """The manifest and arrays of a map file, or an ``InputError`` saying what is wrong (the file is not touched)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such map file")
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
    if manifest.get("version") != VERSION:
        raise InputError(f"{path}: map format version {manifest.get('version')} is not supported "
                         f"(this loopclosure reads version {VERSION})")
    missing = {"frame_ids", "image_location", "image_descriptors", "feature_offsets", "feature_points",
               "feature_descriptors", "location_descriptors", "location_sums", "links", "belief", "scalars"} - set(arrays)
    if missing:
        raise InputError(f"{path}: map is missing {', '.join(sorted(missing))}")
    return manifest, arrays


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
    """A ``LoopDetector`` restored from a map file, with the map's configuration unless one is given.

    Returns ``(detector, manifest)``; the manifest carries the run's records and extras.
    """
    from .detector import LoopDetector

    manifest, a = read_map(path)
    config = config or validate(manifest["config"], str(path))
    check_compatible(manifest, config, path)
    det = LoopDetector(config, **detector_options)
    if (det.descriptor.dim, det.descriptor.metric) != (manifest["descriptor"]["dim"], manifest["descriptor"]["metric"]):
        raise InputError(f"{path}: map descriptors are {manifest['descriptor']}, the plugin gives "
                         f"dim {det.descriptor.dim} metric {det.descriptor.metric}")
    _restore(det, manifest, a)
    return det, manifest


def _restore(det, manifest: dict, a: dict[str, np.ndarray]) -> None:
    m = det.map
    for loc_id, images in enumerate(manifest["location_images"]):
        m.open_location(a["location_descriptors"][loc_id])
        m.locations[loc_id].images = []
    offsets = a["feature_offsets"]
    image_location = a["image_location"].tolist()
    for image, loc_id in enumerate(image_location):
        part = slice(offsets[image], offsets[image + 1])
        size = tuple(int(v) for v in a["image_sizes"][image]) if "image_sizes" in a else None
        feats = Features(a["feature_points"][part].copy(), a["feature_descriptors"][part].copy(),
                         a["feature_scores"][part].copy() if "feature_scores" in a else None,
                         size if size and size[0] > 0 else None)
        loc = m.locations[loc_id]
        loc.images.append(image)
        loc.index.add(image, feats.descriptors)  # rebuilds the derived index, in the original order
        m.image_location.append(loc_id)
        if m.images is not None:
            m.images.append(a["image_descriptors"][image], loc_id)
        det.image_features.append(feats)
        det.image_descriptors.append(a["image_descriptors"][image].copy())
    for loc_id, loc in enumerate(m.locations):
        loc.descriptor = a["location_descriptors"][loc_id].copy()
        loc.descriptor_sum = a["location_sums"][loc_id].copy()
        m._descriptors[loc_id] = loc.descriptor
    for x, y in a["links"].tolist():
        m.link(x, y)
    if det.calibration is not None:  # replayed: the first mapped images are what it measured
        for g in det.image_descriptors[:det.calibration.frames]:
            det.calibration.observe(g)
    cameras = a.get("image_cameras")
    det.image_cameras = [None] * len(image_location) if cameras is None else [
        None if np.isnan(k).any() else k.copy() for k in cameras]
    if det.consistency is not None:
        for frame, image, inliers, accepted in manifest.get("consistency") or []:
            det.consistency.record(frame, image, inliers, bool(accepted))
    det.frame_ids = a["frame_ids"].tolist()
    det.filter.belief = a["belief"].copy()
    active, next_index, session_start = a["scalars"].tolist()
    det.active = None if active < 0 else active
    det._next_index = next_index
    det.session_start = session_start
    stamps = a.get("image_timestamps")  # the recent window in seconds needs them
    det.recent.restore(stamps.tolist() if stamps is not None else [float("nan")] * len(det.frame_ids), session_start)
