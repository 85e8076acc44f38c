"""Imports point one way between the three sides of phbench: training (agents, loop, build,
train) writes run folders through `phbench.rundir`, reporting (`phbench.report`) reads them
through it, and `report` never imports training (docs/architecture.md §1)."""

from __future__ import annotations

import ast
from pathlib import Path

import phbench

PACKAGE = Path(phbench.__file__).parent
# What each side may import from phbench (first component after `phbench.`).
ALLOWED = {
    "rundir": {"rundir", "metrics", "paths"},
    "report": {"report", "rundir", "metrics", "paths"},
}


def phbench_imports(path: Path) -> set[str]:
    """The first component of every `phbench.<x>` module a file imports (at any depth)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            parts = node.module.split(".")
            if parts[0] == "phbench":
                found |= {parts[1]} if len(parts) > 1 else {alias.name for alias in node.names}
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "phbench" and len(parts) > 1:
                    found.add(parts[1])
    return found


def test_run_folders_and_reporting_never_import_training() -> None:
    wrong = {}
    for side, allowed in ALLOWED.items():
        for path in sorted((PACKAGE / side).rglob("*.py")):  # subpackages too
            if extra := phbench_imports(path) - allowed:
                wrong[str(path.relative_to(PACKAGE))] = sorted(extra)
    assert wrong == {}


def test_training_never_imports_reporting() -> None:
    training = ["agent.py", "build.py", "loop.py", "train.py", "fork.py", "ph_dreamer.py"]
    wrong = {name: "report" for name in training if "report" in phbench_imports(PACKAGE / name)}
    assert wrong == {}


def test_the_check_sees_an_import_of_training(tmp_path) -> None:
    """The parser finds both import forms, so the checks above can fail."""
    path = tmp_path / "probe.py"
    path.write_text(
        "import phbench.loop\nfrom phbench import build\n"
        "def f():\n    from phbench.report import x\n",
        encoding="utf-8",
    )
    assert phbench_imports(path) == {"loop", "build", "report"}
