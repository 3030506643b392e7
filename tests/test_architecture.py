"""The package's layering, read from the source: imports point down, never in a cycle,
and no tracked file cites a file outside the repository.

Layers, lowest first (docs/architecture.md):

    errors < solvers < geometry < grasp < hand < planning < validation < io

``dexqp/__init__.py`` and ``dexqp/__main__.py`` are the facade above them all. Every
``import`` statement counts: at module level, inside functions (lazy imports) and
under ``if TYPE_CHECKING:``.
"""

from __future__ import annotations

import ast
import subprocess
from pathlib import Path

import pytest
from conftest import ROOT

PACKAGE = ROOT / "dexqp"
LAYERS = (
    "errors",
    "solvers",
    "geometry",
    "grasp",
    "hand",
    "planning",
    "validation",
    "manipulation",
    "io",
)
FACADE = {"dexqp", "dexqp.__main__"}

#: modules at the bottom of every layer (importable from anywhere)
FOUNDATION = {"errors", "version", "cache", "limits", "documents"}


def module_name(path: Path) -> str:
    """``dexqp/grasp/contact.py`` -> ``dexqp.grasp.contact``; a package's ``__init__.py``
    is the package."""
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def layer(module: str) -> int | None:
    """Index of the module's layer in LAYERS, or None for the facade."""
    if module in FACADE:
        return None
    top = module.split(".")[1]
    if top in FOUNDATION:
        return 0
    if top not in LAYERS:
        raise AssertionError(f"{module}: in no layer; add its folder to LAYERS")
    return LAYERS.index(top)


def imports_of(module: str, path: Path, modules: set[str]) -> set[str]:
    """The dexqp modules that ``module`` imports anywhere in its source, each resolved to
    the most specific module (``from dexqp.grasp import contact`` -> dexqp.grasp.contact)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    is_package = path.name == "__init__.py"
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:  # relative: resolve against this module's package
                anchor = module.split(".")
                if not is_package:
                    anchor = anchor[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            targets = [
                f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                for alias in node.names
            ]
        else:
            continue
        for target in targets:
            while target and target not in modules:  # `import dexqp.grasp.contact as c`
                target = target.rpartition(".")[0]
            if target.split(".")[0] == "dexqp" and target != module:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    modules = package_modules()
    names = set(modules)
    return {m: imports_of(m, p, names) for m, p in modules.items()}


def strongly_connected(graph: dict[str, set[str]]) -> list[set[str]]:
    """Tarjan's strongly connected components of a directed graph (iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[set[str]] = []
    for root in graph:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph.get(w, ())))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = set()
                while True:
                    w = stack.pop()
                    on_stack.discard(w)
                    comp.add(w)
                    if w == v:
                        break
                out.append(comp)
    return out


# ------------------------------------------------------------------ the checker itself


def test_scc_finds_cycles_and_only_cycles():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": {"e"}, "e": {"d"}, "f": {"a"}}
    comps = {frozenset(c) for c in strongly_connected(graph)}
    assert comps == {frozenset("abc"), frozenset("de"), frozenset("f")}


def test_imports_are_found_in_functions_type_checking_and_relative_forms(tmp_path):
    src = (
        "from typing import TYPE_CHECKING\n"
        "import dexqp.grasp.contact as c\n"
        "from dexqp.geometry import analytic\n"
        "from . import surface\n"
        "if TYPE_CHECKING:\n    from dexqp.hand.setup import HandSetup\n"
        "def f():\n    from dexqp.io.taskfile import load_task\n"
    )
    path = tmp_path / "x.py"
    path.write_text(src)
    modules = {
        "dexqp.grasp.contact",
        "dexqp.geometry",
        "dexqp.geometry.analytic",
        "dexqp.geometry.surface",
        "dexqp.geometry.x",
        "dexqp.hand.setup",
        "dexqp.io.taskfile",
    }
    assert imports_of("dexqp.geometry.x", path, modules) == modules - {
        "dexqp.geometry",
        "dexqp.geometry.x",
    }


# ------------------------------------------------------------------ the package


def test_every_module_is_in_a_layer():
    for module in package_modules():
        layer(module)  # raises for a module outside the layers


def test_imports_point_to_the_same_or_a_lower_layer():
    upward = set()
    for module, targets in import_graph().items():
        here = layer(module)
        if here is None:
            continue  # the facade may import anything
        for target in targets:
            there = layer(target)
            if there is None or there > here:
                upward.add((module, target))
    assert not upward, f"imports that go up a layer (LAYERS = {LAYERS}): {sorted(upward)}"


def test_no_import_cycles():
    cycles = {frozenset(c) for c in strongly_connected(import_graph()) if len(c) > 1}
    assert not cycles, f"import cycles: {[sorted(c) for c in cycles]}"


# ------------------------------------------------------------------ the repository

# spelled in pieces, so that this file does not cite them itself
OUTSIDE = ("DESIGN" + ".md", "../" + "shared", "shared/" + "objects", "shared/" + "seed")


def tracked_files() -> list[str]:
    try:
        proc = subprocess.run(
            ["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True, timeout=60
        )
    except (OSError, subprocess.TimeoutExpired):
        proc = None
    if proc is None or proc.returncode != 0:
        pytest.skip("not a git checkout (git ls-files failed)")
    return [f for f in proc.stdout.split("\0") if f]


def test_no_tracked_file_cites_a_file_outside_the_repository():
    citing = {}
    for name in tracked_files():
        path = ROOT / name
        if not path.is_file():
            continue  # deleted in the work tree
        text = path.read_bytes().decode("utf-8", errors="ignore")
        hits = [s for s in OUTSIDE if s in text]
        if hits:
            citing[name] = hits
    assert not citing, f"files citing {OUTSIDE}: {citing} (the definitions: docs/definitions.md)"
