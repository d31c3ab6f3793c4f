"""The sweep's index.html and the analysis page explain themselves and render in a real browser.

Each page has a title instead of a path over every plot, says in a few sentences what it shows, captions
every plot, labels the sweep's points with their t_nn, says that the PR plot shows each descriptor's best
run, and has a table with readable headings that scrolls inside the page; the analysis page shows its
numbers. The browser test opens both pages in headless Debian chromium and checks that every image loads
and that nothing is wider than the window.
"""

from __future__ import annotations

import html
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest

from conftest import write_revisit

PLACES = 6
T_NN = [0.2, 0.5]


@pytest.fixture(scope="module")
def pages(tmp_path_factory) -> dict:
    """A two-point sweep of the revisit and the analysis of its first run."""
    from loopclosure.evaluation.analysis import ContinuitySettings
    from loopclosure.evaluation.grid import expand_grid
    from loopclosure.evaluation.report import analyze_run
    from loopclosure.evaluation.sweep import run_points, write_report

    root = tmp_path_factory.mktemp("pages")
    images, gt = write_revisit(root, PLACES, (180, 240))
    base = {"detector": {"t_inliers": 20, "recent_window": 4}, "features": {"name": "orb", "options": {"n_keypoints": 300}}}
    sweep = root / "sweep"
    rows = run_points(expand_grid(["phog"], {"t_nn": T_NN}), str(images), str(gt), sweep, jobs=1, margin=0,
                      base_config=base).rows
    write_report(rows, sweep, str(images), str(gt), 0)
    run_dir = Path(rows[0]["run_dir"])
    report = analyze_run(run_dir, str(gt), None, ContinuitySettings(), max_images=50)
    (run_dir / "analysis.json").write_text(json.dumps(report))
    return {"sweep": sweep / "index.html", "analysis": run_dir / "analysis" / "index.html", "rows": rows,
            "report": report, "images": images}


