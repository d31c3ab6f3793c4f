"""The SLAM pipeline behind ``loopclosure slam``: KISS-ICP odometry, HTMap loops, iSAM2 pose graph.

``run`` reads a KITTI-layout sequence, selects keyframes by motion, closes loops through
``LoopCloser`` and keeps the GTSAM graph solved with iSAM2 as loops arrive; it writes the
trajectories, the g2o graph, the loops, a plot and ``summary.json`` (with ATE when ground
truth exists).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable

import numpy as np

from loopclosure.config import Config, write_config
from loopclosure.io import atomic_write_text

from .api import LoopCloser, LoopCloserOptions, LoopResult
from .constraints import LoopConstraint, RegistrationParams
from .geometry import ate_rmse, change_frame, invert, pair_errors, pose_error, relative
from .kitti import open_sequence
from .odometry import KeyframePolicy, KeyframeSelector, LidarOdometry, kiss_config
from .outputs import write_loops, write_plot, write_slam_page, write_trajectories
from .posegraph import DEFAULT_BATCH, PoseGraph, RobustKernel
from .sources import SensorSequence

# Frames this close in travel to the query are not loop candidates (they are odometry's job).
RECENT_TRAVEL_M = 40.0
# A loop moves many poses at once: extra iSAM2 iterations let relinearisation catch up.
LOOP_EXTRA_ISAM_ITERATIONS = 2


@dataclass
class SlamParams:
    keyframes: KeyframePolicy = field(default_factory=KeyframePolicy)
    registration: RegistrationParams = field(default_factory=RegistrationParams)
    kernel: str = "cauchy"
    kernel_param: float | None = None
    local_map_keyframes: int = 1
    batch: str = DEFAULT_BATCH  # final batch solve: pcm (consistent loops, then TLS), lm, gnc or none
    max_range_m: float = 100.0
    deskew: bool | None = None  # motion-compensate each scan; None: where the source's scans are skewed
    max_frames: int | None = None


@dataclass
class SlamResult:
    summary: dict
    keyframe_frames: list[int]
    odometry: np.ndarray  # K x 4 x 4, camera frame
    optimized: np.ndarray
    stamps: np.ndarray | None = None  # each keyframe's time [s] (its frame number where times are unknown)
    loops: list[tuple[int, int]] = field(default_factory=list)  # (i, j) keyframes of each accepted loop


def run(source: str | Path, out: str | Path, params: SlamParams | None = None, config: Config | None = None,
        on_frame: Callable[[int, int, dict], None] | None = None) -> SlamResult:
    """Run the pipeline on a KITTI-layout sequence folder and write its results to ``out``."""
    return run_sequence(open_sequence(source), out, params, config, on_frame)


def run_sequence(seq: SensorSequence, out: str | Path, params: SlamParams | None = None,
                 config: Config | None = None, on_frame: Callable[[int, int, dict], None] | None = None) -> SlamResult:
    """Run the pipeline on any sensor sequence (KITTI folder, bag, in-memory simulation) into ``out``."""
    params = params or SlamParams()
    if params.deskew is None:
        params = replace(params, deskew=bool(seq.skewed_scans))
    config = config or Config()
    out = Path(out)
    n_frames = len(seq) if params.max_frames is None else min(len(seq), params.max_frames)
    state = SlamState(seq.K, seq.T_cam_velo, params, config)
    for f in range(n_frames):
        state.step(f, seq.scan(f), lambda f=f: seq.image(f))
        if on_frame:
            on_frame(f + 1, n_frames, {"keyframes": len(state.graph), "loops": len(state.closer.constraints)})
    optimized_values = _final_solve(state.graph, params.batch)
    return _write(out, seq, state, optimized_values, params, config)


class SlamState:
    """Everything the per-frame loop updates: one scan in (with its image, read only for keyframes),
    keyframes, loops and the iSAM2 estimate out. ``run_sequence`` drives it over a sequence; a live
    node drives it as scans arrive."""

    def __init__(self, K: np.ndarray, T_cam_velo: np.ndarray, params: SlamParams, config: Config) -> None:
        self.params = params
        self.T_cam_velo = np.asarray(T_cam_velo, dtype=np.float64)
        # deskewing undecided (None) is settled by the first scan's source: see ``step``
        self.odometry = None if params.deskew is None else self._odometry(params.deskew)
        self.selector = KeyframeSelector(params.keyframes)
        recent = max(10, int(round(RECENT_TRAVEL_M / params.keyframes.distance_m)))
        self.closer = LoopCloser(K, T_cam_velo, config,
                                 LoopCloserOptions(params.registration, params.local_map_keyframes, recent))
        self.graph = PoseGraph(RobustKernel(params.kernel, params.kernel_param))
        self.keyframe_frames: list[int] = []
        self.timings: list[dict[str, float]] = []  # one per keyframe
        self._odometry_ms = 0.0  # odometry time of the frames since the last keyframe
        self.frames_processed = 0

    def _odometry(self, deskew: bool) -> LidarOdometry:
        return LidarOdometry(kiss_config(max_range=self.params.max_range_m, deskew=deskew,
                                         voxel_size=self.params.registration.voxel_size))

    def step(self, f: int, scan: np.ndarray, image: Callable[[], np.ndarray],
             pose: np.ndarray | None = None, skewed: bool = False) -> LoopResult | None:
        """Frame ``f``'s scan (N x 3, sensor frame); ``image()`` gives its camera image when it becomes a
        keyframe. ``pose``: the sensor's pose from the host's own odometry, used instead of KISS-ICP's.
        ``skewed``: the scan is a raw revolution (decides deskewing where the parameters leave it open).
        Returns the keyframe's loop result, or None when the frame is no keyframe."""
        if self.odometry is None:
            self.odometry = self._odometry(skewed)
        t0 = time.perf_counter()
        own_odometry = pose is None
        if own_odometry:
            pose = self.odometry.step(scan)
        else:
            pose, scan = np.asarray(pose, dtype=np.float64), np.asarray(scan, dtype=np.float64)
        self._odometry_ms += (time.perf_counter() - t0) * 1000.0
        self.frames_processed += 1
        if not self.selector.accept(pose):
            return None
        if own_odometry:
            t0 = time.perf_counter()
            scan = self.odometry.deskewed_scan()
            self._odometry_ms += (time.perf_counter() - t0) * 1000.0
        k = self.graph.add_keyframe(pose)
        self.keyframe_frames.append(f)
        result = self.closer.add_keyframe(k, image(), pose, scan)
        t0 = time.perf_counter()
        if result.constraint is not None:
            self.graph.add_loop(result.constraint)
        graph_ms = (time.perf_counter() - t0) * 1000.0
        isam_s = self.graph.update(LOOP_EXTRA_ISAM_ITERATIONS if result.constraint is not None else 0)
        self.timings.append({"odometry": self._odometry_ms, **result.timings_ms, "graph": graph_ms,
                             "isam2": isam_s * 1000.0})
        self._odometry_ms = 0.0
        return result

    def camera_trajectory(self, values=None) -> np.ndarray:
        """The keyframes' camera poses (first camera's frame, KITTI convention) from ``values``
        (default: the current iSAM2 estimate)."""
        if not len(self.graph):
            return np.zeros((0, 4, 4))
        return _to_camera(self.graph.trajectory(self.graph.estimate() if values is None else values), self.T_cam_velo)


