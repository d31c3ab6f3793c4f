"""How the full online pipeline scales with the map: the hierarchy against the flat baseline.

    .venv/bin/python benchmarks/scale.py --frames 1000 2000 5000 21815 --flat-frames 21815 \\
        --config large-scale --out benchmarks/results/scale.json
    .venv/bin/python benchmarks/scale.py --frames 1000 2000 5000 --sequence 21815 --flat-frames 0 \\
        --out benchmarks/results/scale_defaults.json

(the first: the ``large-scale`` preset, hierarchy and flat baseline over every frame; the second:
the default configuration, HTMap's settings, over the first 5,000 frames of the same drive).

One synthetic drive of ``--sequence`` frames (default: the largest ``--frames``; 640 x 480, seed ``--seed``, 10 Hz) is rendered
once into a raw frame cache (``--cache``, outside the repository; reused by later runs), then
``LoopDetector.process`` runs on it in a child process per mode, so each mode's peak RSS is its
own: the hierarchy (the default configuration with ``--descriptor``, ORB with 1000 keypoints) over
every frame, and the flat baseline (``detector.flat=True``: every past image in one index, the
same features and verification) over the first ``--flat-frames``. Reading a frame from the cache
(the "image decode") is outside the timed pipeline; everything ``process`` does is inside it.

The detector is online, so its first N frames of the long drive are what it reports for an
N-frame drive; the figures for each size in ``--frames`` are the first N frames of the run:
per-stage median / p95 / max over those frames, the median over the last 1,000 of them (the
cost at that map size), and recall / precision against the drive's ground truth (``SimSequence.ground_truth``,
its default criterion; a 10-image margin). Flat sizes beyond ``--flat-frames`` were not
measured; the JSON gives a linear extrapolation for them, labelled as such.

``--descriptor phog`` runs the same benchmark with PHOG; ``--config`` names a configuration file
or preset, ``--index`` picks the index plugin and ``--set`` overrides any configuration key, for
both modes (the flat baseline ignores the location settings). ``--reuse`` summarises the per-frame
records a mode left in the cache instead of running it again (``runs`` in the JSON says which),
``--plot-only`` redraws the PNG.
The hierarchy's map is checkpointed every ``--checkpoint-every`` frames (100) into a map folder
in the cache, timed apart from the frames, and at each size in ``--frames`` a new process loads it
(the map at that size is kept, hard-linked, for loading again: ``--load-worker MAP OUT``); the JSON
gives per size the checkpoint's median time and bytes, the folder's size and the load's time and
memory. RSS is recorded with its anonymous part (what is not file pages). ``--table`` also writes
the markdown tables of ``docs/scale.md``.
``--ahead`` describes each frame (global descriptor and local features) on a second thread while
the one before it is searched and verified, as ``loopclosure run --ahead`` does; a frame's time is
then what the pipeline costs per frame on two cores.
The load average before and after is recorded, and per-frame CPU time (``time.process_time``,
all threads) beside wall time: on a shared machine other work slows the wall clock.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from loopclosure.detector import STAGES
from loopclosure.runner import summary_stats

import machine  # benchmarks/machine.py, beside this script

ROOT = Path(__file__).resolve().parents[1]
WIDTH, HEIGHT = 640, 480
MARGIN = 10
WINDOW = 1000  # frames before a map size over which "the cost at that size" is taken


def _sequence(frames: int, seed: int):
    from loopclosure.sim.sequence import SimConfig, SimSequence

    return SimSequence(SimConfig(frames=frames, seed=seed, width=WIDTH, height=HEIGHT))


def cache_path(cache: Path, frames: int, seed: int) -> Path:
    return cache / f"sim-seed{seed}-{frames}-{WIDTH}x{HEIGHT}.u8"


def render_cache(path: Path, frames: int, seed: int) -> None:
    """Render every frame into ``path`` (raw uint8, frame after frame); resumes where it stopped."""
    done_file = path.with_suffix(".done")
    done = int(done_file.read_text()) if done_file.exists() else 0
    if done >= frames:
        return
    seq = _sequence(frames, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.perf_counter(), time.process_time()
    with open(path, "r+b" if path.exists() else "wb") as fh:
        fh.seek(done * WIDTH * HEIGHT)
        fh.truncate()
        for i in range(done, frames):
            gray = np.ascontiguousarray(seq[i].image, dtype=np.uint8)
            fh.write(gray.tobytes())
            if (i + 1) % 500 == 0 or i + 1 == frames:
                fh.flush()
                done_file.write_text(str(i + 1))
                print(f"rendered {i + 1}/{frames} ({time.perf_counter() - t0:.0f} s, "
                      f"{time.process_time() - c0:.0f} CPU s)", file=sys.stderr, flush=True)


def read_frame(fh, i: int) -> np.ndarray:
    fh.seek(i * WIDTH * HEIGHT)
    return np.frombuffer(fh.read(WIDTH * HEIGHT), dtype=np.uint8).reshape(HEIGHT, WIDTH)


def _rss_mb(field: str = "VmRSS") -> float:
    """Resident memory in MB: all of it (VmRSS), or its anonymous part (RssAnon: not file pages a map maps)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def load_worker(store: Path, out: Path) -> None:
    """(Child process) load a map folder as a new process would; write the seconds and memory it took."""
    from loopclosure.persistence import load_map

    base = _rss_mb()
    t0 = time.perf_counter()
    det, _ = load_map(store, fps=10.0)
    seconds = time.perf_counter() - t0
    out.write_text(json.dumps({"images": len(det), "load_s": round(seconds, 3), "rss_mb": round(_rss_mb(), 1),
                               "rss_anon_mb": round(_rss_mb("RssAnon"), 1), "rss_before_mb": round(base, 1)}))