class Page(HTMLParser):
    """The parts of a page the tests look at: title, paragraphs, images, figure captions, table headings."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.h1, self.paragraphs, self.captions, self.headings, self.images = "", [], [], [], []
        self.facts: dict[str, str] = {}
        self._in, self._text, self._dt = None, "", None
        self.scroll_tables = 0
        self._divs: list[str] = []
        self.feed(text)

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        if tag == "div":
            self._divs.append(attrs.get("class") or "")
        if tag == "table" and "scroll" in self._divs:
            self.scroll_tables += 1
        if tag == "img":
            self.images.append(attrs["src"])
        if tag in ("h1", "p", "figcaption", "th", "dt", "dd"):
            self._in, self._text = tag, ""

    def handle_endtag(self, tag):
        if tag == "div" and self._divs:
            self._divs.pop()
        if tag != self._in:
            return
        text = " ".join(self._text.split())
        if tag == "h1":
            self.h1 = text
        elif tag == "p":
            self.paragraphs.append(text)
        elif tag == "figcaption":
            self.captions.append(text)
        elif tag == "th":
            self.headings.append(text)
        elif tag == "dt":
            self._dt = text
        elif tag == "dd":
            self.facts[self._dt] = text
        self._in = None

    def handle_data(self, data):
        if self._in:
            self._text += data


def sentences(paragraphs: list[str]) -> int:
    return sum(len(re.findall(r"[.!?](\s|$)", p)) for p in paragraphs)


def test_the_sweep_page_explains_itself(pages):
    page = Page(pages["sweep"].read_text())
    images = str(pages["images"])
    assert page.h1 == f"Descriptor sweep: phog on {pages['images'].parent.name}/images"
    intro = [p for p in page.paragraphs if "t_nn" in p and "location" in p]
    assert intro and 2 <= sentences(intro[:1]) <= 4  # two to four sentences for a newcomer
    assert sum(images in p for p in page.paragraphs) == 1  # the source named once, not over every plot
    assert len(page.images) == 6 and len(page.captions) == 6 and all(len(c) > 40 for c in page.captions)
    pr = page.captions[page.images.index("pr_curves.png")]
    assert "best run" in pr and "every run's curve" in pr.lower()
    for heading in ("descriptor", "t_nn (descriptor distance)", "recall at 100% precision", "run time (s)",
                    "time per frame (ms)", "false location candidates (FPLC)", "run folder"):
        assert heading in page.headings, heading
    assert not [h for h in page.headings if re.fullmatch(r"[a-z]+(_[a-z0-9]+)+", h)]  # no raw column names
    assert page.scroll_tables == 1  # the table scrolls inside its container
    for row in pages["rows"]:  # every run links to its folder
        assert f"href='{Path(row['run_dir']).name}/summary.json'" in pages["sweep"].read_text()


def test_the_sweep_plots_label_their_points_with_t_nn(pages, monkeypatch, tmp_path):
    from loopclosure.evaluation import plots

    seen = {}
    save = plots._save

    def record(plt, fig, path):
        ax = fig.axes[0]
        seen[Path(path).stem] = {"title": ax.get_title(), "labels": [t.get_text() for t in ax.texts],
                                 "legend": [t.get_text() for t in ax.get_legend().get_texts()]}
        return save(plt, fig, path)

    monkeypatch.setattr(plots, "_save", record)
    rows = [dict(r) for r in pages["rows"]]
    rows[1]["locations"] = rows[0]["locations"] + 3  # two points apart (the revisit may give both one count)
    plots.plot_sweep(rows, tmp_path)
    for stem, figure in seen.items():
        assert str(pages["images"]) not in figure["title"] and "against locations" in figure["title"], stem
        assert sorted(figure["labels"]) == sorted(f"{t:.3g}" for t in T_NN), stem
        assert figure["legend"] == ["phog"], stem


def test_the_analysis_page_shows_its_numbers(pages):
    page = Page(pages["analysis"].read_text())
    report = pages["report"]
    c = report["continuity"]
    assert page.h1.startswith("Analysis of the run ") and page.h1.endswith(": phog")
    assert 2 <= sentences([p for p in page.paragraphs if "Continuity" in p]) <= 4
    assert page.facts["locations"] == str(c["locations"])
    assert page.facts["continuity: locations under t_ci images"].startswith(
        f"{c['short_locations']} of {c['locations']} ({c['continuity_fraction_short']:.1%})")
    assert page.facts["false location candidates (FPLC)"].startswith(f"{report['fplc']} over the run")
    d = report["distinctiveness"]
    assert page.facts["distinctiveness (1 / FPLC)"].startswith("none" if d is None else f"{d:.4g}")
    assert "10 frames/s (assumed" in page.facts["t_ci"]  # the folder gives no frame rate: said so
    assert sorted(page.images) == ["distance_matrix.png", "images_per_location.png", "tsne.png"]
    assert len(page.captions) == 3


CHECK = """<script>
window.addEventListener("load", () => {
  const out = document.createElement("pre");
  out.id = "page-check";
  out.textContent = JSON.stringify({
    images: [...document.images].map(i => ({src: i.getAttribute("src"), width: i.naturalWidth, done: i.complete})),
    page_width: document.documentElement.scrollWidth, window_width: window.innerWidth,
    tables: [...document.querySelectorAll(".scroll")].map(d => ({scroll: d.scrollWidth, shown: d.clientWidth})),
    h1: document.querySelector("h1").textContent});
  document.body.appendChild(out);
});
</script>"""


def render(page: Path, width: int, tmp_path: Path) -> dict:
    """What headless chromium saw of ``page`` in a ``width``-pixel window (a copy with a script that records it)."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium is not installed (Debian: apt-get install chromium; .ci/run installs it)")
    probe = page.with_name("page-check.html")
    probe.write_text(page.read_text().replace("</body>", CHECK + "</body>"))
    profile = tmp_path / f"profile-{page.parent.name}-{width}"
    try:
        proc = subprocess.run([chromium, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                               "--disable-component-update", "--disable-sync", "--no-first-run",
                               f"--user-data-dir={profile}", f"--window-size={width},900", "--virtual-time-budget=5000",
                               "--dump-dom", probe.as_uri()], capture_output=True, text=True, timeout=120)
    finally:
        probe.unlink()
    found = re.search(r"<pre id=\"page-check\">(.*?)</pre>", proc.stdout, re.S)
    assert found, f"chromium rendered no page (exit {proc.returncode}): {proc.stderr[-2000:]}"
    return json.loads(html.unescape(found.group(1)))


@pytest.mark.parametrize("name", ["sweep", "analysis"])
def test_the_pages_render_in_a_browser_with_every_image(pages, name, tmp_path):
    for width in (1280, 700):
        seen = render(pages[name], width, tmp_path)
        assert seen["h1"] == Page(pages[name].read_text()).h1
        assert seen["images"] and all(i["done"] and i["width"] > 0 for i in seen["images"]), seen["images"]
        assert seen["page_width"] <= seen["window_width"], seen  # nothing wider than the window
        if name == "sweep" and width == 700:
            table = seen["tables"][0]
            assert table["scroll"] > table["shown"]  # the wide table scrolls inside its container
