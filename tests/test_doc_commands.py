"""Every command and Python block of README.md and docs/*.md runs as written, on the data it names.

The fenced ``bash`` and ``python`` blocks are collected from the pages. A block is run unless the line before
its opening fence marks it (the convention is described in docs/testing.md):

    <!-- doc-test: synopsis: why -->   placeholders (IMAGES, SOURCE, RUN_DIR, GT, ...) or the reader's own
                                       objects: not runnable as written
    <!-- doc-test: long: why -->       runnable, but over a minute here (benchmarks, large sweeps, training)
    <!-- doc-test: live: why -->       a live system (ROS master, nodes in the background) or software that
                                       is not installable here; the why names the test that runs it

A block that is run runs from a copy of the repository's layout in a temporary folder: every entry of the
repository linked (``runs/`` and ``sims/`` left out, so what the commands write lands in the temporary
folder) and ``../shared/data`` linked beside it. A bash block must exit 0 and leave the files each of its
``loopclosure`` commands says it writes; a Python block must exit 0 (and print, when it prints). Blocks that
name ``../shared/data`` skip, saying so, when it is absent. Marked blocks are skipped with their reason, and
each of their ``loopclosure`` lines is still parsed against the real command line (commands and options
exist), each benchmark script they name must exist.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from conftest import SHARED_DATA

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
COMMAND_LANGUAGES = {"bash", "sh", "shell", "python"}
MARKER = re.compile(r"^<!--\s*doc-test:\s*(?P<kind>synopsis|long|live)\s*(?::\s*(?P<why>.*?))?\s*-->$")
FENCE = re.compile(r"^```\s*(?P<lang>[\w+-]*)\s*$")
OUTPUTS_LEFT_OUT = {"runs", "sims", "out", ".git", ".pytest_cache"}  # written by the commands: fresh per run
TIMEOUT_S = 300  # per block; a block that needs longer is marked long


@dataclass(frozen=True)
class Block:
    page: Path
    line: int  # of the opening fence, 1-based
    lang: str
    text: str
    kind: str  # "run", "synopsis" or "long"
    why: str

    @property
    def name(self) -> str:
        return f"{self.page.relative_to(REPO).as_posix()}:{self.line}"


def read_blocks(page: Path) -> list[Block]:
    lines = page.read_text().splitlines()
    found, k = [], 0
    while k < len(lines):
        opening = FENCE.match(lines[k])
        if not opening:
            k += 1
            continue
        end = next(j for j in range(k + 1, len(lines)) if lines[j].startswith("```"))
        before = next((lines[j].strip() for j in range(k - 1, -1, -1) if lines[j].strip()), "")
        marker = MARKER.match(before)
        found.append(Block(page, k + 1, opening["lang"], "\n".join(lines[k + 1:end]) + "\n",
                           marker["kind"] if marker else "run", (marker["why"] or "") if marker else ""))
        k = end + 1
    return found


BLOCKS = [b for page in PAGES for b in read_blocks(page)]
COMMAND_BLOCKS = [b for b in BLOCKS if b.lang in COMMAND_LANGUAGES]


def command_lines(text: str) -> list[list[str]]:
    """The block's shell commands as argument lists: continuations joined, comments dropped, simple
    ``NAME=value`` assignments substituted; lines with shell constructs this cannot follow are left out."""
    variables: dict[str, str] = {}

    def expand(line: str) -> str:  # $NAME and ${NAME} of an assignment above; anything else is left as it is
        return re.sub(r"\$(?:\{([A-Za-z_]\w*)\}|([A-Za-z_]\w*))",
                      lambda m: variables.get(m[1] or m[2], m[0]), line)

    commands = []
    for line in text.replace("\\\n", " ").splitlines():
        words = shlex.split(line, comments=True)
        if not words or words[0] in ("for", "do", "done", "if", "then", "fi"):
            continue
        if len(words) == 1 and re.fullmatch(r"[A-Za-z_]\w*=.*", words[0]):
            name, _, value = words[0].partition("=")
            variables[name] = expand(value)
            continue
        line = expand(line)
        if "$" in line:  # a variable of a loop, or a shell expansion: not followed
            continue
        for part in re.split(r"\s*&&\s*", line):
            words = shlex.split(part, comments=True)
            if words:
                commands.append(words)
    return commands


def loopclosure_argv(words: list[str]) -> list[str] | None:
    """The arguments after ``loopclosure`` (or ``.venv/bin/loopclosure``), or None for another program."""
    return words[1:] if words and Path(words[0]).name == "loopclosure" else None


def option(argv: list[str], *names: str) -> str | None:
    for k, word in enumerate(argv[:-1]):
        if word in names:
            return argv[k + 1]
    return None


def positional(argv: list[str]) -> str:
    """The first argument after the subcommand that is not an option or an option's value."""
    k = 1
    while k < len(argv):
        if argv[k].startswith("-"):
            k += 2
            continue
        return argv[k]
    raise AssertionError(f"no positional argument in {argv}")


