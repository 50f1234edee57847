"""The layering of docs/ARCHITECTURE.md, checked on the source: which folder may import which, and recipe size."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("agents", "collectors", "replay", "envs", "common", "trainers", "hardware", "recipes", "benchmarks")
#: folder -> the robozoo folders it must not import (DESIGN.md's data flow: envs -> collectors -> replay -> agents,
#: trainers above them; nothing imports recipes or benchmarks)
FORBIDDEN = {
    "agents": {"collectors", "replay", "common", "trainers", "recipes", "benchmarks"},
    "collectors": {"trainers", "recipes", "benchmarks"},
    "replay": {"collectors", "trainers", "recipes", "benchmarks"},
    "envs": {"agents", "collectors", "replay", "trainers", "recipes", "benchmarks"},
    "common": {"agents", "collectors", "replay", "trainers", "recipes", "benchmarks"},
    "trainers": {"recipes", "benchmarks"},
    "hardware": {"agents", "collectors", "replay", "trainers", "recipes", "benchmarks"},
}


def robozoo_imports(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """``(line, top folder)`` of every robozoo import in a file, at any depth (lazy imports in functions too)."""
    package = path.relative_to(root).parts[:-1]  # the file's folders, e.g. ("agents",) or ("collectors", "experts")
    found = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the file's own package
                base = list(package[: len(package) - node.level + 1])
                parts = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == "robozoo":
                parts = node.module.split(".")[1:]
            else:
                continue
            names = [a.name for a in node.names]
            top = parts[0] if parts else (names[0] if names[0] in PACKAGES else "")
            found.append((node.lineno, top))
        elif isinstance(node, ast.Import):
            for alias in node.names:
                parts = alias.name.split(".")
                if parts[0] == "robozoo" and len(parts) > 1:
                    found.append((node.lineno, parts[1]))
    return found


def test_the_checker_sees_relative_absolute_and_lazy_imports(tmp_path):
    (tmp_path / "agents").mkdir()
    f = tmp_path / "agents" / "x.py"
    f.write_text("from ..replay import a\nimport robozoo.common.run\ndef g():\n    from robozoo.trainers import b\n"
                 "from .loss import c\nfrom .. import collectors\n")
    assert sorted(top for _, top in robozoo_imports(f, tmp_path)) == ["agents", "collectors", "common", "replay", "trainers"]


@pytest.mark.parametrize("folder", sorted(FORBIDDEN))
def test_no_import_runs_against_the_data_flow(folder):
    bad = [f"{path.relative_to(ROOT)}:{line} imports {top}/"
           for path in sorted((ROOT / folder).rglob("*.py"))
           for line, top in robozoo_imports(path) if top in FORBIDDEN[folder]]
    assert not bad, f"{folder}/ may not import {sorted(FORBIDDEN[folder])}: " + "; ".join(bad)


@pytest.mark.parametrize("recipe", sorted(p.name for p in (ROOT / "recipes").glob("*.py") if p.name != "__init__.py"))
def test_recipes_are_short_compositions(recipe):
    lines = (ROOT / "recipes" / recipe).read_text().count("\n")
    assert lines <= 150, f"recipes/{recipe} has {lines} lines; move library logic into trainers/, agents/ or replay/"
