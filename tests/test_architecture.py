"""The shape of the code: the layer contract (import-linter), module sizes, and comments
without dates or issue numbers (docs/architecture.md)."""
from __future__ import annotations

import ast
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = Path(sys.executable).with_name("lint-imports")
#: a module longer than this says why in its docstring (the words of LONG_REASON)
MAX_LINES = 500
LONG_REASON = "longer than"


def _installed_layout(dest: Path) -> Path:
    """The package as it installs (problems/ as huxley_casadi/problems), under ``dest``."""
    ignore = shutil.ignore_patterns("__pycache__", "*.so", "*.pyc")
    shutil.copytree(ROOT / "huxley_casadi", dest / "huxley_casadi", ignore=ignore)
    shutil.copytree(ROOT / "problems", dest / "huxley_casadi" / "problems", ignore=ignore)
    shutil.copy(ROOT / "pyproject.toml", dest / "pyproject.toml")
    return dest


def _lint(tree: Path) -> subprocess.CompletedProcess:
    if not LINT.exists():
        pytest.fail(f"{LINT} missing: the test extra installs import-linter")
    return subprocess.run([str(LINT), "--config", str(tree / "pyproject.toml"), "--no-cache"],
                          cwd=tree, env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"},
                          capture_output=True, text=True, timeout=300)


def test_layer_contract_holds(tmp_path):
    p = _lint(_installed_layout(tmp_path))
    assert p.returncode == 0, p.stdout + p.stderr
    assert "Contracts: 2 kept, 0 broken" in p.stdout


def test_layer_contract_fails_on_an_upward_import(tmp_path):
    """A lower module that imports an upper one breaks the contract (and so CI)."""
    tree = _installed_layout(tmp_path)
    grid = tree / "huxley_casadi" / "grid.py"
    grid.write_text(grid.read_text() + "\nfrom huxley_casadi.workflows import identify  # noqa\n")
    p = _lint(tree)
    assert p.returncode != 0
    assert "huxley_casadi.grid -> huxley_casadi.workflows" in p.stdout


def _contract_modules() -> set[str]:
    tomllib = pytest.importorskip("tomllib")        # (Python ≥ 3.11)
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]
    layers = cfg["contracts"][0]["layers"]
    return {m.strip() for layer in layers for m in layer.split("|")}


def test_the_contract_names_every_module():
    """Every module and subpackage of huxley_casadi has its layer (none unconstrained)."""
    have = {f"huxley_casadi.{p.stem}" for p in (ROOT / "huxley_casadi").glob("*.py")
            if p.stem != "__init__"}
    have |= {f"huxley_casadi.{p.name}" for p in (ROOT / "huxley_casadi").iterdir()
             if (p / "__init__.py").exists()}
    have.add("huxley_casadi.problems")
    assert have == _contract_modules()


def _python_files():
    for folder in ("huxley_casadi", "problems", "scripts", "tests"):
        yield from sorted((ROOT / folder).rglob("*.py"))


def test_long_modules_say_why():
    long = []
    for path in _python_files():
        if path.parent.name == "tests" or "scripts" in path.parts:
            continue
        text = path.read_text()
        if text.count("\n") > MAX_LINES and LONG_REASON not in (ast.get_docstring(ast.parse(text)) or ""):
            long.append(f"{path.relative_to(ROOT)}: {text.count(chr(10))} lines")
    assert not long, long


#: history in code: a date, an issue or stop number
HISTORY = re.compile(r"\b20\d\d-\d\d-\d\d\b|\b(issue|stop|task)s? \d+\b", re.IGNORECASE)


def test_no_dates_or_issue_numbers_in_code():
    hits = []
    for path in _python_files():
        for i, line in enumerate(path.read_text().splitlines(), 1):
            if HISTORY.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{i}: {line.strip()}")
    assert not hits, "\n".join(hits[:40])