def written(argv: list[str]) -> list[str]:
    """The files a documented ``loopclosure`` command says it writes (docs/cli.md, evaluation.md, slam.md, ...)."""
    command, out = argv[0], option(argv, "--out", "-o")
    if command == "run":
        return [f"{out}/{name}" for name in ("loops.txt", "img2loc.txt", "frames.jsonl", "summary.json", "config.yaml")]
    if command == "eval":
        return [f"{positional(argv)}/eval.json"]
    if command == "analyze":
        return [f"{positional(argv)}/analysis.json", f"{positional(argv)}/analysis/index.html"]
    if command == "sweep":
        return [f"{out}/results.csv", f"{out}/index.html"]
    if command == "sim" and out is None:  # sim --bag NAME writes the drive as a bag instead
        return [option(argv, "--bag")]
    if command == "sim":
        return [f"{out}/world.json", f"{out}/sequences/00/poses.txt", f"{out}/groundtruth/loops.txt"]
    if command == "demo":
        return [f"{out}/summary.json", f"{out}/trajectory.png", f"{out}/index.html"]
    if command == "slam":
        return [f"{out}/summary.json", f"{out}/optimized.kitti.txt", f"{out}/pose_graph.g2o", f"{out}/index.html"]
    if command == "describe":
        return [out, f"{out}.json"]
    return [out] if out else []


@pytest.fixture(scope="module")
def layout(tmp_path_factory) -> Path:
    """A folder laid out as the docs assume: the repository's entries linked into ``repo/``, and
    ``../shared`` beside it; the commands run in ``repo/`` and write into it."""
    root = tmp_path_factory.mktemp("docs")
    repo = root / "repo"
    repo.mkdir()
    for entry in REPO.iterdir():
        if entry.name not in OUTPUTS_LEFT_OUT:
            (repo / entry.name).symlink_to(entry)
    if SHARED_DATA.is_dir():
        (root / "shared").symlink_to(SHARED_DATA.parent)
    return repo


def environment() -> dict[str, str]:
    """``loopclosure`` and ``python`` are this interpreter's (the virtual environment the tests run in)."""
    bin_dir = str(Path(sys.executable).parent)
    return {**os.environ, "PATH": os.pathsep.join([bin_dir, os.environ.get("PATH", "")]), "MPLBACKEND": "Agg"}


