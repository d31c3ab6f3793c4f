"""The batch runner: a source through the detector, and the run folder it writes."""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .config import Config, write_config
from .detector import STAGES, LoopDetector
from .errors import InputError
from .io import atomic_write_text, format_loops
from .types import Frame, FrameResult

FrameCallback = Callable[[int, int, FrameResult], None]  # (done, total, result)


@dataclass
class RunResult:
    """Per-frame results of a whole sequence, and what the run folder holds."""

    frames: list[FrameResult]
    names: list[str]
    locations: int
    runtime_s: float
    recent_window: int
    t_nn: float
    skipped: list[dict] = field(default_factory=list)

    def loops(self) -> list[list[int]]:
        return [[r.loop.match] if r.loop else [] for r in self.frames]

    def summary(self) -> dict:
        per_frame = np.array([sum(r.timings_ms.values()) for r in self.frames if not r.skipped] or [0.0])
        stages = {
            stage: _stats([r.timings_ms.get(stage, 0.0) for r in self.frames if not r.skipped]) for stage in STAGES
        }
        return {
            "frames": len(self.frames),
            "locations": self.locations,
            "loops": sum(1 for r in self.frames if r.loop),
            "runtime_s": round(self.runtime_s, 4),
            "per_frame_ms": _stats(per_frame.tolist()),
            "stage_ms": stages,
            "locations_searched_per_frame": float(np.mean([len(r.candidate_locations) for r in self.frames] or [0])),
            "recent_window": self.recent_window,
            "t_nn": self.t_nn,
            "skipped": self.skipped,
        }


def _stats(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        a = np.zeros(1)
    return {"median": round(float(np.median(a)), 3), "p95": round(float(np.percentile(a, 95)), 3),
            "max": round(float(a.max()), 3), "mean": round(float(a.mean()), 3)}


def run(source: Sequence[Frame], config: Config | None = None, on_frame: FrameCallback | None = None,
        strict: bool = False, detector: LoopDetector | None = None) -> RunResult:
    """Run the detector over every frame of ``source``; unreadable frames are skipped and recorded."""
    config = config or Config()
    detector = detector or LoopDetector(config, fps=getattr(source, "fps", None), sequence_length=len(source))
    results: list[FrameResult] = []
    names: list[str] = []
    skipped: list[dict] = []
    t0 = time.perf_counter()
    total = len(source)
    for i in range(total):
        try:
            frame = source[i]
        except InputError as exc:
            if strict:
                raise
            result = FrameResult(index=i, location=None, skipped=str(exc))
            names.append("")
        else:
            result = detector.process(frame)
            names.append(frame.name)
        if result.skipped:
            skipped.append({"index": i, "name": names[-1], "reason": result.skipped})
        results.append(result)
        if on_frame:
            on_frame(i + 1, total, result)
    return RunResult(results, names, len(detector.map), time.perf_counter() - t0,
                     detector.recent_window, detector.t_nn, skipped)


def write_run(result: RunResult, config: Config, out: Path, extra: dict | None = None) -> dict:
    """Write loops.txt, img2loc.txt, frames.jsonl, summary.json and config.yaml into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_config(config, out / "config.yaml")
    atomic_write_text(out / "loops.txt", format_loops(result.loops()))
    atomic_write_text(out / "img2loc.txt", "".join(
        f"{r.index}\t{-1 if r.location is None else r.location}\n" for r in result.frames))
    lines = []
    for r, name in zip(result.frames, result.names):
        record = {k: v for k, v in asdict(r).items() if k != "loop"}
        record["name"] = name
        record["loop"] = None if r.loop is None else {"match": r.loop.match, "inliers": r.loop.inliers,
                                                      "score": r.loop.score}
        record["timings_ms"] = {k: round(v, 3) for k, v in r.timings_ms.items()}
        lines.append(json.dumps(record))
    atomic_write_text(out / "frames.jsonl", "\n".join(lines) + "\n")
    summary = result.summary()
    summary.update(extra or {})
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary
