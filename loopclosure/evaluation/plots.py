"""PNG plots of the evaluation and an HTML page that shows them (matplotlib, no display needed)."""

from __future__ import annotations

import html
from collections import defaultdict
from pathlib import Path
from typing import Sequence

import numpy as np

from ..io import atomic_write_bytes, atomic_write_text

DPI = 90  # small files: the README embeds some of them


def _figure(figsize=(6.0, 4.0)):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=figsize)
    return plt, fig, ax


def _save(plt, fig, path: Path) -> Path:
    import io

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png", dpi=DPI)
    plt.close(fig)
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)


SWEEP_PLOTS = {  # file stem -> (column of results.csv, axis label)
    "recall_vs_locations": ("recall_at_100_precision", "recall at 100% precision"),
    "time_vs_locations": ("runtime_s", "total time (s)"),
    "fplc_vs_locations": ("fplc", "false positive location candidates"),
    "continuity_vs_locations": ("continuity_fraction_short", "fraction of locations with < t_ci images"),
    "distinctiveness_vs_locations": ("distinctiveness", "distinctiveness (1 / FPLC)"),
}


def plot_sweep(rows: Sequence[dict], out: Path, title: str = "") -> list[Path]:
    """One figure per measure against the number of locations, one curve per descriptor (the study's figure)."""
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        groups[str(r["label"])].append(r)
    paths = []
    for stem, (column, label) in SWEEP_PLOTS.items():
        plt, fig, ax = _figure()
        for name, items in sorted(groups.items()):
            pts = sorted((float(r["locations"]), float(r[column])) for r in items
                         if r.get(column) not in (None, "") and r.get("locations") not in (None, ""))
            if pts:
                x, y = zip(*pts)
                ax.plot(x, y, marker="o", label=name)
        ax.set_xlabel("number of locations")
        ax.set_ylabel(label)
        ax.set_title(title)
        ax.grid(alpha=0.3)
        if groups:
            ax.legend(fontsize=8)
        paths.append(_save(plt, fig, out / f"{stem}.png"))
    return paths


def plot_pr_curves(curves: dict[str, list[dict]], path: Path, title: str = "") -> Path:
    """Precision-recall curves (one per label) from ``PRCurve.rows()``."""
    plt, fig, ax = _figure()
    for name, rows in sorted(curves.items()):
        pts = [(r["recall"], r["precision"]) for r in rows if r["precision"] is not None]
        if pts:
            x, y = zip(*pts)
            ax.plot(x, y, marker=".", label=name)
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.05)
    ax.set_title(title or "precision-recall over t_inliers")
    ax.grid(alpha=0.3)
    if curves:
        ax.legend(fontsize=8)
    return _save(plt, fig, path)


def plot_images_per_location(ks: np.ndarray, fraction: np.ndarray, t_ci: int, path: Path) -> Path:
    plt, fig, ax = _figure()
    ax.step(ks, fraction, where="post")
    ax.axvline(t_ci, color="grey", linestyle="--", label=f"t_ci = {t_ci}")
    ax.set_xlabel("images per location")
    ax.set_ylabel("fraction of locations (cumulative)")
    ax.set_ylim(0, 1.02)
    ax.grid(alpha=0.3)
    ax.legend()
    return _save(plt, fig, path)


def plot_distance_matrix(matrix: np.ndarray, path: Path, title: str = "") -> Path:
    plt, fig, ax = _figure((5.0, 4.5))
    im = ax.imshow(matrix, cmap="viridis", interpolation="nearest")
    fig.colorbar(im, ax=ax, label="descriptor distance")
    ax.set_xlabel("image")
    ax.set_ylabel("image")
    ax.set_title(title or "distances between image descriptors")
    return _save(plt, fig, path)


def plot_tsne(embedding: dict, path: Path, title: str = "") -> Path:
    plt, fig, ax = _figure((5.5, 5.0))
    ax.scatter(embedding["images"][:, 0], embedding["images"][:, 1], c=embedding["image_location"],
               cmap="tab20", s=8, alpha=0.7, label="images")
    if len(embedding["locations"]):
        ax.scatter(embedding["locations"][:, 0], embedding["locations"][:, 1], c="black", marker="x", s=30,
                   label="locations")
    ax.set_title(title or "t-SNE of image and location descriptors")
    ax.legend(fontsize=8)
    ax.set_xticks([])
    ax.set_yticks([])
    return _save(plt, fig, path)


def write_html(out: Path, title: str, images: Sequence[Path], table: Sequence[dict] = (),
               columns: Sequence[str] = ()) -> Path:
    """An index.html that shows the PNGs (relative links) and, optionally, a results table."""
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
             "<style>body{font-family:sans-serif;margin:2em}img{max-width:48%;margin:0.5%}"
             "table{border-collapse:collapse;font-size:12px}td,th{border:1px solid #ccc;padding:2px 6px}</style>",
             f"</head><body><h1>{html.escape(title)}</h1>"]
    for p in images:
        rel = Path(p).relative_to(out) if Path(p).is_absolute() and Path(p).is_relative_to(out) else Path(p).name
        parts.append(f"<img src='{html.escape(str(rel))}' alt='{html.escape(Path(p).stem)}'>")
    if table and columns:
        parts.append("<h2>results</h2><table><tr>" + "".join(f"<th>{html.escape(c)}</th>" for c in columns) + "</tr>")
        for row in table:
            parts.append("<tr>" + "".join(f"<td>{html.escape(_fmt(row.get(c)))}</td>" for c in columns) + "</tr>")
        parts.append("</table>")
    parts.append("</body></html>\n")
    path = out / "index.html"
    atomic_write_text(path, "\n".join(parts))
    return path


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)