def run_block(argv: list[str], cwd: Path, block: Block, logs: Path) -> subprocess.CompletedProcess:
    """Run a block in a session of its own, so that a block past the time limit is stopped whole. Its
    output goes to files, not pipes: a process it leaves in the background cannot hold the test open."""
    out_path, err_path = logs / "stdout.txt", logs / "stderr.txt"
    with out_path.open("w") as out, err_path.open("w") as err:
        proc = subprocess.Popen(argv, cwd=cwd, env=environment(), stdout=out, stderr=err, text=True,
                                start_new_session=True)
        try:
            proc.wait(timeout=TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{block.name} ran over {TIMEOUT_S} s: mark it long (docs/testing.md)")
        finally:
            try:
                os.killpg(proc.pid, signal.SIGKILL)  # whatever the block left running
            except ProcessLookupError:
                pass
            proc.wait()
    return subprocess.CompletedProcess(argv, proc.returncode, out_path.read_text(), err_path.read_text())


def skip_unless_runnable(block: Block) -> None:
    if block.kind != "run":
        pytest.skip(f"{block.name} is marked {block.kind}: {block.why}")
    if "../shared/data" in block.text and not SHARED_DATA.is_dir():
        pytest.skip(f"{block.name} needs ../shared/data, not found at {SHARED_DATA}")


@pytest.mark.parametrize("block", COMMAND_BLOCKS, ids=[b.name for b in COMMAND_BLOCKS])
def test_doc_block_runs_as_written(block: Block, layout: Path, tmp_path: Path):
    skip_unless_runnable(block)
    if block.lang == "python":
        script = tmp_path / "block.py"
        script.write_text(block.text)
        argv = [sys.executable, str(script)]
    else:
        script = tmp_path / "block.sh"
        script.write_text("set -euo pipefail\n" + block.text)
        argv = ["bash", str(script)]
    proc = run_block(argv, layout, block, tmp_path)
    assert proc.returncode == 0, f"{block.name} exited {proc.returncode}:\n{block.text}\n{proc.stderr[-3000:]}"
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    if block.lang == "python":
        if "print(" in block.text:
            assert proc.stdout.strip(), f"{block.name} printed nothing"
        return
    for words in command_lines(block.text):
        argv = loopclosure_argv(words)
        for path in written(argv) if argv else []:
            assert (layout / path).exists(), f"{block.name}: `{shlex.join(words)}` wrote no {path}"


def test_every_fenced_block_says_its_language():
    unnamed = [b.name for b in BLOCKS if not b.lang]
    assert not unnamed, f"fenced blocks without a language (bash, python, toml, ...): {unnamed}"


def test_every_marked_block_says_why():
    assert not [b.name for b in BLOCKS if b.kind != "run" and not b.why]


def parse_only(argv: list[str]) -> None:
    """Parse ``loopclosure ARGV`` as the command line would, without running it: a missing command or
    option, or a value of the wrong type, is an error."""
    import typer.main

    from loopclosure.cli import _register_commands, app

    _register_commands()
    command, path = typer.main.get_command(app), ["loopclosure"]
    while getattr(command, "commands", None):
        assert argv and argv[0] in command.commands, f"no command {' '.join(path + argv[:1])}"
        path.append(argv[0])
        command, argv = command.commands[argv[0]], argv[1:]
    command.make_context(" ".join(path), list(argv))


def synopsis_words(words: list[str]) -> list[str]:
    """A synopsis line as one example of it: the optional parts ``[...]`` kept, repetition marks dropped."""
    return [w.strip("[]") for w in words if w.strip("[]") not in ("", "...")]


MARKED = [b for b in COMMAND_BLOCKS if b.kind != "run" and b.lang != "python"]


@pytest.mark.parametrize("block", MARKED, ids=[b.name for b in MARKED])
def test_marked_blocks_name_real_commands_and_options(block: Block):
    checked = 0
    for words in command_lines(block.text):
        argv = loopclosure_argv(words)
        if argv is not None:
            parse_only(synopsis_words(argv))
            checked += 1
        elif len(words) > 1 and Path(words[0]).name.startswith("python") and words[1].startswith("benchmarks/"):
            assert (REPO / words[1]).is_file(), f"{block.name}: no {words[1]}"
            checked += 1
    if not checked:
        pytest.skip(f"{block.name} holds no loopclosure command or benchmark script")
