"""The stage's layout: no two modules import each other (not even inside functions), the
benchmark code lives outside the stage and no topography module reaches it (``vrr bench``
registers the stage's benchmarks from the bench package), the topography tests never import
benchmark code, and modules get no one-letter aliases."""

from __future__ import annotations

import ast
from pathlib import Path

import vrr_clinic

PKG = Path(vrr_clinic.__file__).parent
ROOTS = ("topography", "bench")


def _name(path: Path) -> tuple[str, bool]:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        return ".".join(parts[:-1]), True
    return ".".join(parts), False


def _modules() -> dict[str, Path]:
    return {_name(p)[0]: p for r in ROOTS for p in (PKG / r).rglob("*.py")}


def _imports(path: Path, known: set[str], is_pkg: bool, name: str) -> set[str]:
    """Modules of ``known`` that ``path`` imports anywhere (module level or in functions)."""
    pkg = name if is_pkg else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[:len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod
                       for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:  # "a.b.c" imports at least the module "a.b"
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    known = set(mods)
    return {m: _imports(p, known, p.name == "__init__.py", m) for m, p in mods.items()}


def test_no_two_modules_import_each_other():
    g = _graph()
    pairs = sorted({tuple(sorted((a, b))) for a, deps in g.items() for b in deps
                    if a in g.get(b, ())})
    assert pairs == []


def test_bench_code_is_outside_the_stage_and_no_stage_module_reaches_it():
    g = _graph()
    assert not any("bench" in m.rpartition(".")[2] or "study" in m
                   for m in g if m.startswith("vrr_clinic.topography"))
    reach = {m for m, deps in g.items() if m.startswith("vrr_clinic.topography")
             and any(d.startswith("vrr_clinic.bench") for d in deps)}
    assert reach == set()
    # the pipeline the CLI and the clinic call is the one the benchmark times
    assert "vrr_clinic.topography.pipeline" in g["vrr_clinic.bench.topography.reconstruction"]


def test_topography_tests_import_no_bench_code():
    tests = Path(__file__).parent
    bad = []
    for p in tests.rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                    [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            bad += [f"{p.name}: {m}" for m in mods if m.startswith("vrr_clinic.bench")]
    assert bad == []


def test_no_one_letter_module_aliases():
    bad = []
    for p in (PKG / "topography").rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                bad += [f"{p.name}: {a.name} as {a.asname}" for a in node.names
                        if a.asname and len(a.asname) == 1]
    assert bad == []
