"""The package's layering: no import cycle, no import from a lower layer up to a higher one,
and a module's dependencies in its import block (imports inside functions only for the heavy
or optional packages listed here). ``python tests/test_layers.py`` prints the layer table."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "shapespace"

#: lowest first; a module may import its own layer and the ones below it
LAYERS = [
    ("errors", "store", "runtime", "devices", "optim"),
    ("geometry", "meshes"),
    ("shapes", "render", "generators"),
    ("landmarks",),
    ("deform",),
    ("mapping", "options"),
    ("space",),
    ("evaluation", "explorer", "portable", "testing"),
    ("demo",),
    ("cli", "__main__"),
]
#: packages a function may import on first use: heavy to import (POT ~2.4 s) or optional extras
LAZY_OK = {"ot", "sklearn.manifold", "umap", "ray"}


def _modules() -> dict[str, Path]:
    mods = {}
    for p in SRC.rglob("*.py"):
        rel = p.relative_to(SRC.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = p
    return mods


def _layer(mod: str) -> int:
    top = mod.split(".")[1] if "." in mod else "__init__"
    for i, names in enumerate(LAYERS):
        if top in names:
            return i
    return -1 if top == "__init__" else 99  # the package's own docstring/version: the bottom


def _imports(path: Path, mods: dict[str, Path]) -> tuple[set[str], list[tuple[int, str]]]:
    """(shapespace modules imported at module level, (line, name) of imports inside functions)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top, inner = set(), []
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
        in_func = any(isinstance(p, (ast.FunctionDef, ast.AsyncFunctionDef)) and node in ast.walk(p)
                      for p in ast.walk(tree) if p is not node)
        for n in names:
            if in_func:
                inner.append((node.lineno, n))
            if n.startswith("shapespace"):
                if isinstance(node, ast.ImportFrom):  # "from shapespace.cli import commands": a submodule
                    for a in node.names:
                        if f"{n}.{a.name}" in mods:
                            top.add(f"{n}.{a.name}")
                            break
                    else:
                        top.add(n)
                else:
                    top.add(n)
    return {m for m in top if m in mods}, inner


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    return {m: _imports(p, mods)[0] - {m} for m, p in mods.items()}


def test_no_import_runs_up_a_layer():
    up = [(a, b) for a, deps in _graph().items() for b in deps if _layer(b) > _layer(a)]
    assert not up, f"imports from a lower layer up to a higher one: {up}"
    assert all(_layer(m) != 99 for m in _modules()), "a top-level module missing from LAYERS"


#: inside ``space``: the files on disk (``storage``) know the settings and nothing else of the
#: space, so the stage table, the ``Space`` and its exports all stand on them
SPACE_STORAGE_MAY_IMPORT = ("shapespace.space.config", "shapespace.space.storage")


def test_space_storage_stands_below_the_rest_of_space():
    bad = [(a, b) for a, deps in _graph().items() if a.startswith("shapespace.space.storage") for b in deps
           if b.startswith("shapespace.space") and not b.startswith(SPACE_STORAGE_MAY_IMPORT)]
    assert not bad, f"space.storage imports the space above it: {bad}"


def test_no_import_cycle():
    g = _graph()
    index, low, stack, on, cycles, counter = {}, {}, [], set(), [], [0]

    def visit(v):  # Tarjan's strongly connected components
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    sys.setrecursionlimit(10_000)
    for v in g:
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_imports_inside_functions_only_for_heavy_optional_packages():
    mods = _modules()
    bad = [(str(p.relative_to(SRC)), line, n) for p in mods.values() for line, n in _imports(p, mods)[1]
           if n not in LAZY_OK]
    assert not bad, f"imports inside functions: {bad}"


if __name__ == "__main__":
    g = _graph()
    for i, names in enumerate(LAYERS):
        mods = sorted(m for m in g if _layer(m) == i)
        print(f"layer {i}: {', '.join(names)}  ({len(mods)} modules)")