def _final_solve(graph: PoseGraph, batch: str):
    if batch == "none" or not len(graph):
        return graph.estimate()
    return graph.optimize_batch(batch)


def _backend_summary(graph: PoseGraph) -> dict:
    """How many loops the ``pcm`` back end kept (absent for the other batch solves)."""
    result = graph.last_backend
    if result is None:
        return {}
    return {"batch_loops_consistent": len(result.pcm_kept), "batch_loops_inliers": len(result.inliers),
            "batch_loops_unsupported": len(result.unsupported)}


def _to_camera(poses: np.ndarray, T_cam_velo: np.ndarray) -> np.ndarray:
    """LiDAR poses (first scan's frame) -> camera poses in the first camera's frame, like KITTI GT."""
    T_velo_cam = invert(T_cam_velo)
    return np.stack([T_cam_velo @ T @ T_velo_cam for T in poses])


def loop_errors(constraints: list[LoopConstraint], gt_camera: np.ndarray, T_cam_velo: np.ndarray) -> list[tuple[float, float]]:
    """(translation m, rotation deg) error of each metric constraint T_i_j against the ground truth
    (``gt_camera``: per-keyframe camera poses; constraints are in the LiDAR frame)."""
    out = []
    for c in constraints:
        if c.metric:
            truth = change_frame(relative(gt_camera[c.i], gt_camera[c.j]), T_cam_velo)
            out.append(pose_error(c.T_i_j, truth))
    return out


