"""The batch runner: a source through the detector, with checkpoints, resume and sessions on a saved map."""

from __future__ import annotations

import json
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .config import Config, write_config
from .detector import DESCRIBE_STAGES, STAGES, LoopDetector
from .errors import InputError
from .io import atomic_write_text, format_loops
from .types import Frame, FrameResult, LoopClosure

FrameCallback = Callable[[int, int, FrameResult], None]  # (done, total, result)
# (first frame to process: > 0 when resumed, total, loops already closed: those of the checkpoint or map's frames)
StartCallback = Callable[[int, int, int], None]
MAP_FILE = "map.lcmap"
# what `eval` and `analyze` derive from a run folder: stale, and removed, once the folder holds a new run
DERIVED_FILES = ("eval.json", "analysis.json")
DERIVED_FOLDER = "analysis"


class RunInterrupted(Exception):
    """``stop`` ended the run between two frames; the state before ``next_frame`` is in ``saved`` (or nowhere)."""

    def __init__(self, next_frame: int, total: int, saved: Path | None) -> None:
        super().__init__(f"interrupted before frame {next_frame} of {total}")
        self.next_frame, self.total, self.saved = next_frame, total, saved


@dataclass
class RunResult:
    """Per-frame results of a whole sequence (earlier sessions included), and what the run folder holds."""

    frames: list[FrameResult]
    names: list[str]
    locations: int
    runtime_s: float
    recent_window: int
    t_nn: float
    skipped: list[dict] = field(default_factory=list)
    session_start: int = 0  # index of the first frame of this session (0 without a prior map)

    def loops(self) -> list[list[int]]:
        return [[r.loop.match] if r.loop else [] for r in self.frames]

    def summary(self) -> dict:
        own = [r for r in self.frames[self.session_start:] if not r.skipped]
        per_frame = [sum(r.timings_ms.values()) for r in own]
        summary = {
            "frames": len(self.frames),
            "locations": self.locations,
            "loops": sum(1 for r in self.frames if r.loop),
            "runtime_s": round(self.runtime_s, 4),
            "per_frame_ms": summary_stats(per_frame),
            "stage_ms": {stage: summary_stats([r.timings_ms.get(stage, 0.0) for r in own]) for stage in STAGES},
            "locations_searched_per_frame": float(np.mean([len(r.candidate_locations) for r in own] or [0])),
            "recent_window": self.recent_window,
            "t_nn": self.t_nn,
            "skipped": self.skipped,
        }
        if self.session_start:
            summary["session_start"] = self.session_start
            summary["cross_session_loops"] = sum(
                1 for r in self.frames[self.session_start:] if r.loop and r.loop.match < self.session_start)
        return summary


def summary_stats(values: Sequence[float]) -> dict[str, float]:
    """Median, p95, max and mean of per-frame values (zeros for none), rounded for summaries."""
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        a = np.zeros(1)
    return {"median": round(float(np.median(a)), 3), "p95": round(float(np.percentile(a, 95)), 3),
            "max": round(float(a.max()), 3), "mean": round(float(a.mean()), 3)}


def record_of(result: FrameResult, name: str) -> dict:
    """A frame's result as plain JSON data (a line of frames.jsonl)."""
    record = {k: v for k, v in asdict(result).items() if k != "loop"}
    record["name"] = name
    record["loop"] = None if result.loop is None else {
        "match": result.loop.match, "inliers": result.loop.inliers, "score": result.loop.score}
    record["timings_ms"] = {k: round(v, 3) for k, v in result.timings_ms.items()}
    return record


def result_of(record: dict) -> FrameResult:
    """The inverse of :func:`record_of` (keypoint pairs are not kept in records)."""
    data = {k: v for k, v in record.items() if k not in ("name", "loop")}
    loop = record.get("loop")
    if loop:
        empty = np.zeros((0, 2), np.float32)
        data["loop"] = LoopClosure(record["index"], loop["match"], loop["inliers"], loop["score"], empty, empty)
    return FrameResult(**data)


