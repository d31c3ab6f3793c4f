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


SWEEP_PLOTS = {  # file stem -> (column of results.csv, axis label, what it shows, for the page)
    "recall_vs_locations": (
        "recall_at_100_precision", "recall at 100% precision",
        "Recall at 100% precision: the fraction of the ground truth's loop queries closed at the right place "
        "once the verification threshold t_inliers is raised until no accepted loop is false. Higher is better."),
    "fplc_vs_locations": (
        "fplc", "false location candidates (FPLC)",
        "False positive location candidates (FPLC): locations proposed for a frame that hold none of its true "
        "matches, summed over the run. Lower is better: the descriptor tells places apart."),
    "distinctiveness_vs_locations": (
        "distinctiveness", "distinctiveness (1 / FPLC)",
        "Distinctiveness, 1 / FPLC: higher is better; a run that proposed no false location has none (unbounded)."),
    "continuity_vs_locations": (
        "continuity_fraction_short", "fraction of locations under t_ci images",
        "Continuity: the fraction of locations with fewer than t_ci images, t_ci being the images a location "
        "should span (5 m at 10 m/s at the sequence's frame rate). Lower is better: the map is less fragmented."),
    "time_vs_locations": (
        "runtime_s", "run time (s)",
        "Run time of the whole sequence in seconds: describing, proposing, searching, verifying and mapping."),
}


def plot_sweep(rows: Sequence[dict], out: Path) -> list[Path]:
    """One figure per measure against the number of locations, one curve per descriptor (the study's figure);
    each point is labelled with its run's t_nn."""
    groups: dict[str, list[dict]] = defaultdict(list)
    for r in rows:
        groups[str(r["label"])].append(r)
    paths = []
    for stem, (column, label, _) in SWEEP_PLOTS.items():
        plt, fig, ax = _figure()
        for k, (name, items) in enumerate(sorted(groups.items())):
            pts = sorted((float(r["locations"]), float(r[column]), r.get("t_nn")) for r in items
                         if r.get(column) not in (None, "") and r.get("locations") not in (None, ""))
            if pts:
                x, y, _ = zip(*pts)
                line, = ax.plot(x, y, marker="o", label=name)
                labels: dict[tuple[float, float], list[str]] = defaultdict(list)  # runs at one point share a label
                for xi, yi, ti in pts:
                    if ti not in (None, ""):
                        labels[(xi, yi)].append(f"{float(ti):.3g}")
                for (xi, yi), texts in labels.items():
                    ax.annotate(", ".join(texts), (xi, yi), textcoords="offset points", xytext=(4, 4 - 9 * k),
                                fontsize=7, color=line.get_color())  # one descriptor's labels below another's
        ax.set_xlabel("number of locations")
        ax.set_ylabel(label)
        ax.set_title(f"{label[0].upper()}{label[1:]} against locations", fontsize=10)
        ax.grid(alpha=0.3)
        if groups:
            ax.legend(fontsize=8, title="descriptor (labels: t_nn)", title_fontsize=8)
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
    ax.set_title(title or "Precision-recall over t_inliers", fontsize=10)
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


PAGE_STYLE = (
    "body{font-family:sans-serif;margin:1.5em auto;max-width:80em;padding:0 1em;line-height:1.4;color:#222}"
    "h1{font-size:1.5em;margin-bottom:0.2em}h2{font-size:1.15em;margin-top:1.5em}"
    ".meta{color:#555;font-size:0.9em;overflow-wrap:anywhere}.intro{max-width:50em}"
    ".figures{display:flex;flex-wrap:wrap;gap:1em}"
    "figure{margin:0;flex:0 1 560px;max-width:100%}figure img{max-width:100%;height:auto;border:1px solid #eee}"
    "figcaption{font-size:0.85em;color:#444;margin-top:0.3em}"
    ".scroll{overflow-x:auto;max-width:100%;border:1px solid #ddd}"
    "table{border-collapse:collapse;font-size:0.8em}td,th{border:1px solid #ddd;padding:3px 6px;text-align:right}"
    "th{background:#f4f4f4;vertical-align:bottom;min-width:5em;max-width:10em;white-space:normal}"
    "td:first-child,th:first-child{text-align:left}td{white-space:nowrap}"
    "dl.facts{display:grid;grid-template-columns:max-content auto;gap:0.3em 1.2em;max-width:60em}"
    "dl.facts dt{font-weight:bold}dl.facts dd{margin:0}"
)


def write_page(out: Path, title: str, meta: Sequence[str] = (), intro: Sequence[str] = (),
               facts: Sequence[tuple[str, str]] = (), figures: Sequence[tuple[Path, str]] = (),
               table: Sequence[dict] = (), columns: Sequence[tuple[str, str, str]] = (),
               table_title: str = "", table_note: str = "") -> Path:
    """``out/index.html``: a title, what the page shows (``intro`` paragraphs), a list of numbers (``facts``:
    name, value), the PNGs with their captions (relative links) and a table that scrolls inside the page.

    ``columns`` are (key of a row, heading, explanation shown on hover); a row value that is a ``Link``
    becomes a link."""
    esc = html.escape
    parts = [f"<!doctype html><html lang='en'><head><meta charset='utf-8'>"
             f"<meta name='viewport' content='width=device-width, initial-scale=1'><title>{esc(title)}</title>",
             f"<style>{PAGE_STYLE}</style></head><body>", f"<h1>{esc(title)}</h1>"]
    parts += [f"<p class='meta'>{line}</p>" for line in meta]
    parts += [f"<p class='intro'>{esc(text)}</p>" for text in intro]
    if facts:
        parts.append("<h2>Numbers</h2><dl class='facts'>")
        parts += [f"<dt>{esc(name)}</dt><dd>{esc(value)}</dd>" for name, value in facts]
        parts.append("</dl>")
    if figures:
        parts.append("<h2>Plots</h2><div class='figures'>")
        for path, caption in figures:
            path = Path(path)
            rel = path.relative_to(out) if path.is_absolute() and path.is_relative_to(out) else Path(path.name)
            parts.append(f"<figure><img src='{esc(rel.as_posix())}' alt='{esc(caption)}'>"
                         f"<figcaption>{esc(caption)}</figcaption></figure>")
        parts.append("</div>")
    if table and columns:
        parts.append(f"<h2>{esc(table_title or 'Results')}</h2>")
        if table_note:
            parts.append(f"<p class='intro'>{esc(table_note)}</p>")
        parts.append("<div class='scroll'><table><thead><tr>" + "".join(
            f"<th title='{esc(tip)}'>{esc(heading)}</th>" for _, heading, tip in columns) + "</tr></thead><tbody>")
        for row in table:
            parts.append("<tr>" + "".join(f"<td>{_cell(row.get(key))}</td>" for key, _, _ in columns) + "</tr>")
        parts.append("</tbody></table></div>")
    parts.append("</body></html>\n")
    path = out / "index.html"
    atomic_write_text(path, "\n".join(parts))
    return path


class Link(str):
    """A table cell that links to ``href`` (relative to the page)."""

    def __new__(cls, text: str, href: str) -> "Link":
        link = super().__new__(cls, text)
        link.href = href
        return link


def _cell(value) -> str:
    if isinstance(value, Link):
        return f"<a href='{html.escape(value.href)}'>{html.escape(str(value))}</a>"
    return html.escape(_fmt(value))


def _fmt(value) -> str:
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.4g}"
    return "" if value is None else str(value)