def _error_summary(errors: list[tuple[float, float]]) -> dict:
    e = np.array(errors, dtype=np.float64).reshape(-1, 2)
    return {f"{stat}_{unit}": round(float(fn(e[:, col])), 4)
            for col, unit in ((0, "m"), (1, "deg")) for stat, fn in (("median", np.median), ("max", np.max))}


def _timing_summary(timings: list[dict[str, float]]) -> dict:
    if not timings:
        return {}
    keys = timings[0].keys()
    return {k: {"mean_ms": round(float(np.mean([t[k] for t in timings])), 3),
                "median_ms": round(float(np.median([t[k] for t in timings])), 3),
                "max_ms": round(float(np.max([t[k] for t in timings])), 3)} for k in keys}


def _write(out: Path, seq: SensorSequence, state: SlamState, values, params: SlamParams, config: Config) -> SlamResult:
    out.mkdir(parents=True, exist_ok=True)
    graph = state.graph
    odometry = _to_camera(np.stack(graph.odometry), seq.T_cam_velo)
    optimized = _to_camera(graph.trajectory(values), seq.T_cam_velo)
    frames = state.keyframe_frames
    stamps = seq.times[frames] if seq.times is not None else np.asarray(frames, dtype=np.float64)
    gt = seq.gt_poses[frames] if seq.gt_poses is not None else None
    write_trajectories(out, odometry, optimized, stamps, gt)
    graph.write_g2o(out / "pose_graph.g2o", values)
    write_loops(out, frames, state.closer.constraints, state.closer.rejections)
    write_plot(out / "trajectory.png", odometry, optimized, gt, state.closer.constraints, f"{seq.name}: SLAM")
    summary = {
        "source": str(seq.root),
        "frames": state.frames_processed,
        "keyframes": len(graph),
        "loops_detected": len(state.closer.constraints) + len(state.closer.rejections) + state.closer.continuing,
        "loops_continuing": state.closer.continuing,  # along an accepted loop's revisit: not registered
        "loops_accepted": len(state.closer.constraints),
        "loops_rejected": len(state.closer.rejections),
        "rejection_reasons": sorted({r.reason.split(" (")[0] for r in state.closer.rejections}),
        "kernel": params.kernel,
        "batch": params.batch,
        "deskew": bool(params.deskew),
        **_backend_summary(graph),
        "per_keyframe": _timing_summary(state.timings),
    }
    if gt is not None:
        summary["ate_odometry_m"] = round(ate_rmse(odometry[:, :3, 3], gt[:, :3, 3]), 4)
        summary["ate_optimized_m"] = round(ate_rmse(optimized[:, :3, 3], gt[:, :3, 3]), 4)
        # beside the rigid ATE: with a uniform scale error taken out (loops cannot observe one)
        summary["ate_odometry_scale_corrected_m"] = round(ate_rmse(odometry[:, :3, 3], gt[:, :3, 3], True), 4)
        summary["ate_optimized_scale_corrected_m"] = round(ate_rmse(optimized[:, :3, 3], gt[:, :3, 3], True), 4)
        errors = loop_errors(state.closer.constraints, gt, seq.T_cam_velo)
        if errors:  # accepted constraints against the ground-truth relative poses
            summary["loop_error"] = _error_summary(errors)
            # the two trajectories between the keyframes of each accepted loop
            pairs = [(c.i, c.j) for c in state.closer.constraints]
            summary["loop_pairs_odometry_error"] = _error_summary(pair_errors(pairs, odometry, gt))
            summary["loop_pairs_optimized_error"] = _error_summary(pair_errors(pairs, optimized, gt))
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    atomic_write_text(out / "slam_config.json", json.dumps(asdict(params), indent=2) + "\n")
    write_config(config, out / "config.yaml")
    atomic_write_text(out / "timings.jsonl", "".join(json.dumps(t) + "\n" for t in state.timings))
    write_slam_page(out, seq.name, summary)
    return SlamResult(summary, frames, odometry, optimized, np.asarray(stamps, dtype=np.float64),
                      [(c.i, c.j) for c in state.closer.constraints])