def run(source: Sequence[Frame], config: Config | None = None, on_frame: FrameCallback | None = None,
        strict: bool = False, prior_map: Path | None = None, checkpoint: Path | None = None,
        checkpoint_every: int = 0, resume: bool = False, detector: LoopDetector | None = None,
        stop: Callable[[], bool] | None = None, stop_checkpoint: Path | None = None,
        on_start: StartCallback | None = None, batch: int = 1, ahead: bool = False) -> RunResult:
    """Run the detector over every frame of ``source``.

    With ``batch`` > 1 the frames are read that many at a time and their global descriptors and
    local features computed together (the plugins' batch calls: faster on a GPU; on a CPU a batch
    is often slower per image), then processed one by one as always. With ``ahead`` the next
    frames are read and described on a second thread while the current ones are searched and
    verified: on two cores a learned feature's cost overlaps the rest of the pipeline (the
    results are the same; the plugins' describe calls then run on that thread). Which of the two
    describe stages that thread takes follows the stage times measured so far (``AheadSplit``), so
    that neither thread waits long for the other.

    Unreadable frames are skipped and recorded. With ``checkpoint``, the whole state is saved
    there every ``checkpoint_every`` frames and at the end; ``resume`` continues from it, and
    gives exactly the results of an uninterrupted run. ``prior_map`` starts from a saved map:
    ``source`` is then a new session whose frames are numbered after the map's and may close
    loops with any of its images. ``detector`` runs a detector built by the caller (e.g. with
    an oracle proposer) instead of one built from ``config``.

    ``stop`` is asked before each frame (e.g. after Ctrl-C); when it says so, the state is saved
    to ``checkpoint`` (or ``stop_checkpoint``), so that ``resume`` can go on from there, and
    ``RunInterrupted`` says where. ``on_start(first, total, loops)`` reports the first frame to process and the
    loops of the frames before it (a checkpoint's or a prior map's), so that a count shown per frame ends at the
    summary's ``loops``.
    """
    from .persistence import load_map, save_map

    config = config or Config()
    options = {"fps": getattr(source, "fps", None), "sequence_length": len(source)}
    records: list[dict] = []
    if resume and checkpoint is not None and checkpoint.exists():
        detector, manifest = load_map(checkpoint, config, **options)
        _check_same_config(manifest["config"], config, checkpoint)
        records = list(manifest["records"] or [])
        offset, start = manifest["extra"]["source_offset"], manifest["extra"]["next"]
    elif prior_map is not None:
        detector, manifest = load_map(prior_map, config, **options)
        records = list(manifest["records"] or [])
        detector.start_session()
        offset, start = detector._next_index, 0
    else:
        detector, offset, start = (detector if detector is not None else LoopDetector(config, **options)), 0, 0
    session_start = offset
    if len(records) < offset:  # a map saved without its run's records: pad so indices line up
        records += [record_of(FrameResult(i, None, skipped="earlier session"), "") for i in range(len(records), offset)]

    def save(next_frame: int, path: Path | None = checkpoint) -> None:
        save_map(detector, path, records=records,
                 extra={"source_offset": offset, "next": next_frame, "frames": len(source)})

    t0 = time.perf_counter()
    total = len(source)
    if on_start:
        on_start(start, total, sum(1 for r in records if r["loop"]))
    if batch < 1:
        raise ValueError("batch must be >= 1")

    def process(i: int, frame: Frame | None, described) -> None:
        """Frame ``i`` of the source through the detector (or recorded as unreadable), then checkpointed."""
        if frame is None:
            exc = described
            result = FrameResult(index=offset + i, location=None, skipped=str(exc))
            name = Path(exc.path).name if getattr(exc, "path", None) else ""
        else:
            result = detector.process(frame, described=described)
            name = frame.name
            if result.skipped is None:  # a skipped frame says nothing about a whole one's cost
                split.observe(result.timings_ms)
        records.append(record_of(result, name))
        if on_frame:
            on_frame(i + 1, total, result)
        if checkpoint is not None and checkpoint_every and (i + 1) % checkpoint_every == 0 and i + 1 < total:
            save(i + 1)

    read: dict[int, tuple] = {}  # frame -> (frame, described) or (None, the read error)
    worker = ThreadPoolExecutor(1, thread_name_prefix="describe") if ahead else None
    split = AheadSplit()
    pending: Future | None = None  # the worker's next block of frames
    try:
        for i in range(start, total):
            if stop is not None and stop():  # between frames, where the state is whole
                kept = checkpoint or stop_checkpoint
                if kept is not None:
                    save(i, kept)
                raise RunInterrupted(i, total, kept)
            if i not in read:
                end = min(total, i + batch)
                read = pending.result() if pending is not None else \
                    _read_ahead(source, detector, i, end, offset, strict, DESCRIBE_STAGES if worker else ())
                pending = None if worker is None or end >= total else worker.submit(
                    _read_ahead, source, detector, end, min(total, end + batch), offset, strict, split.stages())
            process(i, *read.pop(i))
    finally:
        if worker is not None:
            worker.shutdown(wait=True, cancel_futures=True)
    if checkpoint is not None:
        save(total)
    results = [result_of(r) for r in records]
    skipped = [{"index": r["index"], "name": r["name"], "reason": r["skipped"]}
               for r in records[session_start:] if r["skipped"]]
    return RunResult(results, [r["name"] for r in records], len(detector.map), time.perf_counter() - t0,
                     detector.recent_window, detector.t_nn, skipped, session_start)


class AheadSplit:
    """Which describe stages the second thread computes with ``ahead``: of the global descriptor and
    the local features, the share that makes the busier thread the least busy by the stage times
    so far (both at first). The main thread computes the other stage and searches and verifies."""

    SHARES = (DESCRIBE_STAGES, ("features",), ("descriptor",))

    def __init__(self, smoothing: float = 0.1) -> None:
        self.smoothing = smoothing
        self.ms: dict[str, float] = {}  # running means: descriptor, features, and the rest of a frame

    def observe(self, timings_ms: dict[str, float]) -> None:
        if not all(stage in timings_ms for stage in DESCRIBE_STAGES):
            return
        rest = sum(v for k, v in timings_ms.items() if k not in DESCRIBE_STAGES)
        for key, value in (*((k, timings_ms[k]) for k in DESCRIBE_STAGES), ("rest", rest)):
            old = self.ms.get(key)
            self.ms[key] = value if old is None else old + self.smoothing * (value - old)

    def stages(self) -> tuple[str, ...]:
        if not self.ms:
            return DESCRIBE_STAGES

        def busier(share: tuple[str, ...]) -> float:
            ahead = sum(self.ms[k] for k in share)
            return max(ahead, self.ms["rest"] + sum(self.ms[k] for k in DESCRIBE_STAGES) - ahead)

        return min(self.SHARES, key=busier)


def _read_ahead(source, detector: LoopDetector, first: int, stop: int, offset: int, strict: bool,
                describe: Sequence[str] = ()) -> dict[int, tuple]:
    """Frames [first, stop) read and, for more than one, described together (the ``describe`` stages,
    or both), or one frame's ``describe`` stages; a frame that cannot be read carries its InputError
    instead (raised at once with ``strict``)."""
    out: dict[int, tuple] = {}
    frames = []
    for i in range(first, stop):
        try:
            frame = source[i]
        except InputError as exc:
            if strict:
                raise
            out[i] = (None, exc)
            continue
        frame.index = offset + i
        frames.append((i, frame))
    if len(frames) > 1:
        described = detector.describe_batch([f for _, f in frames], describe or DESCRIBE_STAGES)
    else:
        described = [detector.describe(f, describe) if describe else None for _, f in frames]
    for (i, frame), d in zip(frames, described):
        out[i] = (frame, d)
    return out


def _check_same_config(saved: dict, config: Config, path: Path) -> None:
    """Resuming with other settings would silently mix two runs; name the keys that differ."""
    current = json.loads(config.model_dump_json())
    differ = [f"{section}.{key}" for section in current for key in current[section]
              if saved.get(section, {}).get(key) != current[section][key]]
    if differ:
        raise InputError(f"{path}: the checkpoint was made with other settings ({', '.join(differ)}); "
                         "resume with the same configuration or start a new run folder")


def write_run(result: RunResult, config: Config, out: Path, extra: dict | None = None) -> dict:
    """Write loops.txt, img2loc.txt, frames.jsonl, summary.json and config.yaml into ``out``.

    A previous run's evaluation and analysis in ``out`` are removed first: they describe other loops.
    """
    import shutil

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for name in DERIVED_FILES:
        (out / name).unlink(missing_ok=True)
    if (out / DERIVED_FOLDER).is_dir():
        shutil.rmtree(out / DERIVED_FOLDER)
    write_config(config, out / "config.yaml")
    atomic_write_text(out / "loops.txt", format_loops(result.loops()))
    atomic_write_text(out / "img2loc.txt", "".join(
        f"{r.index}\t{-1 if r.location is None else r.location}\n" for r in result.frames))
    lines = [json.dumps(record_of(r, name)) for r, name in zip(result.frames, result.names)]
    atomic_write_text(out / "frames.jsonl", "\n".join(lines) + "\n")
    summary = result.summary()
    summary.update(extra or {})
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
