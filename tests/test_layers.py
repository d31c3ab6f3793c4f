"""The package's layers point one way: ground truth below the datasets and the simulator, both below
evaluation, which does not reach up to the distributed runners."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "loopclosure"


def imported_modules(path: Path) -> set[str]:
    """Every loopclosure module ``path`` imports, at the top or inside a function, as a dotted name."""
    here = ["loopclosure", *path.relative_to(PACKAGE).parent.parts]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = here[: len(here) - node.level + 1] if node.level else []
            module = ".".join(base + ([node.module] if node.module else []))
            found |= {module} if node.module else {f"{module}.{a.name}" for a in node.names}
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
    return {m for m in found if m.startswith("loopclosure")}


@pytest.mark.parametrize("layer, below", [
    ("groundtruth", ("loopclosure.evaluation", "loopclosure.datasets", "loopclosure.sim")),
    ("datasets", ("loopclosure.evaluation",)),
    ("sim", ("loopclosure.evaluation", "loopclosure.runner", "loopclosure.demo")),
    ("evaluation", ("loopclosure.distributed",)),
])
def test_a_layer_does_not_import_the_layers_above_it(layer, below):
    # a layer's commands.py holds its CLI commands: the command line's layer, above every other
    wrong = {f"{path.relative_to(PACKAGE)} imports {m}"
             for path in (PACKAGE / layer).rglob("*.py") if path.name != "commands.py"
             for m in imported_modules(path) if m.startswith(below)}
    assert not wrong, sorted(wrong)


def test_the_check_sees_relative_imports_inside_functions():
    nested = PACKAGE / "sim" / "sequence.py"
    assert "loopclosure.groundtruth.loops" in imported_modules(nested)