def make_config(descriptor: str, index: str, flat: bool, overrides: list[str], config: str | None = None):
    from loopclosure.config import load_config

    return load_config(config, overrides=[f"descriptor.name={descriptor}", f"index.name={index}", f"flat={flat}",
                                  *overrides])


def run_mode(path: Path, frames: int, total: int, seed: int, flat: bool, descriptor: str, index: str,
             out: Path, overrides: list[str], config_file: str | None = None, checkpoint_every: int = 0,
             load_at: tuple[int, ...] = (), ahead: bool = False) -> None:
    """(Child process) run the detector over the cached frames; write per-frame records as .npz.

    With ``ahead`` each frame's global descriptor and local features are computed on a second
    thread while the frame before it is searched and verified (``LoopDetector.describe``): a
    frame's time is then from the end of the one before to its own end, the pipeline's cost per
    frame on two cores. ``loopclosure run --ahead`` splits the two describe stages between the
    threads by their measured times (``runner.AheadSplit``); with ORB and DIP-VAE it puts both on
    the second thread, as here, since searching and verifying take longer than both together.

    With ``checkpoint_every``, the map is checkpointed into a folder beside ``out`` every that many
    frames (and at each size in ``load_at``, where a new process then loads it); checkpoints are
    timed on their own, outside the per-frame times."""
    from concurrent.futures import ThreadPoolExecutor

    from loopclosure.detector import LoopDetector
    from loopclosure.mapstore import MapStore
    from loopclosure.persistence import save_map
    from loopclosure.types import Frame

    seq_fps = 10.0
    config = make_config(descriptor, index, flat, overrides, config_file)
    det = LoopDetector(config, fps=seq_fps)
    rec = {k: np.zeros(frames) for k in STAGES}
    rec.update(wall_ms=np.zeros(frames), cpu_ms=np.zeros(frames), images_searched=np.zeros(frames, np.int64),
               locations_searched=np.zeros(frames, np.int64), locations=np.zeros(frames, np.int64),
               candidate=np.full(frames, -1, np.int64), inliers=np.zeros(frames, np.int64),
               loop=np.full(frames, -1, np.int64))
    rss_at, rss_mb, anon_mb = [], [], []
    ckpt: dict[str, list] = {"at": [], "s": [], "bytes": [], "disk_bytes": [], "compacted": []}
    loads: list[dict] = []
    store = out.with_suffix(".lcmap")
    if checkpoint_every:
        shutil.rmtree(store, ignore_errors=True)
    base_rss = _rss_mb()
    load_start = os.getloadavg()
    pool = ThreadPoolExecutor(1, thread_name_prefix="describe") if ahead else None
    upcoming = None  # with ahead: the next frame and its description under way on the second thread
    t_start, c_start = time.perf_counter(), time.process_time()
    with open(path, "rb") as fh:
        for i in range(frames):
            if upcoming is None:
                frame = Frame(index=i, image=read_frame(fh, i), name=f"{i:06d}")
                upcoming = (frame, None if pool is None else pool.submit(det.describe, frame))
            frame, describing = upcoming
            following = Frame(index=i + 1, image=read_frame(fh, i + 1), name=f"{i + 1:06d}") \
                if pool is not None and i + 1 < frames else None
            sizes = [len(loc.images) for loc in det.map.locations]  # before this frame joins one
            t0, c0 = time.perf_counter(), time.process_time()
            described = None if describing is None else describing.result()
            upcoming = None if following is None else (following, pool.submit(det.describe, following))
            r = det.process(frame, described=described)
            rec["wall_ms"][i] = (time.perf_counter() - t0) * 1000.0
            rec["cpu_ms"][i] = (time.process_time() - c0) * 1000.0
            for k in STAGES:
                rec[k][i] = r.timings_ms.get(k, 0.0)
            rec["locations_searched"][i] = len(r.candidate_locations)
            rec["images_searched"][i] = sum(sizes[loc] for loc in r.candidate_locations)
            rec["locations"][i] = len(det.map)
            if r.candidate is not None:
                rec["candidate"][i], rec["inliers"][i] = r.candidate, r.candidate_inliers
            if r.loop is not None:
                rec["loop"][i] = r.loop.match
            if checkpoint_every and ((i + 1) % checkpoint_every == 0 or i + 1 in load_at):
                t0 = time.perf_counter()
                done = save_map(det, store)
                ckpt["at"].append(i + 1)
                ckpt["s"].append(time.perf_counter() - t0)
                ckpt["bytes"].append(done.bytes_written)
                ckpt["disk_bytes"].append(MapStore(store).disk_bytes())
                ckpt["compacted"].append(done.compacted)
                if i + 1 in load_at:
                    # the map as it is now, kept (hard links: chunks never change) to load again later
                    # on an idle machine: python benchmarks/scale.py --load-worker COPY REPORT
                    kept = out.with_suffix(f".{i + 1}.lcmap")
                    shutil.rmtree(kept, ignore_errors=True)
                    shutil.copytree(store, kept, copy_function=os.link)
                    report = out.with_suffix(f".load-{i + 1}.json")
                    subprocess.run([sys.executable, __file__, "--load-worker", str(kept), str(report)], check=True)
                    loads.append(json.loads(report.read_text()))
            if i % 250 == 0 or i + 1 == frames:
                rss_at.append(i + 1)
                rss_mb.append(_rss_mb())
                anon_mb.append(_rss_mb("RssAnon"))
            if (i + 1) % 1000 == 0:
                print(f"{'flat' if flat else 'hierarchy'} {i + 1}/{frames} "
                      f"median {np.median(rec['wall_ms'][max(0, i - 999):i + 1]):.1f} ms, "
                      f"{len(det.map)} locations, RSS {_rss_mb():.0f} MB", file=sys.stderr, flush=True)
    if pool is not None:
        pool.shutdown()
    np.savez(out, rss_at=np.array(rss_at), rss_mb=np.array(rss_mb), rss_anon_mb=np.array(anon_mb), base_rss_mb=base_rss,
             **{f"checkpoint_{k}": np.array(v) for k, v in ckpt.items()}, loads=json.dumps(loads),
             peak_rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
             total_wall_s=time.perf_counter() - t_start, total_cpu_s=time.process_time() - c_start,
             load_average=np.array([load_start, os.getloadavg()]), **rec)


