"""The package's layers point one way: sim <- rewards <- data, rl, llm <- search <- report, stages <- cli.

Every ``evonav.*`` import in every module (top level or inside a function) is read from the AST, so
a lazy import inside a function counts as much as one at the top.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "evonav"

#: Utilities with no evonav dependency of their own: any layer may use them.
UTILITIES = {"runrecord", "progress", "params", "papermill_engine", "kernels", "untrusted"}

#: Layer rank: a module may import its own package, a utility, or a lower rank.
RANK = {"sim": 0, "rewards": 1, "data": 2, "rl": 2, "llm": 2, "search": 3, "report": 4,
        "stages": 5, "cli": 6, "__main__": 7}


def _package(root: Path, path: Path) -> str:
    parts = path.relative_to(root).parts
    return parts[0] if len(parts) > 1 else parts[0][:-3]


def _imports(root: Path, path: Path) -> list[tuple[int, str]]:
    """(line, imported evonav package) for every evonav import of one module."""
    depth = len(path.relative_to(root).parts)  # 2 for evonav/<pkg>/<mod>.py
    out = []
    for n in ast.walk(ast.parse(path.read_text())):
        names: list[str] = []
        if isinstance(n, ast.ImportFrom):
            if n.level == 0 and n.module == "evonav":
                names = ["evonav." + a.name for a in n.names]
            elif n.level == 0 and n.module and n.module.startswith("evonav."):
                names = [n.module]
            elif n.level >= depth:  # relative import that reaches the evonav root
                names = (["evonav." + n.module] if n.module
                         else ["evonav." + a.name for a in n.names])
        elif isinstance(n, ast.Import):
            names = [a.name for a in n.names if a.name.startswith("evonav.")]
        out += [(n.lineno, m.split(".")[1]) for m in names if m.split(".")[1]]
    return out


def _violations(root: Path = ROOT) -> list[str]:
    bad = []
    for path in sorted(root.rglob("*.py")):
        src = _package(root, path)
        if src == "__init__":
            continue
        for line, dst in _imports(root, path):
            where = f"{path.relative_to(root.parent)}:{line}"
            if dst == src or dst in UTILITIES or dst == "__version__":
                continue
            if src in UTILITIES:
                bad.append(f"{where}: utility {src} imports {dst}")
            elif src not in RANK or dst not in RANK:
                bad.append(f"{where}: {src} imports {dst} (a package this test does not rank)")
            elif RANK[dst] >= RANK[src]:
                bad.append(f"{where}: {src} imports {dst} (upward or sideways)")
    return bad


def test_every_import_points_down() -> None:
    assert _violations() == []


@pytest.mark.parametrize("src, dst, relative", [("sim", "rewards", False), ("data", "search", False),
                                                ("rl", "llm", True), ("sim", "stages", True)])
def test_checker_catches_a_wrong_way_import(tmp_path: Path, src: str, dst: str, relative: bool) -> None:
    """The checker itself, on a fake package tree: a lazy import of ``dst`` inside a function of
    ``src`` is reported, absolute or relative; an import downwards is not."""
    root = tmp_path / "evonav"
    (root / src).mkdir(parents=True)
    imp = f"from ..{dst}.x import y" if relative else f"from evonav.{dst}.x import y"
    (root / src / "m.py").write_text(f"import numpy\n\ndef f():\n    {imp}\n")
    (root / "search").mkdir(exist_ok=True)
    (root / "search" / "ok.py").write_text("from evonav.sim.world import World\nfrom ..rewards import x\n")
    assert _violations(root) == [f"evonav/{src}/m.py:4: {src} imports {dst} (upward or sideways)"]


def test_checker_reads_relative_imports_of_top_level_modules(tmp_path: Path) -> None:
    """``from .stages import x`` and ``from . import search`` in ``evonav/<module>.py`` reach the
    package root, so they count like absolute imports."""
    root = tmp_path / "evonav"
    root.mkdir()
    (root / "params.py").write_text("from .stages import x\nfrom . import search\n")
    assert _violations(root) == ["evonav/params.py:1: utility params imports stages",
                                 "evonav/params.py:2: utility params imports search"]
