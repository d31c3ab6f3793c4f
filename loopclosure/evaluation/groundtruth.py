"""Ground truth named on the command line: a file by its suffix, a pose file, or a dataset that derives its own.

The ground-truth type and its formats are in ``loopclosure.groundtruth``, below the datasets and
the simulator that produce ground truth; only resolving a spec to a dataset loader lives here.
"""

from __future__ import annotations

import inspect
from pathlib import Path

from ..datasets.options import parse_spec
from ..errors import InputError
from ..groundtruth.loops import GroundTruth, read_bmp, read_loops_csv, read_loops_txt, read_mat
from ..groundtruth.poses import ground_truth_from_pose_file


def load_ground_truth(spec: str | Path) -> GroundTruth:
    """A ground truth from a file (by suffix) or a spec.

    Files: ``.mat`` (``FILE.mat?var=NAME`` picks the variable), ``.csv`` (the corrected CSVs),
    ``.bmp``/``.png`` (RTAB-Map's image matrix), ``.txt`` (HTMap's sparse loop file).
    Specs: ``poses:FILE?distance=5&angle=30&exclude=100`` (KITTI/TUM/x-y pose files) and
    ``NAME:PATH?opts`` for a dataset loader that derives its own ground truth (e.g. nordland, kitti).
    Any spec takes ``?step=K`` to keep every K-th image, matching a subsampled source.
    """
    text = str(spec)
    head, options = parse_spec(text)
    kind, sep, rest = head.partition(":")
    path = Path(head)
    step = 1
    if path.is_file() or kind == "poses":
        step = int(options.pop("step", 1))
        if step < 1:
            raise InputError(f"ground truth {text!r}: step must be >= 1")
    if path.is_file():
        suffix = path.suffix.lower()
        if suffix == ".mat":
            gt = read_mat(path, options.pop("var", None))
        elif suffix == ".csv":
            gt = read_loops_csv(path)
        elif suffix in (".bmp", ".png", ".pgm", ".tif", ".tiff"):
            gt = read_bmp(path)
        elif suffix == ".txt":
            gt = read_loops_txt(path)
        else:
            raise InputError(f"{path}: unknown ground-truth format {suffix!r} (.mat, .csv, .bmp, .png, .txt)")
        _reject_unknown(options, text)
    elif sep and kind == "poses":
        gt = ground_truth_from_pose_file(rest, **options)
    elif sep and len(kind) > 1:
        gt = ground_truth_of_dataset(kind, rest, options)
    else:
        raise InputError(f"ground truth {text!r}: no such file, and not a poses:FILE or NAME:PATH spec")
    return gt.subsample(range(0, gt.n, step)) if step > 1 else gt


def _reject_unknown(options: dict, spec: str) -> None:
    if options:
        raise InputError(f"ground truth {spec!r}: unknown option(s) {', '.join(sorted(options))}")


def ground_truth_of_dataset(kind: str, path: str, options: dict) -> GroundTruth:
    """The ground truth a dataset loader derives itself; options go to the loader or its ``ground_truth``."""
    from ..datasets import GroundTruthSource, open_source

    source_probe = open_source(f"{kind}:{path}", **_loader_options(kind, options))
    if not isinstance(source_probe, GroundTruthSource):
        raise InputError(f"dataset {kind!r} has no ground truth of its own; give a ground-truth file")
    gt_options = {k: v for k, v in options.items() if k not in _loader_options(kind, options)}
    try:
        inspect.signature(source_probe.ground_truth).bind(**gt_options)
    except TypeError as exc:
        raise InputError(f"ground truth of {kind!r}: {exc}") from None
    return source_probe.ground_truth(**gt_options)


def _loader_options(kind: str, options: dict) -> dict:
    from ..datasets import _factory

    accepted = inspect.signature(_factory(kind)).parameters
    return {k: v for k, v in options.items() if k in accepted}