def _accuracy(rec, gt, n: int) -> dict:
    from loopclosure.evaluation.metrics import evaluate_loops, pr_curve

    sub = gt.subsample(range(n))
    loops = [[int(j)] if j >= 0 else [] for j in rec["loop"][:n]]
    counts = evaluate_loops(loops, sub, margin=MARGIN).as_dict()
    cand = [int(c) if c >= 0 else None for c in rec["candidate"][:n]]
    best, t = pr_curve(cand, rec["inliers"][:n], sub, margin=MARGIN).recall_at_full_precision()
    return {**counts, "recall_at_100_precision": best, "t_inliers_at_100_precision": t,
            "ground_truth_queries": int(counts["tp"] + counts["fn"])}


def _checkpoints(rec, n: int) -> dict:
    """Checkpoint cost at map size ``n``: the checkpoints of the last 1,000 frames before it (those
    that also compacted, apart), the folder's size and bytes per image there, and a load's cost."""
    at = rec.get("checkpoint_at")
    if at is None or not len(at):
        return {}
    window = (at > n - WINDOW) & (at <= n)
    plain, merged = window & ~rec["checkpoint_compacted"], window & rec["checkpoint_compacted"]
    out = {"checkpoint": {
        "every_frames": int(np.diff(at[:2])[0]) if len(at) > 1 else int(at[0]),
        "median_s": round(float(np.median(rec["checkpoint_s"][plain])), 4) if plain.any() else None,
        "median_bytes": int(np.median(rec["checkpoint_bytes"][plain])) if plain.any() else None,
        "with_compaction_max_s": round(float(rec["checkpoint_s"][merged].max()), 3) if merged.any() else None,
        "compactions_in_window": int(merged.sum()),
    }}
    exact = np.flatnonzero(at == n)
    if exact.size:
        disk = int(rec["checkpoint_disk_bytes"][exact[0]])
        out["map_on_disk"] = {"bytes": disk, "mb": round(disk / 1e6, 1), "bytes_per_image": round(disk / n)}
    loads = [x for x in json.loads(str(rec["loads"])) if x["images"] == n] if "loads" in rec else []
    if loads:
        out["load"] = loads[0]
    return out


def summarise(rec, n: int, gt) -> dict:
    wall = rec["wall_ms"][:n]
    window = slice(max(0, n - WINDOW), n)
    return {
        "frames": n,
        "measured": True,
        "per_frame_ms": summary_stats(wall),
        "per_frame_cpu_ms": summary_stats(rec["cpu_ms"][:n]),
        "median_ms_last_1000_frames": round(float(np.median(rec["wall_ms"][window])), 3),
        "median_cpu_ms_last_1000_frames": round(float(np.median(rec["cpu_ms"][window])), 3),
        "stages_ms": {k: summary_stats(rec[k][:n]) for k in STAGES},
        "stages_median_ms_last_1000_frames": {k: round(float(np.median(rec[k][window])), 3) for k in STAGES},
        "total_s": round(float(wall.sum()) / 1000.0, 2),
        "total_cpu_s": round(float(rec["cpu_ms"][:n].sum()) / 1000.0, 2),
        "images_searched_per_frame": summary_stats(rec["images_searched"][:n].astype(float)),
        "locations_searched_per_frame": summary_stats(rec["locations_searched"][:n].astype(float)),
        "locations": int(rec["locations"][n - 1]),
        "rss_mb_at_size": float(np.interp(n, rec["rss_at"], rec["rss_mb"])),
        **({"rss_anon_mb_at_size": float(np.interp(n, rec["rss_at"], rec["rss_anon_mb"]))} if "rss_anon_mb" in rec else {}),
        **_checkpoints(rec, n),
        **_accuracy(rec, gt, n),
    }


def plot(results: dict, recs: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(17, 4.5))
    for (mode, rec), colour in zip(recs.items(), ("tab:blue", "tab:orange")):
        wall = rec["wall_ms"]
        x = np.arange(1, wall.size + 1)
        w = 200
        ax1.plot(x, wall, ",", color=colour, alpha=0.15, zorder=1)
        if wall.size >= w:
            ends = np.arange(w, wall.size + 1, w // 4)
            for key, style, what in (("wall_ms", "-", "wall"), ("cpu_ms", ":", "CPU")):
                med = [np.median(rec[key][e - w:e]) for e in ends]
                ax1.plot(ends, med, style, color="navy" if mode == "hierarchy" else "darkred", lw=1.2, zorder=3,
                         label=f"{mode}: median {what} ms of {w} frames")
        ax2.plot(rec["rss_at"], rec["rss_mb"], color=colour, label=f"{mode}: RSS")
        if "rss_anon_mb" in rec:
            ax2.plot(rec["rss_at"], rec["rss_anon_mb"], ":", color=colour, label=f"{mode}: anonymous (not file pages)")
        at = rec.get("checkpoint_at")
        if at is not None and len(at):
            merged = rec["checkpoint_compacted"].astype(bool)
            ax3.plot(at[~merged], rec["checkpoint_s"][~merged] * 1000, ".", ms=3, color=colour,
                     label=f"{mode}: checkpoint of {int(at[1] - at[0]) if len(at) > 1 else int(at[0])} frames")
            ax3.plot(at[merged], rec["checkpoint_s"][merged] * 1000, "x", color="tab:red", label="checkpoint + compaction")
            twin = ax3.twinx()
            twin.plot(at, rec["checkpoint_disk_bytes"] / 1e9, color="gray", lw=1)
            twin.set_ylabel("map folder on disk (GB, grey)")
            loads = json.loads(str(rec["loads"]))
            if loads:
                twin.text(0.98, 0.45, "load by a new process:\n" + "\n".join(
                    f"{x['images']:,} images: {x['load_s']:.1f} s" for x in loads), transform=twin.transAxes,
                    ha="right", va="bottom", fontsize=7, zorder=5,
                    bbox={"facecolor": "white", "edgecolor": "lightgray", "alpha": 0.9})
    ax1.axhline(25, color="gray", ls="--", lw=0.8, label="25 ms target (median at 21,815)")
    ax1.set_xlabel("map size (images)")
    ax1.set_ylabel("per-frame time (ms, wall)")
    ax1.set_yscale("log")
    ax1.legend(fontsize=8)
    ax2.axhline(2048, color="gray", ls="--", lw=0.8, label="2 GiB target (50,000)")
    ax2.axhline(1024, color="gray", ls=":", lw=0.8, label="1 GiB target (21,815)")
    ax2.set_xlabel("map size (images)")
    ax2.set_ylabel("RSS (MB)")
    ax2.legend(fontsize=8)
    ax3.set_xlabel("map size (images)")
    ax3.set_ylabel("checkpoint time (ms)")
    ax3.set_yscale("log")
    ax3.legend(fontsize=8, loc="upper left")
    fig.suptitle(f"loopclosure scale: {results['descriptor']} + ORB 1000, synthetic 640x480, "
                 f"{results['machine']['cpus']} CPUs")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def table(results: dict) -> str:
    """The markdown tables of a result: time, memory and recall per size and mode; the map store per size."""
    def num(v, digits=1):
        return "" if v is None else f"{v:,.{digits}f}"

    rows = ["| mode | frames | median ms (CPU) | p95 ms | median ms of the last 1,000 frames (CPU) | images searched "
            "(median) | locations | RSS MB (anonymous) | recall | precision |", "|" + "---|" * 10]
    for mode in ("hierarchy", "flat"):
        for n, r in results.get(mode, {}).items():
            if not isinstance(r, dict):
                continue
            anon = r.get("rss_anon_mb_at_size")
            rows.append(
                f"| {mode} | {int(n):,} | {num(r['per_frame_ms']['median'])} ({num(r['per_frame_cpu_ms']['median'])}) "
                f"| {num(r['per_frame_ms']['p95'])} | {num(r['median_ms_last_1000_frames'])} "
                f"({num(r['median_cpu_ms_last_1000_frames'])}) | {num(r['images_searched_per_frame']['median'], 0)} "
                f"| {r['locations']:,} | {num(r['rss_mb_at_size'], 0)}{f' ({num(anon, 0)})' if anon else ''} "
                f"| {num(r['recall'], 3)} | {num(r['precision'], 3)} |")
    store = ["| map size (images) | checkpoint of 100 frames, median ms | MB written | with a compaction, max ms "
             "| map folder MB | bytes per image | load s (RSS MB) |", "|" + "---|" * 7]
    for n, r in results.get("hierarchy", {}).items():
        if isinstance(r, dict) and "checkpoint" in r:
            c, disk, load = r["checkpoint"], r.get("map_on_disk", {}), r.get("load", {})
            store.append(
                f"| {int(n):,} | {num((c['median_s'] or 0) * 1000)} | {num((c['median_bytes'] or 0) / 1e6)} "
                f"| {num((c['with_compaction_max_s'] or 0) * 1000, 0) if c['with_compaction_max_s'] else ''} "
                f"| {num(disk.get('mb'))} | {disk.get('bytes_per_image', 0):,} "
                f"| {num(load.get('load_s'), 2)} ({num(load.get('rss_mb'), 0)}) |")
    return "\n".join(rows) + "\n\n" + "\n".join(store) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[1000, 2000, 5000, 21815])
    ap.add_argument("--flat-frames", type=int, default=3000, help="frames the flat baseline runs (0: none)")
    ap.add_argument("--sequence", type=int, default=None,
                    help="frames of the drive (default: the largest --frames); the hierarchy runs max(--frames)")
    ap.add_argument("--reuse", action="store_true", help="reuse a mode's per-frame records left in --cache")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--descriptor", default="dipvae-r64")
    ap.add_argument("--index", default=None, help="index plugin (default: the configuration's)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="configuration override for both modes, e.g. index.options.nprobe=8")
    ap.add_argument("--config", default=None, help="configuration file or shipped preset for both modes")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "loopclosure-scale-cache")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "scale.json")
    ap.add_argument("--render-only", action="store_true")
    ap.add_argument("--plot-only", action="store_true", help="redraw the PNG from --out and the cached records")
    ap.add_argument("--table", type=Path, default=None, help="also write the results as markdown tables here")
    ap.add_argument("--ahead", action="store_true",
                    help="describe each frame on a second thread while the one before it is processed")
    ap.add_argument("--checkpoint-every", type=int, default=100,
                    help="the hierarchy's map is checkpointed every N frames (0: never), and loaded at each --frames size")
    ap.add_argument("--worker", nargs=4, metavar=("MODE", "FRAMES", "TOTAL", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--load-at", type=int, nargs="*", default=[], help=argparse.SUPPRESS)
    ap.add_argument("--load-worker", nargs=2, metavar=("STORE", "OUT"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.load_worker:
        load_worker(Path(args.load_worker[0]), Path(args.load_worker[1]))
        return 0
    from loopclosure import hamming, locations
    from loopclosure.config import Config

    index = args.index or Config().index.name
    total = args.sequence or max(args.frames)
    path = cache_path(args.cache, total, args.seed)
    if args.worker:
        mode, n, tot, out = args.worker
        run_mode(cache_path(args.cache, int(tot), args.seed), int(n), int(tot), args.seed, mode == "flat",
                 args.descriptor, index, Path(out), args.overrides, args.config,
                 0 if mode == "flat" else args.checkpoint_every, tuple(args.load_at), args.ahead)
        return 0

    load_before = os.getloadavg()
    render_cache(path, total, args.seed)
    if args.render_only:
        return 0
    seq = _sequence(total, args.seed)
    gt = seq.ground_truth()
    flat_frames = min(args.flat_frames, total)
    modes = {"hierarchy": min(max(args.frames), total), **({"flat": flat_frames} if flat_frames else {})}
    recs, runs = {}, {}
    tag = (f"-{Path(args.config).stem}" if args.config else "") + "".join(f"-{o}" for o in args.overrides) \
        + ("-ahead" if args.ahead else "")
    tag = tag.replace("/", "_")
    if args.plot_only:
        recs = {mode: dict(np.load(args.cache / f"{mode}-seed{args.seed}-{args.descriptor}-{index}{tag}-{n}-of-{total}.npz"))
                for mode, n in modes.items()}
        results = json.loads(args.out.read_text())
        if args.table:
            args.table.write_text(table(results))
        plot(results, recs, args.out.with_suffix(".png"))
        return 0
    for mode, n in modes.items():
        out = args.cache / f"{mode}-seed{args.seed}-{args.descriptor}-{index}{tag}-{n}-of-{total}.npz"
        cmd = [sys.executable, __file__, "--worker", mode, str(n), str(total), str(out), "--seed", str(args.seed),
               "--descriptor", args.descriptor, "--index", index, "--cache", str(args.cache),
               *(f"--set={o}" for o in args.overrides), *(["--config", args.config] if args.config else []),
               "--checkpoint-every", str(args.checkpoint_every), *(["--ahead"] if args.ahead else []),
               "--load-at", *map(str, args.frames)]
        reused = args.reuse and out.exists()
        if not reused:
            subprocess.run(cmd, check=True)
        recs[mode] = dict(np.load(out))
        runs[mode] = {"frames": n, "wall_s": round(float(recs[mode]["total_wall_s"]), 1),
                      "cpu_s": round(float(recs[mode]["total_cpu_s"]), 1),
                      "records": "reused from an earlier invocation of this command" if reused else "this invocation",
                      "peak_rss_mb": round(float(recs[mode]["peak_rss_mb"]), 1),
                      **({"load_average_start_end": np.round(recs[mode]["load_average"], 2).tolist()}
                         if "load_average" in recs[mode] else {}),
                      "rss_before_detector_mb": round(float(recs[mode]["base_rss_mb"]), 1)}
    load_after = os.getloadavg()

    results: dict = {
        "command": "python benchmarks/scale.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "sequence": {"source": "loopclosure.sim", "seed": args.seed, "frames": total, "size": f"{WIDTH}x{HEIGHT}",
                     "fps": seq.fps, "ground_truth": gt.source,
                     "ground_truth_queries": int(gt.queries_with_loops()), "margin": MARGIN},
        "descriptor": args.descriptor, "features": "orb (1000 keypoints)", "index": index,
        "config": json.loads(make_config(args.descriptor, index, False, args.overrides, args.config).model_dump_json()),
        "timing": ("each frame described on a second thread while the one before it is processed (--ahead); "
                   "a frame's wall ms from the end of the one before to its own, CPU ms of both threads"
                   if args.ahead else "LoopDetector.process per frame (reading the cached frame excluded); wall ms, "
                   "and CPU ms of all threads") + "; 'median_ms_last_1000_frames' is the cost at that map size",
        "machine": {"cpus": os.cpu_count(), "cpu": machine.cpu(), "platform": platform.platform(),
                    "processor": platform.machine(),
                    "python": platform.python_version(), "load_average_before": [round(x, 2) for x in load_before],
                    "load_average_after": [round(x, 2) for x in load_after],
                    "load_average_note": "of this invocation; each mode's own measurement is runs.MODE.load_average_start_end",
                    # the compiled Hamming searches, or faiss's and numpy's (the same results, slower)
                    "compiled_hamming": hamming.compiled(),
                    # the compiled nearest-image distances: none, one pass, or bounded by half-precision rows first
                    "compiled_nearest": locations.compiled_nearest()},
        "runs": runs,
        "hierarchy": {}, "flat": {},
    }
    for mode, rec in recs.items():
        n_run = rec["wall_ms"].size
        for n in sorted(set(args.frames)):
            if n <= n_run:
                results[mode][str(n)] = summarise(rec, n, gt)
        results[mode]["peak_rss_mb"] = runs[mode]["peak_rss_mb"]
    if "flat" in recs:
        flat = recs["flat"]["wall_ms"]
        n_flat = flat.size
        # the flat search grows linearly with the map: fit medians of 100-frame bins of the second half
        # (medians: other work on the machine makes single frames noisy), extrapolate linearly
        bins = np.arange(n_flat // 2, n_flat - 99, 100)
        slope, intercept = np.polyfit(bins + 50, [np.median(flat[b:b + 100]) for b in bins], 1)
        flat_cpu = recs["flat"]["cpu_ms"]
        cpu_slope, cpu_intercept = np.polyfit(bins + 50, [np.median(flat_cpu[b:b + 100]) for b in bins], 1)
        extra = {}
        for n in sorted(set(args.frames)):
            if n > n_flat:
                extra[str(n)] = {"frames": n, "measured": False,
                                 "extrapolated_per_frame_ms_at_size": round(float(slope * n + intercept), 1),
                                 "extrapolated_per_frame_cpu_ms_at_size": round(float(cpu_slope * n + cpu_intercept), 1),
                                 "extrapolated_median_ms_over_sequence": round(float(slope * n / 2 + intercept), 1)}
        results["flat_extrapolated"] = {
            "method": f"linear fit of 100-frame median wall ms against map size over frames {n_flat // 2}-{n_flat}; "
                      "NOT measured", "slope_ms_per_image": round(float(slope), 4),
            "slope_cpu_ms_per_image": round(float(cpu_slope), 4), **extra}
        speedup = {}
        h = recs["hierarchy"]["wall_ms"]
        for n in sorted(set(args.frames)):
            if n <= n_flat:
                w = slice(max(0, n - WINDOW), n)
                fc, hc = recs["flat"]["cpu_ms"], recs["hierarchy"]["cpu_ms"]
                speedup[str(n)] = {"measured": True,
                                   "median_over_sequence": round(float(np.median(flat[:n]) / np.median(h[:n])), 2),
                                   "median_last_1000_frames": round(float(np.median(flat[w]) / np.median(h[w])), 2),
                                   "median_cpu_last_1000_frames": round(float(np.median(fc[w]) / np.median(hc[w])), 2)}
            elif n <= h.size:
                w = slice(max(0, n - WINDOW), n)
                hc = recs["hierarchy"]["cpu_ms"]
                speedup[str(n)] = {"measured": False, "note": "flat side extrapolated",
                                   "median_last_1000_frames": round(float((slope * n + intercept) / np.median(h[w])), 1),
                                   "median_cpu_last_1000_frames":
                                       round(float((cpu_slope * n + cpu_intercept) / np.median(hc[w])), 1)}
        results["speedup_flat_over_hierarchy"] = speedup
    sizes = [n for n in (2000, max(args.frames)) if str(n) in results["hierarchy"]]
    if len(sizes) == 2:
        key = f"{sizes[1]}_over_{sizes[0]}"
        results["growth_median_last_1000_frames"] = {}
        for what in ("ms", "cpu_ms"):
            a, b = (results["hierarchy"][str(n)][f"median_{what}_last_1000_frames"] for n in sizes)
            results["growth_median_last_1000_frames"][f"{key}_{'wall' if what == 'ms' else 'cpu'}"] = round(b / a, 3)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(results, indent=2) + "\n")
    plot(results, recs, args.out.with_suffix(".png"))
    if args.table:
        args.table.write_text(table(results))
    print(json.dumps({m: {n: {"median": r["per_frame_ms"]["median"], "p95": r["per_frame_ms"]["p95"],
                              "recall": r["recall"], "precision": r["precision"]}
                          for n, r in results[m].items() if isinstance(r, dict)} for m in ("hierarchy", "flat")},
                     indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
